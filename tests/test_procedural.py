"""The procedural scene source: determinism, geometry invariants, the paper's Figure 2 cases, speed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmark.scenes.categories import KNOWN_CATEGORIES, PUSHED, PUSHED_CATEGORIES
from benchmark.scenes.procedural import SIZE_PRIORS, ProceduralConfig, generate_scene, supporter_of
from benchmark.scenes.model import Scene

N_SCENES = 40


@pytest.fixture(scope="module")
def scenes() -> list[Scene]:
    return [generate_scene(f"proc-{i:03d}", np.random.default_rng(i)) for i in range(N_SCENES)]


# ---- independent geometry helpers (numpy, not the generator's own code) ----------------------------------

def footprint(obj) -> np.ndarray:
    return obj.box.footprint()  # (4, 2), in order around the box


def sat_penetration(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest overlap of two convex quads along their edge normals (<= 0: separated)."""
    best = np.inf
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            pa, pb = a @ n, b @ n
            best = min(best, min(pa.max(), pb.max()) - max(pa.min(), pb.min()))
    return best


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def quad_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Exact distance between two non-overlapping convex quads (vertex-edge pairs), 0 if they overlap;
    a lower bound from the bounding circles when that is already over 1 m."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    bound = np.linalg.norm(cb - ca) - np.linalg.norm(a - ca, axis=1).max() - np.linalg.norm(b - cb, axis=1).max()
    if bound > 1.0:
        return float(bound)
    if sat_penetration(a, b) > 0:
        return 0.0
    d = np.inf
    for p, q in ((a, b), (b, a)):  # every vertex of p against every edge of q, vectorised
        e0, e1 = q, np.roll(q, -1, axis=0)  # (4, 2) edge starts and ends
        ab = e1 - e0
        t = np.clip(np.einsum("vek,ek->ve", p[:, None, :] - e0[None], ab) / np.einsum("ek,ek->e", ab, ab), 0, 1)
        closest = e0[None] + t[..., None] * ab[None]
        d = min(d, float(np.linalg.norm(p[:, None, :] - closest, axis=2).min()))
    return d


def point_in_polygon(p, poly, tol=1e-6) -> bool:
    n = len(poly)
    for i in range(n):  # on the boundary counts as inside
        if point_segment_distance(np.asarray(p), poly[i], poly[(i + 1) % n]) <= tol:
            return True
    x, y = p
    inside = False
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def on_floor(obj) -> bool:
    return abs(obj.box.bottom) < 1e-9


def pushable(obj) -> bool:
    return obj.category in PUSHED and not obj.immovable


def wall_distance(obj, scene) -> float:
    fp = footprint(obj)
    return min(point_segment_distance(v, w[0], w[1]) for w in scene.layout.walls for v in fp)


def flush_against_wall(obj, scene, tol=0.011) -> bool:
    """A whole side of the footprint (two corners) within tol of one wall."""
    fp = footprint(obj)
    for w in scene.layout.walls:
        if sum(point_segment_distance(v, w[0], w[1]) <= tol for v in fp) >= 2:
            return True
    return False


def edge_gap(obj, sup) -> float:
    """Smallest distance from obj's footprint to the edge of sup's top (obj lies inside it)."""
    R = sup.box.rotation()[:2, :2]
    local = (footprint(obj) - sup.box.center[:2]) @ R  # rows: corners in the supporter frame
    return float(np.min(sup.box.half_extents[:2] - np.abs(local)))


# ---- tests ---------------------------------------------------------------------------------------------------

def test_same_seed_same_scene():
    a = generate_scene("x", np.random.default_rng(7))
    b = generate_scene("x", np.random.default_rng(7))
    assert a.to_dict() == b.to_dict()


def test_different_seed_different_scene():
    a = generate_scene("x", np.random.default_rng(7))
    b = generate_scene("x", np.random.default_rng(8))
    assert a.to_dict() != b.to_dict()


def test_rng_is_required():
    with pytest.raises(TypeError):
        generate_scene("x")  # type: ignore[call-arg]


def test_json_round_trip(scenes, tmp_path):
    for s in scenes[:10]:
        d = s.to_dict()
        back = Scene.from_dict(json.loads(json.dumps(d)))
        assert back.to_dict() == d
    s = scenes[0]
    s.save(tmp_path / "scene.json")
    from benchmark.scenes.model import load_scene

    assert load_scene(tmp_path / "scene.json").to_dict() == s.to_dict()


