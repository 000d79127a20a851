"""The TinyRenderer wrapper: camera agreement with Camera.project, metric depth, instances, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.scenes.model import Box, Camera, Layout, Scene, SceneObject, rotation_from_angles
from benchmark.scenes.procedural import generate_scene
from benchmark.sim.render import Renderer, RenderResult, gl_matrices


@pytest.fixture(scope="module")
def renderer():
    with Renderer() as r:
        yield r


def odd_camera() -> Camera:
    """Off-centre principal point, unequal focal lengths, yaw and pitch: nothing symmetric to hide behind."""
    K = np.array([[530.0, 0.0, 303.7], [0.0, 522.0, 251.2], [0.0, 0.0, 1.0]])
    return Camera(640, 480, K, np.array([0.1, -0.2, 1.35]), rotation_from_angles(22.0, 12.0))


def one_box_scene(layout: Layout | None = None) -> Scene:
    box = Box(np.array([0.25, 2.4, 0.3]), np.array([0.3, 0.2, 0.3]), 0.4)
    return Scene("one-box", odd_camera(), [SceneObject(7, "box", box)], layout=layout)


def pixel_centres(camera: Camera):
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    return u + 0.5, v + 0.5


def inside_convex_hull(points: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    import cv2

    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    inside = np.ones(u.shape, bool)
    n = len(hull)
    area = sum(hull[i, 0] * hull[(i + 1) % n, 1] - hull[(i + 1) % n, 0] * hull[i, 1] for i in range(n))
    sign = 1.0 if area > 0 else -1.0
    for i in range(n):
        (x0, y0), (x1, y1) = hull[i], hull[(i + 1) % n]
        inside &= sign * ((x1 - x0) * (v - y0) - (y1 - y0) * (u - x0)) >= 0
    return inside


def ray_cast(scene: Scene, u: np.ndarray, v: np.ndarray, ceiling: bool) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form first hits of the pixel rays: (camera z depth, object id; 0 = room, depth 0 = nothing)."""
    cam = scene.camera
    d = cam.ray(u, v)  # (N, 3) unit directions
    o = cam.position
    best = np.full(len(d), np.inf)
    ids = np.zeros(len(d), np.int64)
    for obj in scene.objects:  # slab test in each box's frame
        R = obj.box.rotation()
        ol, dl = (o - obj.box.center) @ R, d @ R
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-obj.box.half_extents - ol) / dl, (obj.box.half_extents - ol) / dl
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < best)
        best[hit], ids[hit] = tmin[hit], obj.id
    lay = scene.layout
    floor_z = lay.floor_z if lay is not None else 0.0
    planes = [(np.array([0.0, 0.0, 1.0]), floor_z)]
    if lay is not None and ceiling:
        planes.append((np.array([0.0, 0.0, -1.0]), -lay.ceiling_z))
    for n, c in planes:  # n . x = c
        with np.errstate(divide="ignore"):
            t = (c - o @ n) / (d @ n)
        hit = (t > 0) & (t < best)
        best[hit], ids[hit] = t[hit], 0
    if lay is not None:
        for a, b in lay.walls:  # vertical rectangles over the segments
            e = (b - a) / np.linalg.norm(b - a)
            n = np.array([-e[1], e[0]])
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((a - o[:2]) @ n) / (d[:, :2] @ n)
            p = o[:2] + t[:, None] * d[:, :2]
            s = (p - a) @ e
            z = o[2] + t * d[:, 2]
            hit = (t > 0) & (t < best) & (s > -1e-6) & (s < np.linalg.norm(b - a) + 1e-6)
            hit &= (z > lay.floor_z) & (z < lay.ceiling_z)
            best[hit], ids[hit] = t[hit], 0
    depth = np.where(np.isfinite(best), best * (d @ cam.R[2]), 0.0)  # along the camera z axis
    return depth, ids


