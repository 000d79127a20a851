"""SUN RGB-D as a scene source: the real fixture scene and split file, round trips through the export, bad input.

The real data live in ``shared/fixtures/sunrgbd`` beside the repository (CI has ``shared/`` beside the clone).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import few_outcomes

from benchmark.scenes.categories import PUSHED
from benchmark.labels.directions import STOP, label_sequence
from benchmark.labels.forces import ForceConfig, sample_pushes
from benchmark.scenes.geometry import ray_box
from benchmark.scenes.model import Box
from benchmark.scenes.sunrgbd import SkipScene, SunRgbdSource, SupportConfig, apply_support, box_from_polygon, box_instances, decode_depth, encode_depth, export_scene, find_scene_folders, load_images, normalise_split_path, read_scene, read_split_file
from benchmark.errors import DatasetError, SunRgbdError

FIXTURES = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "sunrgbd"
SCENE_REL = Path("kv1") / "b3dodata" / "img_0063"
SCENE = FIXTURES / SCENE_REL
SPLIT = FIXTURES / "SUNRGBDtoolbox" / "traintestSUNRGBD" / "allsplit.mat"
needs_fixture = pytest.mark.skipif(not SCENE.is_dir() or not SPLIT.is_file(),
                                   reason=f"SUN RGB-D fixture not found at {FIXTURES} (shared/ beside the clone)")
FLOOR_STANDING = (1, 3, 5)  # the two bookshelves and the chair of img_0063


# ---- shared fixtures --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fixture_scene():
    return read_scene(SCENE)


@pytest.fixture(scope="module")
def fixture_raw():
    return read_scene(SCENE, support=None)


def _procedural(n: int, seed: int = 0):
    from benchmark.data.build import scene_rng
    from benchmark.sources import ProceduralSource

    source = ProceduralSource(scenes=n)
    return [source.load(sid, scene_rng(seed, sid).spawn(2)[0]) for sid in source.scene_ids()]


@pytest.fixture(scope="module")
def procedural_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("sunrgbd_export")
    images = _procedural(2)
    folders = [export_scene(im.scene, im.rgb, im.depth, root) for im in images]
    return root, images, folders


def _copy_scene(root: Path, name: str = "img_0063") -> Path:
    dst = root / "kv1" / "b3dodata" / name
    shutil.copytree(SCENE, dst)
    for p in dst.rglob("*"):  # the fixture is read-only; the copy must be editable
        p.chmod(0o755 if p.is_dir() else 0o644)
    dst.chmod(0o755)
    return dst


def _edit_objects(folder: Path, edit) -> None:
    path = folder / "annotation3Dfinal" / "index.json"
    ann = json.loads(path.read_text())
    edit(ann["objects"])
    path.write_text(json.dumps(ann))


def _tree(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted(root.rglob("*"))}


def _rect_iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


# ---- the real scene -----------------------------------------------------------------------------------------
@needs_fixture
def test_fixture_reads(fixture_raw):
    s = fixture_raw.scene
    assert (s.camera.width, s.camera.height) == (561, 427)  # kv1 image size, read from the JPEG
    np.testing.assert_allclose(s.camera.K[0], [520.532, 0, 277.9258])
    assert np.allclose(s.camera.position, 0) and np.allclose(s.camera.R @ s.camera.R.T, np.eye(3), atol=1e-9)
    assert fixture_raw.dropped == {"null entry": 3}  # objects[1], [3], [9] are null
    assert [(o.id, o.category) for o in s.objects] == [
        (1, "bookshelf"), (3, "bookshelf"), (5, "chair"), (6, "projector"), (7, "books"), (8, "books"), (9, "switch")]
    assert fixture_raw.scene_type == "office"
    lay = s.layout
    assert lay.floor_z == pytest.approx(-1.2) and lay.ceiling_z == pytest.approx(0.87)
    assert len(lay.floor) == 8 and len(lay.walls) == 6  # the two edges at the camera's vertex (-0.01, -0.02) dropped
    assert not any(np.allclose(w, [-0.01, -0.02]) for seg in lay.walls for w in seg)
    # p_up = (X, Z, -Y): the chair's bottom is Ymax = 1.0773 -> z = -1.0773
    assert s.object(5).box.bottom == pytest.approx(-1.0772727, abs=1e-6)
    assert s.object(5).box.top == pytest.approx(-0.2318182, abs=1e-6)


@needs_fixture
def test_boxes_project_onto_their_2d_annotation(fixture_raw):
    """Each box projected with K covers its object's polygon in annotation2Dfinal (names differ there)."""
    s = fixture_raw.scene
    ann = json.loads((SCENE / "annotation2Dfinal" / "index.json").read_text())
    rects = []
    for p in ann["frames"][0]["polygon"]:
        x, y = np.asarray(p["x"], float), np.asarray(p["y"], float)
        rects.append((ann["objects"][p["object"]]["name"], [x.min(), y.min(), x.max(), y.max()]))
    # 3D object id -> (2D name, the 2D polygon's left edge, to tell the two shelves and three books apart)
    expected = {1: ("shelf", 224), 3: ("shelf", -39), 5: ("chair", 449), 6: ("box", -13), 7: ("books", 145),
                8: ("books", 73)}
    for oid, (name, x0) in expected.items():
        box2d = s.box2d(s.object(oid))  # the projected corners' bounding rectangle, clipped to the image
        ious = [(_rect_iou(box2d, r), n, r[0]) for n, r in rects]
        best = max(ious)
        assert (best[1], best[2]) == (name, x0), (oid, best)
        target = next(i for i, n, left in ious if n == name and left == x0)
        assert target > 0.25, (oid, target)
        u, v = ((box2d[:2] + box2d[2:]) / 2)
        r = next(r for n, r in rects if n == name and r[0] == x0)
        assert r[0] - 20 <= u <= r[2] + 20 and r[1] - 20 <= v <= r[3] + 20, (oid, u, v, r)