def test_scene_basics(scenes):
    cfg = ProceduralConfig()
    for s in scenes:
        assert s.source == "procedural"
        assert [o.id for o in s.objects] == list(range(1, len(s.objects) + 1))
        assert all(o.category in KNOWN_CATEGORIES for o in s.objects)
        assert all(o.box2d is None for o in s.objects)
        cam = s.camera
        assert (cam.width, cam.height) == (640, 480)
        assert cfg.camera_height[0] <= cam.position[2] <= cfg.camera_height[1]
        assert abs(cam.K[0, 0] - cfg.focal_px) <= cfg.focal_jitter_px
        # the viewing direction's floor projection is +y (docs/conventions.md, "World frame and units");
        # pitch 0..30 deg down
        forward = cam.R[2]  # camera z axis in world coordinates
        assert abs(forward[0]) < 1e-9 and forward[1] > 0
        pitch = np.degrees(np.arctan2(-forward[2], forward[1]))
        assert cfg.camera_pitch_deg[0] - 1e-6 <= pitch <= cfg.camera_pitch_deg[1] + 1e-6
        lay = s.layout
        assert lay.floor_z == 0.0 and lay.ceiling_z > 2.0
        assert len(lay.walls) >= 4 and len(lay.floor) in (4, 6)
        assert point_in_polygon(cam.position[:2], lay.floor)


def test_rooms_rectangular_and_l_shaped(scenes):
    sizes = {len(s.layout.floor) for s in scenes}
    assert sizes == {4, 6}
    for s in scenes:
        extent = np.ptp(s.layout.floor, axis=0)
        assert np.all(extent > 2.0) and np.all(extent < 12.0)


def test_priors_cover_every_pushed_category():
    assert set(PUSHED_CATEGORIES) <= set(SIZE_PRIORS)
    for cat, half in SIZE_PRIORS.items():
        assert len(half) == 3 and all(0.001 < h < 2.0 for h in half), cat


def test_every_pushed_category_occurs():
    seen = set()
    for i in range(300):
        seen |= {o.category for o in generate_scene("c", np.random.default_rng(10_000 + i)).objects}
    assert set(PUSHED_CATEGORIES) <= seen, set(PUSHED_CATEGORIES) - seen


def test_objects_inside_the_room(scenes):
    for s in scenes:
        for o in s.objects:
            for v in footprint(o):
                assert point_in_polygon(v, s.layout.floor, tol=1e-6), (s.scene_id, o.id, o.category)
            assert o.box.top <= s.layout.ceiling_z + 1e-9


def test_no_interpenetration(scenes):
    for s in scenes:
        objs = s.objects
        fps = [footprint(o) for o in objs]
        for i in range(len(objs)):
            for j in range(i + 1, len(objs)):
                a, b = objs[i].box, objs[j].box
                z_overlap = min(a.top, b.top) - max(a.bottom, b.bottom)
                if z_overlap <= 1e-6:
                    continue  # stacked (bottom on top) or apart in height
                pen = sat_penetration(fps[i], fps[j])
                assert pen <= 1e-6, (s.scene_id, objs[i].category, objs[j].category, pen)


def test_small_objects_rest_on_their_supporter(scenes):
    n_supported = 0
    for s in scenes:
        for o in s.objects:
            if on_floor(o):
                continue
            n_supported += 1
            sup = supporter_of(s, o, tol=1e-9)
            assert sup is not None, (s.scene_id, o.id, o.category, o.box.bottom)
            assert abs(sup.box.top - o.box.bottom) < 1e-9
            assert edge_gap(o, sup) >= -1e-9  # the whole footprint on the supporter's top
    assert n_supported > 5 * len(scenes)


def test_figure2_cases_all_occur(scenes):
    """Figure 2: (a) against a wall, (b) near a support edge, (c) touching a neighbour, (d) free."""
    cases = {"against_wall": 0, "near_edge": 0, "touching": 0, "free": 0}
    for s in scenes:
        floor = [o for o in s.objects if on_floor(o)]
        fps = {o.id: footprint(o) for o in floor}
        for o in s.objects:
            if not pushable(o):
                continue
            if not on_floor(o):
                sup = supporter_of(s, o, tol=1e-9)
                if sup is not None and edge_gap(o, sup) <= 0.03:
                    cases["near_edge"] += 1
                continue
            if flush_against_wall(o, s):
                cases["against_wall"] += 1
            others = [q for q in floor if q.id != o.id]
            gaps = [quad_distance(fps[o.id], fps[q.id]) for q in others]
            if any(g <= 0.03 for g in gaps):  # side by side with another piece (a desk, a cabinet, ...)
                cases["touching"] += 1
            if min(gaps, default=np.inf) >= 0.25 and wall_distance(o, s) >= 0.25:
                cases["free"] += 1
    assert all(n > 0 for n in cases.values()), cases
    # not a rarity either: each case in a good share of the scenes' objects
    assert cases["against_wall"] >= len(scenes) and cases["near_edge"] >= len(scenes), cases
    assert cases["touching"] >= len(scenes) // 2 and cases["free"] >= len(scenes) // 4, cases


def test_visible_pushable_objects():
    """At least ~4 pushable objects visible (some pixels in the instance mask) in a typical scene."""
    from benchmark.sim.render import Renderer

    counts = []
    with Renderer() as r:
        for i in range(20):
            s = generate_scene(f"v{i}", np.random.default_rng(i))
            ids = set(np.unique(r.render(s, np.random.default_rng(i)).instances).tolist())
            counts.append(sum(1 for o in s.objects if pushable(o) and o.id in ids))
    assert np.mean(counts) >= 4, counts