def interior(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood has one instance (away from silhouette edges)."""
    m = np.ones(mask.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            m &= np.roll(np.roll(mask, dy, 0), dx, 1) == mask
    m[[0, -1], :] = False
    m[:, [0, -1]] = False
    return m


# ---- tests ---------------------------------------------------------------------------------------------------

def test_result_types(renderer):
    s = generate_scene("t", np.random.default_rng(0))
    res = renderer.render(s, np.random.default_rng(0))
    assert isinstance(res, RenderResult)
    assert res.rgb.shape == (480, 640, 3) and res.rgb.dtype == np.uint8 and res.rgb.flags.c_contiguous
    assert res.depth.shape == (480, 640) and res.depth.dtype == np.float32
    assert res.instances.shape == (480, 640) and res.instances.dtype == np.uint16
    assert set(np.unique(res.instances).tolist()) <= {0} | {o.id for o in s.objects}
    assert np.all(res.depth >= 0) and res.depth.max() < 15.0


def test_same_seed_identical_images(renderer):
    s = generate_scene("t", np.random.default_rng(1))
    a = renderer.render(s, np.random.default_rng(5))
    renderer.render(generate_scene("other", np.random.default_rng(2)), np.random.default_rng(9))
    b = renderer.render(s, np.random.default_rng(5))
    assert a.rgb.tobytes() == b.rgb.tobytes()
    assert a.depth.tobytes() == b.depth.tobytes()
    assert a.instances.tobytes() == b.instances.tobytes()


def test_different_seed_different_images(renderer):
    s = generate_scene("t", np.random.default_rng(1))
    a = renderer.render(s, np.random.default_rng(5))
    b = renderer.render(s, np.random.default_rng(6))
    assert not np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.instances, b.instances)  # appearance changes, geometry does not
    c = renderer.render(generate_scene("t", np.random.default_rng(2)), np.random.default_rng(5))
    assert not np.array_equal(a.instances, c.instances)


def test_two_renderers_in_one_process(renderer):
    s = generate_scene("t", np.random.default_rng(3))
    with Renderer() as other:
        assert other.client != renderer.client
        a = other.render(s, np.random.default_rng(11))
    b = renderer.render(s, np.random.default_rng(11))
    assert a.rgb.tobytes() == b.rgb.tobytes()
    assert a.depth.tobytes() == b.depth.tobytes()
    assert a.instances.tobytes() == b.instances.tobytes()
    renderer.render(s, np.random.default_rng(0))  # the first renderer still works after the other closed


def test_world_resets_do_not_change_pictures(renderer):
    from benchmark.sim.render import RenderConfig

    s = generate_scene("t", np.random.default_rng(4))
    with Renderer(RenderConfig(reset_every=1)) as other:
        other.render(generate_scene("u", np.random.default_rng(5)), np.random.default_rng(0))
        a = other.render(s, np.random.default_rng(3))  # rendered right after a reset
    b = renderer.render(s, np.random.default_rng(3))
    assert a.rgb.tobytes() == b.rgb.tobytes() and a.instances.tobytes() == b.instances.tobytes()


def test_projection_matches_instance_mask(renderer):
    """A lone box: its mask is the convex hull of its projected corners (Camera.project), to within a pixel."""
    s = one_box_scene()
    res = renderer.render(s, np.random.default_rng(0))
    obj = s.objects[0]
    uv, z = s.camera.project(obj.box.corners())
    assert np.all(z > 0)
    u, v = pixel_centres(s.camera)
    expected = inside_convex_hull(uv, u, v)
    got = res.instances == obj.id
    assert got.sum() > 5000
    differ = got != expected
    # disagreement only on pixels whose centre is within a pixel of the silhouette
    near_edge = np.zeros_like(expected)
    for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        near_edge |= inside_convex_hull(uv, u + du, v + dv) != expected
    assert not np.any(differ & ~near_edge), np.argwhere(differ & ~near_edge)[:5]
    cu, cv = s.camera.project(obj.box.center[None])[0][0]
    assert res.instances[int(cv), int(cu)] == obj.id


def test_projected_corners_bound_masks(renderer):
    """In furnished rooms: every object's mask lies within its projected 3D box (2 px slack)."""
    for seed in range(3):
        s = generate_scene(f"b{seed}", np.random.default_rng(seed))
        res = renderer.render(s, np.random.default_rng(seed))
        for obj in s.objects:
            vs, us = np.nonzero(res.instances == obj.id)
            if len(us) == 0:
                continue
            uv, z = s.camera.project(obj.box.corners())
            if np.any(z <= 0.05):
                continue  # crosses the near plane: the projected corners do not bound it
            assert us.min() + 0.5 >= uv[:, 0].min() - 2 and us.max() + 0.5 <= uv[:, 0].max() + 2, obj.category
            assert vs.min() + 0.5 >= uv[:, 1].min() - 2 and vs.max() + 0.5 <= uv[:, 1].max() + 2, obj.category
        # and a visible object's projected centre, when unoccluded, lands on its own mask
        hits = 0
        for obj in s.objects:
            uv, z = s.camera.project(obj.box.center[None])
            (cu, cv), cz = uv[0], z[0]
            if 0 <= cu < 640 and 0 <= cv < 480 and cz > 0 and res.instances[int(cv), int(cu)] == obj.id:
                hits += 1
        assert hits >= 3


def test_floor_depth_is_metric(renderer):
    """Open floor (no layout): depth of every floor pixel = the ray-plane intersection's camera z, within 1 cm."""
    s = one_box_scene()
    res = renderer.render(s, np.random.default_rng(1))
    cam = s.camera
    u, v = pixel_centres(cam)
    d = cam.ray(u.ravel(), v.ravel())
    t = -cam.position[2] / d[:, 2]
    z_floor = (t * (d @ cam.R[2])).reshape(cam.height, cam.width)
    floor = interior(res.instances) & (res.instances == 0) & (d[:, 2].reshape(cam.height, cam.width) < -0.02)
    floor &= z_floor < 10.0  # the open floor ends 15 m away
    assert floor.sum() > 50_000
    err = np.abs(res.depth[floor] - z_floor[floor])
    assert err.max() < 0.01, err.max()
    # and the sky above the horizon is invalid (0)
    sky = d[:, 2].reshape(cam.height, cam.width) > 0.05
    assert sky.any() and np.all(res.depth[sky] == 0) and np.all(res.instances[sky] == 0)


def test_depth_and_instances_match_ray_casting(renderer):
    """Furnished rooms: rendered depth and ids agree with closed-form ray casting away from edges."""
    covered = set()  # (L-shaped room, shadows on): without shadows the room has a ceiling
    for seed in range(40):
        s = generate_scene(f"r{seed}", np.random.default_rng(seed))
        res = renderer.render(s, np.random.default_rng(seed))
        kind = (len(s.layout.floor) == 6, bool(res.light["shadow"]))
        if kind in covered:
            continue
        covered.add(kind)
        cam = s.camera
        vv, uu = np.mgrid[2:cam.height - 2:3, 2:cam.width - 2:3]
        depth, ids = ray_cast(s, uu.ravel() + 0.5, vv.ravel() + 0.5, ceiling=not res.light["shadow"])
        keep = interior(res.instances)[vv, uu].ravel()
        assert keep.mean() > 0.8
        got_depth = res.depth[vv, uu].ravel()[keep]
        got_ids = res.instances[vv, uu].ravel()[keep]
        assert np.array_equal(got_ids, ids[keep]), (seed, kind)
        err = np.abs(got_depth - depth[keep])
        assert err.max() < 0.01, (seed, kind, np.percentile(err, [50, 99, 100]))
        if len(covered) == 4:
            break
    assert len(covered) == 4


def test_many_objects(renderer):
    """More boxes than one pybullet body holds links for: ids still map right."""
    cam = Camera.look(640, 480, 520.0, [0.0, 0.0, 3.0], 60.0)
    objs = []
    for k in range(300):
        i, j = divmod(k, 20)
        box = Box(np.array([(j - 9.5) * 0.3, 1.2 + i * 0.3, 0.05]), np.array([0.1, 0.1, 0.05]), 0.0)
        objs.append(SceneObject(k + 1, "box", box))
    s = Scene("many", cam, objs)
    res = renderer.render(s, np.random.default_rng(0))
    seen = 0
    for obj in objs:
        uv, z = cam.project(obj.box.center[None] + np.array([[0, 0, 0.05]]))  # centre of the top face
        u, v = uv[0]
        if 0 <= u < 640 and 0 <= v < 480:
            assert res.instances[int(v), int(u)] == obj.id
            seen += 1
    assert seen > 100


def test_gl_matrices_shape():
    view, proj = gl_matrices(odd_camera(), 0.05, 30.0)
    assert len(view) == 16 and len(proj) == 16
    V = np.array(view).reshape(4, 4).T  # column-major
    assert np.allclose(V[:3, :3] @ V[:3, :3].T, np.eye(3))


def test_raw_render_time_is_measured(renderer):  # its speed is measured by speed/bench_data.py
    s = generate_scene("t", np.random.default_rng(0))
    assert renderer.raw_render_time(s, np.random.default_rng(0), repeats=1) > 0


def test_appearance_varies_within_a_category(renderer):
    """Colour alone must not give the category: two chairs rarely share a colour."""
    colours = []
    for seed in range(6):
        s = generate_scene(f"c{seed}", np.random.default_rng(seed))
        res = renderer.render(s, np.random.default_rng(seed))
        for obj in s.objects:
            m = res.instances == obj.id
            if obj.category == "chair" and m.sum() > 200:
                colours.append(np.median(res.rgb[m], axis=0))
    assert len(colours) >= 2
    spread = np.std(np.array(colours), axis=0).max()
    assert spread > 20, colours


def test_close_is_idempotent():
    r = Renderer()
    r.close()
    r.close()  # a second close does nothing
    with pytest.raises(RuntimeError, match="renderer is closed"):
        r.render(one_box_scene(), np.random.default_rng(0))