@needs_fixture
def test_depth_point_cloud_agrees_with_boxes_and_floor(fixture_raw):
    """Depth decoded the SUN RGB-D way, lifted with K and R, lies in the annotated boxes and on a flat floor."""
    s = fixture_raw.scene
    depth = decode_depth(fixture_raw.depth_path)
    assert depth.dtype == np.float32 and depth.shape == (427, 561)
    assert depth.max() <= 8.0 and 0.5 < (depth > 0).mean() < 1.0
    cam = s.camera
    H, W = depth.shape
    us, vs = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    p_cam = np.stack([(us - cam.K[0, 2]) / cam.K[0, 0], (vs - cam.K[1, 2]) / cam.K[1, 1], np.ones_like(us)], -1)
    world = (p_cam * depth[..., None]).reshape(-1, 3) @ cam.R  # camera -> world: R^T p
    ids, _ = box_instances(s)
    valid = depth.reshape(-1) > 0
    for oid in (1, 3):  # the bookshelves fill their projections
        box = s.object(oid).box
        sel = (ids.reshape(-1) == oid) & valid
        local = (world[sel] - box.center) @ box.rotation()
        assert np.mean(np.all(np.abs(local) <= box.half_extents + 0.05, axis=1)) > 0.9
    floor_mask = np.zeros((H, W), np.uint8)
    ann = json.loads((SCENE / "annotation2Dfinal" / "index.json").read_text())
    for p in ann["frames"][0]["polygon"]:
        if ann["objects"][p["object"]]["name"] == "floor":
            cv2.fillPoly(floor_mask, [np.stack([p["x"], p["y"]], 1).astype(np.int32)], 1)
    z = world[(floor_mask.reshape(-1) > 0) & valid, 2]
    q25, q50, q75 = np.percentile(z, [25, 50, 75])
    assert q75 - q25 < 0.03  # flat: the tilt is right
    assert abs(q50 - s.layout.floor_z) < 0.15  # and near the layout's floor (which is ~10 cm low here)


@needs_fixture
def test_depth_codec_round_trip(tmp_path):
    d = np.array([[0.0, 0.001, 1.234], [2.5, 7.999, 9.0]], np.float32)
    path = tmp_path / "d.png"
    cv2.imwrite(str(path), encode_depth(d))
    back = decode_depth(path)
    np.testing.assert_allclose(back, [[0, 0.001, 1.234], [2.5, 7.999, 8.0]], atol=1e-6)  # clamped at 8 m
    raw = cv2.imread(str(SCENE / "depth" / "img_0063_abs.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16  # the real file: rotate right by 3 bits gives millimetres
    mm = ((raw >> 3) | (raw << 13)).astype(np.float32)
    np.testing.assert_allclose(decode_depth(SCENE / "depth" / "img_0063_abs.png"), np.minimum(mm / 1000, 8.0))


@needs_fixture
def test_instances_are_the_first_box_hit(fixture_scene):
    s = fixture_scene.scene
    ids, depth = box_instances(s)
    assert ids.dtype == np.uint16 and ids.shape == (427, 561)
    assert set(np.unique(ids)) <= {0} | {o.id for o in s.objects}
    assert (ids == 5).sum() > 10_000  # the chair is well visible
    rng = np.random.default_rng(0)
    for u, v in zip(rng.integers(0, 561, 300), rng.integers(0, 427, 300)):
        ray = s.camera.ray([u + 0.5], [v + 0.5])[0]
        hits = [(h.distance, o.id) for o in s.objects if (h := ray_box(s.camera.position, ray, o.box)) is not None]
        assert ids[v, u] == (min(hits)[1] if hits else 0), (u, v)


@needs_fixture
def test_support_policy_on_the_fixture(fixture_raw, fixture_scene):
    raw, s = fixture_raw.scene, fixture_scene.scene
    floor = s.layout.floor_z
    for oid in FLOOR_STANDING:  # annotated 12 cm above the layout floor; now standing on it, top unchanged
        assert raw.object(oid).box.bottom - floor == pytest.approx(0.12, abs=0.01)
        assert s.object(oid).box.bottom == pytest.approx(floor, abs=1e-6)
        assert s.object(oid).box.top == pytest.approx(raw.object(oid).box.top, abs=1e-9)
        assert not s.object(oid).immovable
    # books inside a bookshelf's box, the projector on a shelf, the switch on the wall: held in place
    assert {o.id for o in s.objects if o.static} == {6, 7, 8, 9}
    for oid in (6, 7, 8, 9):
        np.testing.assert_allclose(s.object(oid).box.center, raw.object(oid).box.center)
    assert fixture_scene.support["snapped_to_floor"] == 3 and fixture_scene.support["held_in_place"] == 4
    # moved out of the walls by at most a few cm
    for oid in FLOOR_STANDING:
        assert np.linalg.norm(s.object(oid).box.center[:2] - raw.object(oid).box.center[:2]) < 0.05


def test_support_policy_stacks_and_floor_by_hand():
    from benchmark.scenes.model import Camera, Layout, Scene, SceneObject

    cam = Camera.look(64, 48, 50.0, [0, 0, 1.2], 10)
    objs = [
        SceneObject(1, "table", Box(np.array([0, 2, 0.45]), np.array([0.5, 0.4, 0.35]), 0.0)),  # bottom 0.10
        SceneObject(2, "cup", Box(np.array([0.3, 2, 0.88]), np.array([0.04, 0.04, 0.05]), 0.0)),  # 3 cm above top
        SceneObject(3, "book", Box(np.array([0, 2, 0.77]), np.array([0.1, 0.1, 0.02]), 0.0)),  # sunk 5 cm into top
        SceneObject(4, "picture", Box(np.array([1.5, 2, 1.5]), np.array([0.2, 0.02, 0.2]), 0.0)),  # in the air
        SceneObject(5, "chair", Box(np.array([-1, 2, 0.2]), np.array([0.2, 0.2, 0.25]), 0.0)),  # sunk 5 cm
    ]
    lay = Layout(0.0, 2.5, np.array([[-3, 0], [3, 0], [3, 4], [-3, 4]], float),
                 [np.array([[3, 0], [3, 4]], float), np.array([[3, 4], [-3, 4]], float)])
    s, counts = apply_support(Scene("hand", cam, objs, lay), SupportConfig())
    t = s.object(1).box
    assert t.bottom == pytest.approx(0.0) and t.top == pytest.approx(0.8)  # top kept
    assert s.object(2).box.bottom == pytest.approx(0.8) and s.object(3).box.bottom == pytest.approx(0.8)
    assert s.object(4).static and not s.object(2).static  # nothing under the picture: held in place
    assert s.object(5).box.bottom == pytest.approx(0.0)
    assert counts["snapped_to_floor"] == 2 and counts["stacked"] == 2 and counts["held_in_place"] == 1
    assert not objs[0].box.bottom == pytest.approx(0.0)  # the input scene is not modified


def test_support_policy_moves_boxes_out_of_walls():
    from benchmark.scenes.model import Camera, Layout, Scene, SceneObject

    cam = Camera.look(64, 48, 50.0, [0, 0, 1.2], 10)
    objs = [SceneObject(1, "cabinet", Box(np.array([0, 3.9, 0.4]), np.array([0.4, 0.2, 0.4]), 0.0)),  # 10 cm in
            SceneObject(2, "box", Box(np.array([0, 3.9, 0.9]), np.array([0.1, 0.1, 0.1]), 0.0))]  # on the cabinet
    lay = Layout(0.0, 2.5, np.array([[-3, 0], [3, 0], [3, 4], [-3, 4]], float), [np.array([[3, 4], [-3, 4]], float)])
    s, counts = apply_support(Scene("hand", cam, objs, lay), SupportConfig())
    assert s.object(1).box.center[1] + 0.2 <= 4.0 and s.object(1).box.center[1] == pytest.approx(3.799, abs=1e-6)
    assert s.object(2).box.center[1] == pytest.approx(s.object(1).box.center[1])  # carried along
    assert counts["moved_out_of_wall"] == 1


@needs_fixture
def test_settled_fixture_stays_put_and_the_chair_moves_when_pushed(fixture_scene):
    from benchmark.sim.physics import PhysicsConfig, Simulator

    s = fixture_scene.scene
    with Simulator(s, PhysicsConfig()) as sim:
        assert sim.unstable == set()
        for o in s.objects:
            pos, _ = sim.pose(o.id)
            assert np.linalg.norm(pos - o.box.center) < 0.02, o
        ids, _ = box_instances(s)
        ys, xs = np.nonzero(ids == 5)
        pushes = sample_pushes(5, s.object(5).box, s.camera, np.stack([xs, ys], 1), np.random.default_rng(0),
                               ForceConfig(points_per_object=2))
        assert pushes
        sequences = [label_sequence(sim.push(5, p.point, p.impulse).sampled_velocities()) for p in pushes]
    assert any(seq[0] != STOP for seq in sequences)
    strongest = sequences[[p.level for p in pushes].index(3)]
    assert strongest[0] != STOP and (strongest != STOP).sum() >= 1


@needs_fixture
def test_without_the_policy_the_fixture_would_not_stay_put(fixture_raw):
    from benchmark.sim.physics import Simulator

    with Simulator(fixture_raw.scene) as sim:
        assert {5, 7, 8} <= sim.unstable  # floating chair, books falling through their shelf


# ---- the split file ------------------------------------------------------------------------------------------
def test_normalise_split_path():
    assert normalise_split_path("/n/fs/sun3d/data/SUNRGBD/kv1/b3dodata/img_0063/") == "kv1/b3dodata/img_0063"
    assert normalise_split_path("/data1/SUNRGBD/kv2/kinect2data/000002-resize") == "kv2/kinect2data/000002-resize"
    assert normalise_split_path("/somewhere/xtion/sun3ddata/a/b//") == "xtion/sun3ddata/a/b"
    assert normalise_split_path("C:\\SUNRGBD\\realsense\\sa\\x\\") == "realsense/sa/x"


@needs_fixture
def test_official_split_counts():
    split = read_split_file(SPLIT)
    c = split.counts()
    assert c == {"test": 5050, "train": 2666, "val": 2619}
    assert c["train"] + c["val"] == 5285
    assert split.split_of_folder(SCENE) in ("train", "val")
    assert split.split_of_folder(Path("/elsewhere/SUNRGBD/kv1/b3dodata/img_0063")) == split.split_of_folder(SCENE)
    assert split.split_of_folder(Path("/elsewhere/not/a/scene")) is None


def test_split_file_errors(tmp_path):
    with pytest.raises(SunRgbdError, match="no such split file"):
        read_split_file(tmp_path / "allsplit.mat")
    (tmp_path / "bad.mat").write_bytes(b"not matlab")
    with pytest.raises(SunRgbdError, match="bad.mat"):
        read_split_file(tmp_path / "bad.mat")


# ---- geometry -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("order", [[0, 1, 2, 3], [3, 2, 1, 0], [1, 2, 3, 0], [2, 1, 0, 3]])
def test_box_from_polygon_any_winding(order):
    box = Box(np.array([0.3, 2.0, -0.5]), np.array([0.4, 0.25, 0.3]), np.radians(70))
    fp = box.footprint()[order]
    back = box_from_polygon(fp[:, 0], fp[:, 1], -box.top, -box.bottom)
    assert -np.pi / 4 - 1e-9 <= back.yaw < np.pi / 4
    np.testing.assert_allclose(np.sort(back.corners(), axis=0), np.sort(box.corners(), axis=0), atol=1e-9)


# ---- export round trip ---------------------------------------------------------------------------------------
def test_export_round_trip(procedural_root):
    root, images, folders = procedural_root
    for im, folder in zip(images, folders):
        for name in ("intrinsics.txt", "scene.txt", "annotation3Dfinal/index.json", "annotation3Dlayout/index.json",
                     "annotation2Dfinal/index.json"):
            assert (folder / name).is_file(), name
        assert len(list((folder / "image").glob("*.jpg"))) == 1
        assert len(list((folder / "extrinsics").glob("*.txt"))) == 1
        a, c = im.scene, im.scene.camera.position
        b = read_scene(folder, support=None).scene
        assert (b.camera.width, b.camera.height) == (a.camera.width, a.camera.height)
        np.testing.assert_allclose(b.camera.K, a.camera.K, atol=1e-6)
        np.testing.assert_allclose(b.camera.R, a.camera.R, atol=1e-9)
        np.testing.assert_allclose(b.camera.position, 0)  # SUN RGB-D's frame: the world moved by -c
        assert [(o.id, o.category, o.static) for o in b.objects] == [(o.id, o.category, o.static) for o in a.objects]
        for oa, ob in zip(a.objects, b.objects):
            np.testing.assert_allclose(np.sort(ob.box.corners(), axis=0), np.sort(oa.box.corners() - c, axis=0),
                                       atol=1e-6)
        assert b.layout.floor_z == pytest.approx(a.layout.floor_z - c[2])
        assert b.layout.ceiling_z == pytest.approx(a.layout.ceiling_z - c[2])
        np.testing.assert_allclose(b.layout.floor, a.layout.floor - c[:2], atol=1e-9)
        assert len(b.layout.walls) == len(a.layout.walls)
        for wa, wb in zip(a.layout.walls, b.layout.walls):
            np.testing.assert_allclose(wb, wa - c[:2], atol=1e-9)
        # the images: depth to the mm, the JPEG close to the render, box-ray instances = rendered instances
        rec = read_scene(folder)
        back = load_images(rec)
        np.testing.assert_allclose(back.depth, np.minimum(im.depth, 8.0), atol=5e-4 + 1e-6)  # whole millimetres
        assert np.abs(back.rgb.astype(int) - im.rgb).mean() < 4
        assert back.rgb_bytes == (folder / "image" / f"{a.scene_id}.jpg").read_bytes() and back.rgb_suffix == ".jpg"
        assert (back.instances == im.instances).mean() > 0.999
        # the policy leaves a procedural scene alone (it stands and rests exactly)
        assert rec.support["held_in_place"] == 0 and rec.support["snapped_to_floor"] == 0
        assert rec.support["stacked"] == 0


def test_export_open_side_becomes_a_camera_vertex(procedural_root, tmp_path):
    _, images, _ = procedural_root
    scene = images[0].scene
    walls = scene.layout.walls
    back_wall = min(range(len(walls)), key=lambda i: walls[i][:, 1].mean())  # the one behind the camera
    scene = type(scene)(**{**scene.__dict__})
    scene.layout = type(scene.layout)(scene.layout.floor_z, scene.layout.ceiling_z, scene.layout.floor,
                                      [w for i, w in enumerate(scene.layout.walls) if i != back_wall])
    folder = export_scene(scene, images[0].rgb, images[0].depth, tmp_path)
    b = read_scene(folder, support=None).scene
    assert len(b.layout.walls) == len(scene.layout.walls)
    c = scene.camera.position[:2]
    for wa, wb in zip(sorted(scene.layout.walls, key=lambda w: tuple(w.ravel())),
                      sorted(b.layout.walls, key=lambda w: tuple((w + c).ravel()))):
        np.testing.assert_allclose(wb + c, wa, atol=1e-9)


def test_export_is_atomic_and_refuses_to_overwrite(procedural_root, tmp_path, monkeypatch):
    _, images, _ = procedural_root
    im = images[0]
    folder = export_scene(im.scene, im.rgb, im.depth, tmp_path)
    with pytest.raises(SunRgbdError, match="already exists"):
        export_scene(im.scene, im.rgb, im.depth, tmp_path)
    before = _tree(tmp_path)
    export_scene(im.scene, im.rgb, im.depth, tmp_path, overwrite=True)
    assert sorted(_tree(tmp_path)) == sorted(before)  # same files, no leftovers
    # a failure half-way leaves neither the scene folder nor a temporary one
    import benchmark.scenes.sunrgbd.export as mod

    def broken(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(mod, "encode_depth", broken)
    other = type(im.scene)(**{**im.scene.__dict__, "scene_id": "other"})
    with pytest.raises(OSError, match="disk full"):
        export_scene(other, im.rgb, im.depth, tmp_path)
    assert sorted(p.name for p in (tmp_path / "procedural").iterdir()) == [folder.name]
    no_layout = type(im.scene)(**{**im.scene.__dict__, "scene_id": "flat", "layout": None})
    with pytest.raises(SunRgbdError, match="no layout"):
        export_scene(no_layout, im.rgb, im.depth, tmp_path)
    assert not (tmp_path / "procedural" / "flat").exists()


# ---- bad input ------------------------------------------------------------------------------------------------
@needs_fixture
def test_bad_scenes_are_skipped_with_their_reason(tmp_path):
    root = tmp_path / "SUNRGBD"
    good = _copy_scene(root, "img_0063")
    (_copy_scene(root, "no_intrinsics") / "intrinsics.txt").unlink()
    d8 = _copy_scene(root, "depth8")
    depth8 = d8 / "depth" / "img_0063_abs.png"
    cv2.imwrite(str(depth8), np.zeros((427, 561), np.uint8))
    bad_json = _copy_scene(root, "bad_json")
    (bad_json / "annotation3Dfinal" / "index.json").write_text('{"objects": [{"name": "chair", "polygon": [}')
    fixable = _copy_scene(root, "fixable_json")
    path = fixable / "annotation3Dfinal" / "index.json"
    path.write_text(path.read_text().replace('"name": "switch"', '"name": "switch\\"'))  # as some real files
    nolay = _copy_scene(root, "no_layout")
    lay = nolay / "annotation3Dlayout" / "index.json"
    lay.write_text(lay.read_text().replace('"room"', '"roomless"'))
    before = _tree(root)

    source = SunRgbdSource(root, split_file=SPLIT)
    ids = source.scene_ids()
    assert ids == ["kv1__b3dodata__fixable_json", "kv1__b3dodata__img_0063"]
    rep = source.report()
    assert rep["scenes_found"] == 6 and rep["scenes_read"] == 2 and rep["scenes_skipped"] == 4
    assert rep["skipped_by_reason"] == {"depth PNG not 16-bit": 1, "invalid JSON": 1, "missing intrinsics.txt": 1,
                                        "no layout": 1}
    detail = {s["scene"].split("/")[-1]: s["detail"] for s in rep["skipped"]}
    assert str(depth8) in detail["depth8"] and "8-bit" in detail["depth8"]
    assert "annotation3Dfinal/index.json" in detail["bad_json"] and "line 1" in detail["bad_json"]
    assert "intrinsics.txt" in detail["no_intrinsics"]
    assert rep["json_repaired_count"] == 1 and rep["object_entries_dropped"] == {"null entry": 6}
    fixed = source.read("kv1__b3dodata__fixable_json").scene
    assert [o.category for o in fixed.objects][-1] == "switch"
    assert _tree(root) == before  # reading writes nothing

    # direct reads: one clear error naming the file
    with pytest.raises(SkipScene, match="intrinsics.txt"):
        read_scene(root / "kv1" / "b3dodata" / "no_intrinsics")
    with pytest.raises(SkipScene, match="16-bit"):
        read_scene(d8)
    with pytest.raises(SkipScene, match="no layout"):
        read_scene(nolay)
    with pytest.raises(SunRgbdError, match="not a readable|no readable scene"):
        source.read("kv1__b3dodata__depth8")
    assert good.is_dir()


@needs_fixture
@pytest.mark.parametrize("edit, reason, kept", [
    (lambda objs: objs.__setitem__(4, None), "null entry", 6),
    (lambda objs: objs[4]["polygon"][0].update(X=objs[4]["polygon"][0]["X"][:3], Z=objs[4]["polygon"][0]["Z"][:3]),
     "polygon with fewer than 4 points", 6),
    (lambda objs: objs[4]["polygon"][0].update(Ymin=objs[4]["polygon"][0]["Ymax"]), "zero height", 6),
    (lambda objs: objs[4]["polygon"][0].update(Ymin="high"), "non-numeric polygon", 6),
])
def test_bad_object_entries_are_dropped_and_counted(tmp_path, edit, reason, kept):
    folder = _copy_scene(tmp_path)
    _edit_objects(folder, edit)
    rec = read_scene(folder)
    assert len(rec.scene.objects) == kept and 5 not in {o.id for o in rec.scene.objects}
    assert rec.dropped[reason] == 1 + (3 if reason == "null entry" else 0)
    if reason != "null entry":
        assert rec.dropped["null entry"] == 3


@needs_fixture
def test_unknown_name_is_an_obstacle_never_pushed(tmp_path):
    from benchmark.data.build import BuildConfig, simulate_scene

    folder = _copy_scene(tmp_path)
    _edit_objects(folder, lambda objs: objs[4].update(name="Flux Capacitor:2"))
    rec = read_scene(folder)
    obj = rec.scene.object(5)
    assert obj.category == "flux_capacitor" and obj.category not in PUSHED and not obj.immovable
    rows, _, counts, _ = simulate_scene(load_images(rec), np.random.default_rng(0), BuildConfig(), "train")
    assert counts["objects"] == 7 and all(r["object_id"] != 5 for r in rows)
    # as the chair it is pushed
    rows, _, _, _ = simulate_scene(load_images(read_scene(SCENE)), np.random.default_rng(0), BuildConfig(), "train")
    assert any(r["object_id"] == 5 for r in rows)


def test_root_without_scenes_is_a_clear_error(tmp_path):
    (tmp_path / "empty" / "kv1").mkdir(parents=True)
    with pytest.raises(SunRgbdError, match=str(tmp_path / "empty")):
        find_scene_folders(tmp_path / "empty")
    with pytest.raises(SunRgbdError, match="no SUN RGB-D scene folders"):
        SunRgbdSource(tmp_path / "empty")
    with pytest.raises(SunRgbdError, match="no such SUN RGB-D root"):
        SunRgbdSource(tmp_path / "missing")


# ---- end to end -----------------------------------------------------------------------------------------------
@needs_fixture
def test_build_dataset_from_a_sunrgbd_root(tmp_path, procedural_root):
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.data.format import load_pushes
    from benchmark.scenes.model import load_scene

    root = tmp_path / "SUNRGBD"
    _copy_scene(root)
    proc_root, images, folders = procedural_root
    small = min(range(len(images)), key=lambda i: len(images[i].scene.objects))
    shutil.copytree(folders[small], root / "procedural" / folders[small].name)
    (_copy_scene(root, "broken") / "intrinsics.txt").unlink()

    source = SunRgbdSource(root, split_file=SPLIT)
    out = tmp_path / "ds"
    manifest = build_dataset(source, out, BuildConfig(seed=0, outcomes=few_outcomes()), workers=1, progress=False)
    rep = manifest["build_report"]
    assert manifest["source"] == "sunrgbd" and manifest["counts"]["scenes"] == 2
    assert rep["scenes_found"] == 3 and rep["scenes_read"] == 2
    assert rep["skipped_by_reason"] == {"missing intrinsics.txt": 1}
    assert rep["objects_by_category"]["books"] >= 2 and rep["split"]["not_in_split_file"] == 1
    assert "official allsplit.mat" in manifest["conventions"]["split"]
    table = load_pushes(out)
    assert len(table) == manifest["counts"]["pushes"] > 0
    real = table[table["scene_id"] == "kv1__b3dodata__img_0063"]
    assert set(real["split"]) <= {"train", "val"} and len(real) > 0
    assert set(real["category"]) <= PUSHED and (real["image_width"] == 561).all()
    shard = out / "scenes" / "kv1__b3dodata__img_0063"
    assert (shard / "rgb.jpg").read_bytes() == (SCENE / "image" / "img_0063.jpg").read_bytes()  # the real JPEG
    back = load_scene(shard / "scene.json")
    assert back.source == "sunrgbd" and {o.category for o in back.objects} >= {"projector", "switch"}


@needs_fixture
def test_a_build_with_several_workers_equals_one_worker(tmp_path, procedural_root):
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.data.verify import verify_dataset

    root = tmp_path / "SUNRGBD"
    _copy_scene(root)
    _, _, folders = procedural_root
    for f in folders:
        shutil.copytree(f, root / "procedural" / f.name)
    config = BuildConfig(seed=0, outcomes=few_outcomes())
    one = build_dataset(SunRgbdSource(root, split_file=SPLIT), tmp_path / "one", config, workers=1, progress=False)
    two = build_dataset(SunRgbdSource(root, split_file=SPLIT), tmp_path / "two", config, workers=2, progress=False)
    assert one["counts"]["scenes"] == 3 and one["counts"]["pushes"] > 0
    assert two["checksum"] == one["checksum"] and two["scene_ids"] == one["scene_ids"]
    assert verify_dataset(tmp_path / "two", full=True)["checksum"] == one["checksum"]


def test_the_build_refuses_a_source_with_other_walls_than_its_physics(tmp_path, procedural_root):
    from benchmark.data.build import BuildConfig, build_dataset

    _, _, folders = procedural_root
    source = SunRgbdSource(folders[0].parent, wall_thickness=0.2)
    with pytest.raises(DatasetError, match="wall_thickness"):
        build_dataset(source, tmp_path / "ds", BuildConfig(seed=0, outcomes=few_outcomes()), workers=1, progress=False)


def test_cli_export_and_errors(tmp_path, capsys):
    from benchmark.cli import main

    out = tmp_path / "root"
    assert main(["data", "export-sunrgbd", "1", "--out", str(out), "--seed", "3"]) == 0
    folder = out / "procedural" / "proc-000000"
    assert (folder / "annotation3Dfinal" / "index.json").is_file()
    assert read_scene(folder).scene.objects
    assert main(["data", "export-sunrgbd", "1", "--out", str(out)]) == 2  # exists, no --overwrite
    assert "already exists" in capsys.readouterr().err
    assert main(["data", "export-sunrgbd", "lots", "--out", str(out)]) == 2
    assert "SCENES" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    code = main(["data", "build", "--source", "sunrgbd", "--root", str(empty), "--out", str(tmp_path / "ds"),
                 "--quiet"])
    assert code == 2 and str(empty) in capsys.readouterr().err


def test_cli_export_from_a_dataset_folder(tmp_path):
    from benchmark.cli import main
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.scenes.model import load_scene
    from benchmark.sources import ProceduralSource

    ds = tmp_path / "ds"
    build_dataset(ProceduralSource(scenes=1), ds, BuildConfig(seed=1, outcomes=few_outcomes()), workers=1, progress=False)
    out = tmp_path / "root"
    assert main(["data", "export-sunrgbd", str(ds), "--out", str(out)]) == 0
    a = load_scene(ds / "scenes" / "proc-000000" / "scene.json")
    rec = read_scene(out / "procedural" / "proc-000000", support=None)
    c = a.camera.position
    for oa, ob in zip(a.objects, rec.scene.objects):
        np.testing.assert_allclose(np.sort(ob.box.corners(), 0), np.sort(oa.box.corners() - c, 0), atol=1e-6)
    depth_mm = cv2.imread(str(ds / "scenes" / "proc-000000" / "depth.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(decode_depth(rec.depth_path), np.minimum(depth_mm / 1000.0, 8.0), atol=1e-6)
