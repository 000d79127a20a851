"""SUN RGB-D as a scene source: the paper's real images, their annotated boxes and room layout, rebuilt.

Reading (REFERENCE.md, "SUN RGB-D on disk", is binding):

* A *scene folder* is a folder with an ``image/`` folder, or with ``intrinsics.txt`` and an
  ``annotation3Dfinal/`` folder, anywhere under the root (all sensors; the deeper ``xtion/sun3ddata`` ones too).
  Folders whose name starts with '.' are never entered (an export's temporary folders).
* ``intrinsics.txt``: row-major 3x3 K. ``extrinsics/*.txt``: 3x4, the one named by the annotation's
  ``extrinsics`` key, else the last in sorted order; only its 3x3 rotation E is used (orthonormalised).
* ``image/*.jpg``: the image the models see, stored as is; its size gives the camera size.
* ``depth/*.png``: 16-bit, rotated right by 3 bits, millimetres, 0 invalid, clamped at 8 m.
* ``annotation3Dfinal/index.json``: ``objects[i]`` is null (skipped, counted) or ``{name, polygon:[{X, Z, Ymin,
  Ymax}]}`` in a frame with the camera at the origin and Y down. Object ``i`` gets id ``i + 1``. An optional
  ``"static": true`` (not in SUN RGB-D; our export writes it for static fixtures) marks the object static.
* ``annotation3Dlayout/index.json``: the object named ``room``: floor polygon (X, Z), ``Ymax`` = floor,
  ``Ymin`` = ceiling. A wall stands on every polygon edge except the two touching *the vertex at the camera*
  (the vertex nearest the camera, if it is within ``camera_vertex_radius`` of it). No room: skipped, 'no layout'.
* Scene id: the folder's path under the root with '/' replaced by '__' (``kv1__b3dodata__img_0063``).
* A scene that cannot be used is skipped with a short reason (``missing intrinsics.txt``, ``depth PNG not
  16-bit``, ``invalid JSON``, ``no layout``, ...) and counted in the build report; a bad object entry (null,
  a polygon of fewer than 4 points, zero height, ...) is dropped and counted by reason. Annotation JSON that
  does not parse gets one lenient repair (see :func:`read_json_lenient`) before the scene is skipped.

Frames: a JSON point ``p = (X, Y, Z)`` is ``p_up = (X, Z, -Y)`` in the world (the upright frame: x right,
y forward, z up; metres) and ``p_cam = E^T p`` in the OpenCV camera, so the camera sits at the world origin
with ``R = E^T M^T`` (world -> camera), ``M`` the map ``p -> p_up``. ``K`` then projects exactly as the
toolbox's ``project3dPtsTo2d`` does. A box's yaw and half sizes come from the minimum-area rectangle around
its polygon's points, so the winding does not matter; the yaw is brought into [-45, 45) degrees.

Support policy (annotated boxes float and overlap; applied by :func:`apply_support`, defaults in
:class:`SupportConfig`; tested on the real fixture, where it takes every box from "falls or slides while
settling" to "moves < 2 cm"). In this order:

1. *Floor and stacks*, boxes taken from the lowest bottom up: a box rests on the box below it whose top is
   within ``stack_snap`` under its bottom (or at most ``stack_sink`` above it) and whose footprint holds the
   box's centre (the nearest such top wins); else on the floor if its bottom is within ``floor_snap`` of
   ``layout.floor_z`` (above or below). Its bottom is moved onto that surface and its top stays where the
   annotator put it (the visible top face keeps its place in the image); only when that would leave less
   than ``min_height_kept`` of the annotated height does the whole box move instead.
2. *Held in place*: a movable box left with no support (books inside a bookshelf's box, a switch on a
   wall, a projector on an unannotated shelf) is made static. It stays an obstacle where it is annotated but
   is never pushed; without this it would fall through its container while settling.
3. *Walls*: a movable box that overlaps a wall slab as :class:`benchmark.sim.physics.Simulator` builds it
   (``wall_thickness`` thick behind the layout segment and reaching ``wall_thickness`` past both its ends; the
   room's inside found by the Simulator's rule) by at most ``wall_snap`` is moved out along the shortest way
   (separating axes), carrying the boxes that rest on it. A box overlapping more is left where it is and counted.
4. *Overlaps*: pairs that still interpenetrate (a chair tucked under a desk, books in their shelf) are left
   to :class:`benchmark.sim.physics.Simulator`, which never lets two boxes collide that overlap by more than
   ``overlap_tolerance`` when the scene is built.

The counts of every step go into the build report. Category names are normalised
(:func:`benchmark.scenes.categories.normalise_name`); every name is kept as an obstacle, the 50 of
``PUSHED_CATEGORIES`` are pushed, the static categories are immovable.

Split: the official ``allsplit.mat`` (``alltest`` -> test, ``trainvalsplit.train`` / ``.val`` -> train / val;
paths normalised: trailing slashes and prefixes up to the ``SUNRGBD`` folder dropped). A scene the file does
not list (or every scene, without a split file) gets :func:`benchmark.scenes.sources.hash_split`.

Export (:func:`export_scene`): any scene (procedural ones in practice) written in the same folder layout, each
scene folder atomically (temporary folder, then rename). The export moves the world so the camera is at the
origin, as SUN RGB-D's frame has it: reading back gives the scene translated by ``-camera.position``.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from benchmark.scenes.categories import PUSHED, is_static, normalise_name
from benchmark.errors import SunRgbdError
from benchmark.sim.physics import PhysicsConfig
from benchmark.scenes.model import Box, Camera, Layout, Scene, SceneObject
from benchmark.scenes.sources import SceneImages, hash_split

READER_VERSION = "sunrgbd-reader/1"
# p_up = M @ p_json: SUN RGB-D annotation frame (X right, Y down, Z forward) -> upright world (x, y, z up).
M_UPRIGHT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
DEPTH_CLAMP_M = 8.0  # SUN RGB-D toolbox: depth beyond 8 m is set to 8 m
SENSOR_FOLDERS = ("kv1", "kv2", "realsense", "xtion")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
ID_SEPARATOR = "__"  # scene id = the folder's path under the root with '/' -> '__'
DEFAULT_SPLIT_FILE = Path("SUNRGBDtoolbox") / "traintestSUNRGBD" / "allsplit.mat"


class SkipScene(SunRgbdError):
    """One scene folder cannot be read. ``reason`` is the short key counted in the build report."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{detail} (skipped: {reason})")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class SupportConfig:
    floor_snap: float = 0.30  # metres: a bottom this far above (or below) the floor is set onto it
    stack_snap: float = 0.15  # metres: a bottom this far above the top of the box under its centre rests on it
    stack_sink: float = 0.10  # metres: ... or this far below that top (sunk into it)
    wall_snap: float = 0.30  # metres: a movable box crossing a wall's face by at most this is moved back
    hold_unsupported: bool = True  # a movable box left without support is made static (never pushed)
    camera_vertex_radius: float = 0.25  # metres: a layout vertex this close to the camera (xy) is the camera's
    min_height_kept: float = 0.5  # a bottom snap keeps the top unless the height would fall under this fraction

    def to_dict(self) -> dict:
        return asdict(self)


# ---- small readers -------------------------------------------------------------------------------------------
def read_json_lenient(path: Path) -> tuple[object, bool]:
    """Parse a JSON file; on failure try simple repairs of known defects of real annotation files.

    Repairs: a stray backslash before a closing quote (``"wall\\"}``, as some SUN RGB-D files have), trailing
    commas, a byte-order mark. Returns ``(value, repaired)``; raises SkipScene('invalid JSON') otherwise.
    """
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SkipScene("unreadable file", f"{path}: cannot read ({e.strerror})") from None
    text = raw.decode("utf-8", errors="replace")
    try:
        return json.loads(text), False
    except json.JSONDecodeError as e:
        first = e
    fixed = text.lstrip("\ufeff")
    fixed = re.sub(r'\\"(?=\s*[,}\]])', '"', fixed)
    fixed = re.sub(r",(\s*[}\]])", r"\1", fixed)
    try:
        return json.loads(fixed), True
    except json.JSONDecodeError:
        raise SkipScene("invalid JSON", f"{path}: invalid JSON at line {first.lineno} column {first.colno}: "
                                        f"{first.msg} (not repairable)") from None


def read_matrix(path: Path, rows: int, cols: int, what: str) -> np.ndarray:
    """A whitespace-separated ``rows x cols`` matrix (row-major); SkipScene names the file otherwise."""
    try:
        values = [float(x) for x in path.read_text().split()]
    except OSError as e:
        raise SkipScene(f"unreadable {what}", f"{path}: cannot read ({e.strerror})") from None
    except ValueError:
        raise SkipScene(f"bad {what}", f"{path}: expected {rows * cols} numbers") from None
    if len(values) != rows * cols or not all(math.isfinite(v) for v in values):
        raise SkipScene(f"bad {what}", f"{path}: expected {rows * cols} finite numbers, got {len(values)}")
    return np.array(values).reshape(rows, cols)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from a JPEG or PNG header without decoding the pixels."""
    with open(path, "rb") as f:
        head = f.read(26)
        if head[:8] == b"\x89PNG\r\n\x1a\n":
            w, h = struct.unpack(">II", head[16:24])
            return int(w), int(h)
        if head[:2] == b"\xff\xd8":
            f.seek(2)
            while True:
                marker = f.read(2)
                if len(marker) < 2 or marker[0] != 0xFF:
                    break
                code = marker[1]
                if code in (0xD8, 0x01) or 0xD0 <= code <= 0xD7:
                    continue
                length = struct.unpack(">H", f.read(2))[0]
                if 0xC0 <= code <= 0xCF and code not in (0xC4, 0xC8, 0xCC):
                    h, w = struct.unpack(">xHH", f.read(5))
                    return int(w), int(h)
                f.seek(length - 2, 1)
    raise SkipScene("unreadable image", f"{path}: not a JPEG or PNG image (no size in its header)")


def png_format(path: Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG header."""
    with open(path, "rb") as f:
        head = f.read(29)
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise SkipScene("unreadable depth", f"{path}: not a PNG file")
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h), head[24], head[25]


def check_depth_png(path: Path) -> tuple[int, int]:
    """The size of a SUN RGB-D depth PNG; SkipScene('depth PNG not 16-bit') if it is not 16-bit grey."""
    w, h, bits, colour = png_format(path)
    if bits != 16 or colour != 0:
        kinds = {0: "grey", 2: "RGB", 3: "palette", 4: "grey+alpha", 6: "RGBA"}
        raise SkipScene("depth PNG not 16-bit", f"{path}: depth PNG must be 16-bit grey, got {bits}-bit "
                                                f"{kinds.get(colour, f'colour type {colour}')}")
    return w, h


def decode_depth(path: Path) -> np.ndarray:
    """SUN RGB-D depth PNG -> float32 metres: rotate right by 3 bits, millimetres, 0 invalid, clamp at 8 m."""
    import cv2

    check_depth_png(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise SkipScene("depth PNG not 16-bit", f"{path}: could not decode as a 16-bit grey PNG")
    mm = (raw >> 3) | (raw << 13)  # uint16 rotate right by 3
    return np.minimum(mm.astype(np.float32) / 1000.0, DEPTH_CLAMP_M)


def encode_depth(depth_m: np.ndarray) -> np.ndarray:
    """float metres -> the SUN RGB-D uint16 encoding (millimetres rotated left by 3 bits); 0 stays invalid."""
    mm = np.clip(np.round(np.nan_to_num(np.asarray(depth_m, np.float64)) * 1000.0), 0, 65535).astype(np.uint16)
    return (mm << 3) | (mm >> 13)


# ---- geometry ------------------------------------------------------------------------------------------------
def box_from_polygon(X, Z, ymin: float, ymax: float) -> Box:
    """The upright box of an annotation polygon (any winding): min-area rectangle of its (X, Z) points."""
    pts = np.stack([np.asarray(X, float), np.asarray(Z, float)], axis=1)  # upright (x, y)
    best = None
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            d = pts[j] - pts[i]
            length = float(np.hypot(*d))
            if length < 1e-9:
                continue
            u = d / length
            v = np.array([-u[1], u[0]])
            a, b = pts @ u, pts @ v
            area = (a.max() - a.min()) * (b.max() - b.min())
            if best is None or area < best[0] - 1e-12:
                best = (area, u, v, a, b)
    if best is None:
        raise ValueError("all polygon points coincide")
    _, u, v, a, b = best
    centre_xy = u * (a.max() + a.min()) / 2 + v * (b.max() + b.min()) / 2
    hx, hy = (a.max() - a.min()) / 2, (b.max() - b.min()) / 2
    yaw = math.atan2(u[1], u[0])
    k = math.floor((yaw + math.pi / 4) / (math.pi / 2))  # bring yaw into [-45, 45) degrees
    yaw -= k * math.pi / 2
    if k % 2:
        hx, hy = hy, hx
    z0, z1 = -ymax, -ymin  # Y is down: Ymax is the bottom
    return Box(np.array([centre_xy[0], centre_xy[1], (z0 + z1) / 2]), np.array([hx, hy, (z1 - z0) / 2]), yaw)


def camera_from_extrinsics(K: np.ndarray, E: np.ndarray, width: int, height: int) -> Camera:
    """The camera at the world origin with R = E^T M^T (world -> OpenCV camera)."""
    return Camera(width, height, np.asarray(K, float), np.zeros(3), E.T @ M_UPRIGHT.T)


def orthonormalise(E: np.ndarray, path: Path) -> np.ndarray:
    U, _, Vt = np.linalg.svd(E)
    R = U @ Vt
    if np.linalg.det(R) < 0 or np.abs(R - E).max() > 0.05:
        raise SkipScene("bad extrinsics", f"{path}: the 3x3 part is not a rotation")
    return R


def layout_from_room(room: dict, camera_xy: np.ndarray, radius: float, where: str) -> Layout:
    """Floor polygon, floor and ceiling heights and walls of a layout 'room' entry."""
    try:
        poly = room["polygon"][0]
        pts = np.stack([np.asarray(poly["X"], float), np.asarray(poly["Z"], float)], axis=1)
        floor_z, ceiling_z = -float(poly["Ymax"]), -float(poly["Ymin"])
    except (KeyError, IndexError, TypeError, ValueError):
        raise SkipScene("bad layout", f"{where}: the room entry has no polygon with X, Z, Ymin, Ymax") from None
    if len(pts) < 3 or not np.all(np.isfinite(pts)) or not (ceiling_z > floor_z):
        raise SkipScene("bad layout", f"{where}: the room needs >= 3 points and Ymin above Ymax")
    walls = [np.stack([pts[i], pts[(i + 1) % len(pts)]]) for i in sorted(_kept_edges(pts, camera_xy, radius))]
    return Layout(floor_z, ceiling_z, pts, walls)


def _point_in_box_footprint(xy: np.ndarray, box: Box, margin: float = 1e-6) -> bool:
    local = box.rotation()[:2, :2].T @ (np.asarray(xy, float) - box.center[:2])
    return bool(np.all(np.abs(local) <= box.half_extents[:2] + margin))


def _wall_rects(layout: Layout, camera_xy: np.ndarray, thickness: float):
    """Each wall as the Simulator builds it: the 4 corners (4, 2) of its slab's footprint, behind the segment
    and ``thickness`` longer at both ends (the room's inside found by the Simulator's rule)."""
    inside = layout.floor.mean(axis=0) if layout.floor is not None else camera_xy
    for seg in layout.walls:
        a, b = np.asarray(seg, float)
        length = float(np.hypot(*(b - a)))
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        mid = (a + b) / 2
        if np.dot(inside - mid, n) < 0:
            n = -n
        centre = mid - n * thickness / 2
        hd, hn = length / 2 + thickness, thickness / 2
        yield np.array([centre + sd * hd * d + sn * hn * n for sd, sn in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def _push_out(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """Separating-axis test of two rectangles (4, 2): the depth of overlap and the unit direction to move
    ``a`` by that depth to leave ``b`` (depth <= 0: they do not overlap)."""
    best, axis_best = math.inf, None
    for poly in (a, b):
        for i in range(2):
            e = poly[i + 1] - poly[i]
            axis = np.array([-e[1], e[0]]) / np.hypot(*e)
            pa, pb = a @ axis, b @ axis
            overlap = min(pa.max(), pb.max()) - max(pa.min(), pb.min())
            if overlap <= 0:
                return 0.0, axis
            if overlap < best:
                sign = 1.0 if pa.mean() >= pb.mean() else -1.0
                best, axis_best = overlap, axis * sign
    return best, axis_best


def apply_support(scene: Scene, config: SupportConfig = SupportConfig(),
                  wall_thickness: float = PhysicsConfig().wall_thickness) -> tuple[Scene, dict]:
    """The support policy of the module docstring; returns a new scene and the counts of each step.

    ``wall_thickness`` must be the Simulator's (``PhysicsConfig.wall_thickness``).
    """
    counts = {"snapped_to_floor": 0, "stacked": 0, "held_in_place": 0, "moved_out_of_wall": 0, "crossing_wall": 0}
    objects = [replace(o, box=Box(o.box.center.copy(), o.box.half_extents.copy(), o.box.yaw)) for o in scene.objects]
    layout = scene.layout
    if layout is None:
        return replace(scene, objects=objects), counts

    # 1. floor and stacks, lowest bottom first
    floor = layout.floor_z
    support_of: dict[int, int] = {}  # object id -> id of the box it rests on, 0 = the floor
    for o in sorted(objects, key=lambda o: (o.box.bottom, o.id)):
        bottom = o.box.bottom
        surface, kind, below = None, None, None
        best_gap = math.inf
        for b in objects:
            if b is o or b.box.bottom >= bottom - 1e-9:
                continue
            gap = bottom - b.box.top  # > 0: floats above b's top
            if -config.stack_sink <= gap <= config.stack_snap and abs(gap) < best_gap \
                    and _point_in_box_footprint(o.box.center[:2], b.box):
                surface, kind, below, best_gap = b.box.top, "stacked", b.id, abs(gap)
        if surface is None and abs(bottom - floor) <= config.floor_snap:
            surface, kind, below = floor, "snapped_to_floor", 0
        if surface is None:
            continue
        support_of[o.id] = below
        if abs(bottom - surface) < 1e-9:
            continue
        top = o.box.top
        height = top - surface
        if height >= config.min_height_kept * 2 * o.box.half_extents[2]:
            o.box.center[2] = (top + surface) / 2  # keep the top, move the bottom onto the surface
            o.box.half_extents[2] = height / 2
        else:
            o.box.center[2] = surface + o.box.half_extents[2]  # move the whole box
        counts[kind] += 1

    # 2. hold unsupported movable boxes in place
    if config.hold_unsupported:
        for i, o in enumerate(objects):
            if not o.immovable and o.id not in support_of:
                objects[i] = replace(o, static=True)
                counts["held_in_place"] += 1

    # 3. walls: move movable boxes out of the wall slabs, carrying what rests on them
    walls = list(_wall_rects(layout, scene.camera.position[:2], wall_thickness))
    by_id = {o.id: o for o in objects}

    def carried(oid: int) -> list[SceneObject]:
        out, todo = [], [oid]
        while todo:
            k = todo.pop()
            out.append(by_id[k])
            todo.extend(i for i, s in support_of.items() if s == k and i != k)
        return out

    for o in sorted(objects, key=lambda o: (o.box.bottom, o.id)):
        if o.immovable:
            continue
        crossing, moved_any = False, False
        for _ in range(4):  # a box in a corner may need a second wall's correction
            moved = False
            for wall in walls:
                depth, direction = _push_out(o.box.footprint(), wall)
                if depth <= 1e-4:
                    continue
                if depth > config.wall_snap:
                    crossing = True
                    continue
                for c in carried(o.id):
                    c.box.center[:2] += direction * (depth + 1e-3)
                moved = True
            moved_any |= moved
            if not moved:
                break
        counts["moved_out_of_wall"] += moved_any
        counts["crossing_wall"] += crossing
    return replace(scene, objects=objects), counts


def box_instances(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Object id per pixel where the pixel-centre camera ray first hits that object's box (0: none), and the
    distance along the camera z axis to that hit (0: none). ``(H, W) uint16, (H, W) float32``.

    A vectorised slab test per box, over the pixels of the box's projected bounding rectangle only.
    """
    cam = scene.camera
    W, H = cam.width, cam.height
    ids = np.zeros((H, W), np.uint16)
    best = np.full((H, W), np.inf, np.float32)
    us, vs = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    pix = np.stack([us, vs, np.ones_like(us)], axis=-1)  # (H, W, 3)
    # world ray directions scaled so that the camera-axis depth is 1: t below is the camera-z distance
    dirs = (pix @ np.linalg.inv(cam.K).T @ cam.R).astype(np.float32)  # (H, W, 3)
    for obj in scene.objects:
        box = obj.box
        uv, z = cam.project(box.corners())
        if np.all(z <= 1e-3):
            continue  # wholly behind the camera
        if np.all(z > 1e-3):
            x0, y0 = np.clip(np.floor(uv.min(axis=0)).astype(int), 0, [W, H])
            x1, y1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 1, 0, [W, H])
        else:  # the box straddles the camera plane: test every pixel
            x0, y0, x1, y1 = 0, 0, W, H
        if x1 <= x0 or y1 <= y0:
            continue
        d = dirs[y0:y1, x0:x1]
        c, s_ = math.cos(box.yaw), math.sin(box.yaw)
        rel = np.asarray(cam.position, float) - box.center
        o = (c * rel[0] + s_ * rel[1], -s_ * rel[0] + c * rel[1], rel[2])  # camera in the box frame
        dl = (c * d[..., 0] + s_ * d[..., 1], -s_ * d[..., 0] + c * d[..., 1], d[..., 2])
        t_near = np.full(d.shape[:2], -np.inf, np.float32)
        t_far = np.full(d.shape[:2], np.inf, np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):
                t1 = (-box.half_extents[k] - o[k]) / dl[k]
                t2 = (box.half_extents[k] - o[k]) / dl[k]
                t_near = np.fmax(t_near, np.minimum(t1, t2))  # NaN (ray in the slab's plane): no bound
                t_far = np.fmin(t_far, np.maximum(t1, t2))
        region = best[y0:y1, x0:x1]
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < region)
        region[hit] = t_near[hit]
        ids[y0:y1, x0:x1][hit] = obj.id
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
    return ids, depth


# ---- one scene folder ----------------------------------------------------------------------------------------
def is_scene_folder(folder: Path) -> bool:
    if (folder / "image").is_dir():
        return True
    return (folder / "intrinsics.txt").is_file() and (folder / "annotation3Dfinal").is_dir()


def find_scene_folders(root: str | os.PathLike) -> list[Path]:
    """Every scene folder under ``root`` (sorted); SunRgbdError naming the root if there is none."""
    root = Path(root)
    if not root.is_dir():
        raise SunRgbdError(f"{root}: no such SUN RGB-D root folder")
    found = []
    for dirpath, dirnames, _ in os.walk(root):
        folder = Path(dirpath)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        if is_scene_folder(folder):
            found.append(folder)
            dirnames[:] = []  # a scene's own folders (image/, fullres/, ...) are not scenes
    if not found:
        raise SunRgbdError(f"{root}: no SUN RGB-D scene folders under this root (a scene folder holds an image/ "
                           "folder, or intrinsics.txt and an annotation3Dfinal/ folder)")
    return sorted(found)


def _first_file(folder: Path, suffixes, prefer: str | None = None) -> Path | None:
    if not folder.is_dir():
        return None
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)
    if prefer:
        for p in files:
            if p.name == prefer:
                return p
    return files[0] if files else None


@dataclass
class SunRgbdScene:
    """One scene folder read: the scene (support policy applied if asked), its files and what was dropped."""

    scene: Scene
    folder: Path
    image_path: Path
    depth_path: Path
    scene_type: str = ""
    dropped: Counter = field(default_factory=Counter)  # object entries skipped, by reason
    repaired: list[str] = field(default_factory=list)  # files whose JSON needed a repair
    support: dict = field(default_factory=dict)  # the support policy's counts


def read_scene(folder: str | os.PathLike, scene_id: str | None = None,
               support: SupportConfig | None = SupportConfig()) -> SunRgbdScene:
    """Read one scene folder (annotations, camera, layout; image and depth headers only).

    Raises :class:`SkipScene` (a SunRgbdError naming the file) when the scene cannot be used.
    ``support=None`` returns the boxes as annotated.
    """
    folder = Path(folder)
    scene_id = scene_id or folder.name
    intr = folder / "intrinsics.txt"
    if not intr.is_file():
        raise SkipScene("missing intrinsics.txt", f"{intr}: missing")
    K = read_matrix(intr, 3, 3, "intrinsics")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SkipScene("bad intrinsics", f"{intr}: focal lengths must be > 0")
    ann_path = folder / "annotation3Dfinal" / "index.json"
    if not ann_path.is_file():
        raise SkipScene("missing annotation3Dfinal", f"{ann_path}: missing")
    repaired = []
    ann, fixed = read_json_lenient(ann_path)
    if fixed:
        repaired.append(str(ann_path))
    if not isinstance(ann, dict) or not isinstance(ann.get("objects", []), list):
        raise SkipScene("bad annotation", f"{ann_path}: expected an object with an 'objects' list")

    file_list = ann.get("fileList") or []
    prefer = Path(str(file_list[0])).name if file_list else None
    image = _first_file(folder / "image", IMAGE_SUFFIXES, prefer)
    if image is None:
        raise SkipScene("missing image", f"{folder / 'image'}: no .jpg or .png image")
    width, height = image_size(image)
    depth = _first_file(folder / "depth", (".png",))
    if depth is None:
        raise SkipScene("missing depth", f"{folder / 'depth'}: no .png depth image")
    dw, dh = check_depth_png(depth)
    if (dw, dh) != (width, height):
        raise SkipScene("depth size differs from image", f"{depth}: {dw}x{dh}, the image {image} is {width}x{height}")

    ext_dir = folder / "extrinsics"
    ext_files = sorted(ext_dir.glob("*.txt")) if ext_dir.is_dir() else []
    if not ext_files:
        raise SkipScene("missing extrinsics", f"{ext_dir}: no extrinsics .txt file")
    named = ann.get("extrinsics")
    ext = next((p for p in ext_files if named and p.name == str(named)), ext_files[-1])
    E = orthonormalise(read_matrix(ext, 3, 4, "extrinsics")[:, :3], ext)
    camera = camera_from_extrinsics(K, E, width, height)

    lay_path = folder / "annotation3Dlayout" / "index.json"
    if not lay_path.is_file():
        raise SkipScene("no layout", f"{lay_path}: missing")
    lay, fixed = read_json_lenient(lay_path)
    if fixed:
        repaired.append(str(lay_path))
    entries = (lay.get("objects") or []) if isinstance(lay, dict) else []
    rooms = [o for o in entries if isinstance(o, dict) and str(o.get("name", "")).strip().lower() == "room"]
    if not rooms:
        raise SkipScene("no layout", f"{lay_path}: no object named 'room'")
    layout = layout_from_room(rooms[0], camera.position[:2], (support or SupportConfig()).camera_vertex_radius,
                              str(lay_path))

    objects, dropped = [], Counter()
    for i, entry in enumerate(ann.get("objects", [])):
        obj, why = _object(entry, i + 1)
        if obj is None:
            dropped[why] += 1
        else:
            objects.append(obj)
    if not objects:
        raise SkipScene("no objects", f"{ann_path}: no usable object box")

    scene_type = ""
    if (folder / "scene.txt").is_file():
        scene_type = (folder / "scene.txt").read_text(errors="replace").strip()
    scene = Scene(scene_id=scene_id, camera=camera, objects=objects, layout=layout, source="sunrgbd")
    counts: dict = {}
    if support is not None:
        scene, counts = apply_support(scene, support)
    return SunRgbdScene(scene, folder, image, depth, scene_type, dropped, repaired, counts)


def _object(entry, oid: int) -> tuple[SceneObject | None, str]:
    """One annotation3Dfinal entry -> a scene object, or (None, the reason it is dropped)."""
    if entry is None:
        return None, "null entry"
    if not isinstance(entry, dict):
        return None, "not an object"
    name = normalise_name(str(entry.get("name") or ""))
    if not name:
        return None, "no name"
    poly = entry.get("polygon")
    if not isinstance(poly, list) or not poly or not isinstance(poly[0], dict):
        return None, "no polygon"
    p = poly[0]
    X, Z = p.get("X"), p.get("Z")
    if not isinstance(X, list) or not isinstance(Z, list) or len(X) != len(Z) or len(X) < 4:
        return None, "polygon with fewer than 4 points"
    try:
        X, Z = [float(v) for v in X], [float(v) for v in Z]
        ymin, ymax = float(p["Ymin"]), float(p["Ymax"])
    except (KeyError, TypeError, ValueError):
        return None, "non-numeric polygon"
    if not all(math.isfinite(v) for v in [*X, *Z, ymin, ymax]):
        return None, "non-numeric polygon"
    if not ymax - ymin > 1e-6:
        return None, "zero height"
    try:
        box = box_from_polygon(X, Z, ymin, ymax)
    except ValueError:
        return None, "zero footprint"
    if np.any(box.half_extents[:2] < 1e-4):
        return None, "zero footprint"
    if oid > 65535:
        return None, "too many objects"
    static = entry.get("static") is True  # not in SUN RGB-D; written by our export for static fixtures
    return SceneObject(oid, name, box, static), ""


def load_images(record: SunRgbdScene) -> SceneImages:
    """The scene's real image (its bytes kept as is), decoded depth and box-ray instances."""
    import cv2

    data = record.image_path.read_bytes()
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SkipScene("unreadable image", f"{record.image_path}: cannot decode")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    cam = record.scene.camera
    if rgb.shape[:2] != (cam.height, cam.width):
        raise SkipScene("unreadable image", f"{record.image_path}: decoded size differs from its header")
    depth = decode_depth(record.depth_path)
    instances, _ = box_instances(record.scene)
    suffix = ".jpg" if record.image_path.suffix.lower() in (".jpg", ".jpeg") else record.image_path.suffix.lower()
    return SceneImages(record.scene, rgb, depth, instances, rgb_bytes=data, rgb_suffix=suffix)


# ---- the official split --------------------------------------------------------------------------------------
def normalise_split_path(path: str) -> str:
    """'/n/fs/sun3d/data/SUNRGBD/kv1/b3dodata/img_0063/' -> 'kv1/b3dodata/img_0063'."""
    parts = [p for p in str(path).strip().replace("\\", "/").split("/") if p not in ("", ".")]
    lower = [p.lower() for p in parts]
    if "sunrgbd" in lower:
        parts = parts[len(lower) - 1 - lower[::-1].index("sunrgbd") + 1:]
    else:
        for i, p in enumerate(lower):
            if p in SENSOR_FOLDERS:
                parts = parts[i:]
                break
    return "/".join(parts)


def _strings(x):
    if isinstance(x, str):
        yield x
    elif isinstance(x, np.ndarray):
        if x.dtype.kind in "US":
            for s in x.ravel():
                yield str(s)
        elif x.dtype.names:
            for n in x.dtype.names:
                yield from _strings(x[n])
        else:
            for e in x.ravel():
                yield from _strings(e)


@dataclass
class SplitFile:
    path: str
    splits: dict[str, str]  # normalised scene path -> train | val | test

    def counts(self) -> dict[str, int]:
        return dict(sorted(Counter(self.splits.values()).items()))

    def split_of_folder(self, folder: Path) -> str | None:
        """The split of a scene folder, matched by the longest suffix of its path listed in the file."""
        parts = Path(folder).resolve().parts
        for i in range(len(parts)):
            s = self.splits.get("/".join(parts[i:]))
            if s is not None:
                return s
        return None


def read_split_file(path: str | os.PathLike) -> SplitFile:
    """Parse ``allsplit.mat``: alltest -> test, trainvalsplit.train / .val -> train / val (alltrain rest: train)."""
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise SunRgbdError(f"{path}: no such split file (SUNRGBDtoolbox/traintestSUNRGBD/allsplit.mat)")
    try:
        m = scipy.io.loadmat(str(path))
    except Exception as e:  # scipy raises several types for a file that is not MATLAB v5
        raise SunRgbdError(f"{path}: not a readable MATLAB split file ({e})") from None
    for key in ("alltrain", "alltest"):
        if key not in m:
            raise SunRgbdError(f"{path}: field '{key}' missing (expected alltrain, alltest, trainvalsplit)")
    splits: dict[str, str] = {}
    for p in _strings(m["alltrain"]):
        splits[normalise_split_path(p)] = "train"
    tv = m.get("trainvalsplit")
    if tv is not None and tv.dtype.names:
        for name in ("train", "val"):
            if name in tv.dtype.names:
                for p in _strings(tv[name]):
                    splits[normalise_split_path(p)] = name
    for p in _strings(m["alltest"]):
        key = normalise_split_path(p)
        if splits.get(key, "test") != "test":
            raise SunRgbdError(f"{path}: {p!r} is listed in both alltrain and alltest")
        splits[key] = "test"
    return SplitFile(str(path), splits)


# ---- the scene source ----------------------------------------------------------------------------------------
class SunRgbdSource:
    """SUN RGB-D scene folders under ``root`` as a :class:`benchmark.scenes.sources.SceneSource`.

    ``split_file``: allsplit.mat; default: ``<root>/SUNRGBDtoolbox/traintestSUNRGBD/allsplit.mat`` or the same
    beside the root, if present; else the hash split. ``limit``: use at most this many readable scenes (in
    sorted folder order). Scene folders are found when the source is made (SunRgbdError naming the root if
    there is none); annotations are read (to skip bad scenes and count) in the main process when
    ``scene_ids()`` is first called; ``load`` reads the scene again with its images, in the worker.
    """

    name = "sunrgbd"

    def __init__(self, root: str | os.PathLike, split_file: str | os.PathLike | None = None,
                 limit: int | None = None, support: SupportConfig = SupportConfig()):
        self.root = Path(root).resolve()
        if not self.root.is_dir():
            raise SunRgbdError(f"{root}: no such SUN RGB-D root folder")
        if limit is not None and limit < 1:
            raise SunRgbdError(f"limit: must be a positive number of scenes, got {limit}")
        self.limit = limit
        self.support = support
        if split_file is None:
            for cand in (self.root / DEFAULT_SPLIT_FILE, self.root.parent / DEFAULT_SPLIT_FILE):
                if cand.is_file():
                    split_file = cand
                    break
        self.split = read_split_file(split_file) if split_file is not None else None
        self._found = find_scene_folders(self.root)  # fails early, naming the root, if there is none
        self._folders: dict[str, Path] | None = None  # scene id -> folder of the readable scenes
        self._splits: dict[str, str] = {}
        self._report: dict | None = None

    def params(self) -> dict:
        return {
            "root": str(self.root),
            "scenes": self.limit,
            "split_file": self.split.path if self.split else None,
            "split_rule": ("official allsplit.mat (alltest -> test, trainvalsplit train/val); unlisted scenes: "
                           "hash of (seed, scene_id) in proportions 2666:2619:5050") if self.split else
                          "hash of (seed, scene_id) in proportions 2666:2619:5050 (no split file)",
            "support": self.support.to_dict(),
            "reader": READER_VERSION,
        }

    def scene_id_of(self, folder: Path) -> str:
        rel = Path(folder).resolve().relative_to(self.root)
        return ID_SEPARATOR.join(rel.parts) if rel.parts else Path(folder).name

    def _scan(self) -> None:
        folders = self._found
        ok: dict[str, Path] = {}
        skipped: list[dict] = []
        reasons, dropped, categories, pushable, support, types = (Counter() for _ in range(6))
        repaired: list[str] = []
        split_counts, unlisted = Counter(), 0
        examined = 0
        for folder in folders:
            if self.limit is not None and len(ok) >= self.limit:
                break
            examined += 1
            sid = self.scene_id_of(folder)
            rel = str(folder.relative_to(self.root)) or "."
            try:
                rec = read_scene(folder, sid, self.support)
            except SkipScene as e:
                reasons[e.reason] += 1
                skipped.append({"scene": rel, "reason": e.reason, "detail": e.detail})
                continue
            ok[sid] = folder
            dropped.update(rec.dropped)
            repaired.extend(rec.repaired)
            support.update(rec.support)
            types[rec.scene_type or "?"] += 1
            for o in rec.scene.objects:
                categories[o.category] += 1
                if o.category in PUSHED and not is_static(o.category, o.static):
                    pushable[o.category] += 1
            s = self.split.split_of_folder(folder) if self.split else None
            if s is None:
                unlisted += 1
            else:
                self._splits[sid] = s
            split_counts[s or "hash"] += 1
        self._folders = ok
        self._report = {
            "root": str(self.root),
            "scenes_found": len(folders),
            "scenes_examined": examined,
            "scenes_read": len(ok),
            "scenes_skipped": len(skipped),
            "skipped_by_reason": dict(sorted(reasons.items())),
            "skipped": skipped[:200],
            "json_repaired": repaired[:200],
            "json_repaired_count": len(repaired),
            "objects": int(sum(categories.values())),
            "objects_by_category": dict(categories.most_common()),
            "pushable_objects_by_category": dict(pushable.most_common()),
            "object_entries_dropped": dict(sorted(dropped.items())),
            "support": dict(sorted(support.items())),
            "scene_types": dict(types.most_common()),
            "split": {
                "file": self.split.path if self.split else None,
                "scenes_by_split": dict(sorted(split_counts.items())),  # 'hash': not listed / no file
                "not_in_split_file": unlisted if self.split else None,
            },
            "limit": self.limit,
        }

    def scene_ids(self) -> list[str]:
        if self._folders is None:
            self._scan()
        return list(self._folders)

    def report(self) -> dict:
        if self._report is None:
            self._scan()
        return self._report

    def folder_of(self, scene_id: str) -> Path:
        if self._folders is None:
            self._scan()
        try:
            return self._folders[scene_id]
        except KeyError:
            raise SunRgbdError(f"{self.root}: no readable scene with id {scene_id!r}") from None

    def read(self, scene_id: str) -> SunRgbdScene:
        return read_scene(self.folder_of(scene_id), scene_id, self.support)

    def load(self, scene_id: str, rng: np.random.Generator) -> SceneImages:
        return load_images(self.read(scene_id))

    def split_of(self, scene_id: str, seed: int) -> str:
        if self._folders is None:
            self._scan()
        return self._splits.get(scene_id) or hash_split(scene_id, seed)


# ---- export: any scene in the SUN RGB-D folder layout --------------------------------------------------------
EXPORT_EXTRINSICS = "00000000000000.txt"


def _kept_edges(poly: np.ndarray, camera_xy: np.ndarray, radius: float) -> set[int]:
    """Indices i of the polygon edges (i, i+1) that the reader turns into walls."""
    n = len(poly)
    dist = np.hypot(*(poly - camera_xy).T)
    cam_vertex = int(np.argmin(dist)) if dist.min() <= radius else -1
    return {i for i in range(n) if cam_vertex not in (i, (i + 1) % n)
            and np.hypot(*(poly[(i + 1) % n] - poly[i])) >= 1e-6}


def _room_polygon(layout: Layout, camera_xy: np.ndarray, radius: float, scene_id: str) -> np.ndarray:
    """The floor polygon to write so that reading it back gives ``layout.walls``."""
    if layout.floor is None:
        raise SunRgbdError(f"scene {scene_id!r}: the layout has no floor polygon; SUN RGB-D needs one")
    poly = np.asarray(layout.floor, float)
    n = len(poly)

    def edge_index(seg) -> int | None:
        a, b = np.asarray(seg, float)
        for i in range(n):
            p, q = poly[i], poly[(i + 1) % n]
            if (np.allclose(a, p, atol=1e-6) and np.allclose(b, q, atol=1e-6)) or \
                    (np.allclose(a, q, atol=1e-6) and np.allclose(b, p, atol=1e-6)):
                return i
        return None

    edges = [edge_index(w) for w in layout.walls]
    if None in edges:
        raise SunRgbdError(f"scene {scene_id!r}: a wall is not an edge of the floor polygon; not expressible "
                           "in the SUN RGB-D layout format")
    walls = set(edges)
    if walls == _kept_edges(poly, camera_xy, radius):
        return poly
    missing = sorted(set(range(n)) - walls)
    near = np.hypot(*(poly - camera_xy).T).min() <= radius
    if len(missing) == 1 and not near:  # the open side: a vertex at the camera on that edge, as annotators do
        i = missing[0]
        return np.concatenate([poly[: i + 1], camera_xy[None, :], poly[i + 1:]])
    raise SunRgbdError(f"scene {scene_id!r}: its walls cannot be written in the SUN RGB-D layout format (walls "
                       "stand on every floor-polygon edge except the two at a vertex within "
                       f"{radius} m of the camera)")


def export_scene(scene: Scene, rgb: np.ndarray, depth: np.ndarray, root: str | os.PathLike,
                 folder: str | None = None, overwrite: bool = False,
                 camera_vertex_radius: float = SupportConfig().camera_vertex_radius) -> Path:
    """Write one scene in the SUN RGB-D folder layout under ``root / folder`` (default ``procedural/<id>``).

    Atomic: everything goes into a hidden temporary folder renamed into place at the end, so the folder
    either is complete or does not exist. Refuses an existing folder unless ``overwrite``.
    """
    import cv2

    root = Path(root)
    final = root / (folder or f"procedural/{scene.scene_id}")
    if final.exists() and not overwrite:
        raise SunRgbdError(f"{final}: already exists (use overwrite to replace it)")
    cam = scene.camera
    if rgb.shape[:2] != (cam.height, cam.width) or depth.shape[:2] != (cam.height, cam.width):
        raise SunRgbdError(f"scene {scene.scene_id!r}: image {rgb.shape[:2]} / depth {depth.shape[:2]} differ from "
                           f"the camera size {(cam.height, cam.width)}")
    if scene.layout is None:
        raise SunRgbdError(f"scene {scene.scene_id!r}: no layout; SUN RGB-D scenes without one are skipped on reading")
    c = np.asarray(cam.position, float)
    E = M_UPRIGHT.T @ cam.R.T  # p_json = M^T (p_world - c) and R = E^T M^T
    room = _room_polygon(scene.layout, c[:2], camera_vertex_radius, scene.scene_id)

    entries: list = []
    for o in sorted(scene.objects, key=lambda o: o.id):
        if o.id > len(entries) + 1:
            entries.extend([None] * (o.id - 1 - len(entries)))  # keep ids: object i is entry i - 1
        fp = o.box.footprint() - c[:2]
        entry = {"name": o.category, "polygon": [{
            "Ymin": -(o.box.top - c[2]), "Ymax": -(o.box.bottom - c[2]), "rectangle": True,
            "X": fp[:, 0].tolist(), "Z": fp[:, 1].tolist()}]}
        if o.static:
            entry["static"] = True
        entries.append(entry)
    image_name = f"{scene.scene_id}.jpg"
    ann3d = {"name": scene.scene_id, "frames": [{}], "objects": entries, "extrinsics": EXPORT_EXTRINSICS,
             "conflictList": [None], "fileList": [image_name]}
    rel = room - c[:2]
    layout3d = {"name": scene.scene_id, "frames": [{}], "extrinsics": EXPORT_EXTRINSICS, "fileList": [image_name],
                "objects": [{"name": "room", "polygon": [{
                    "Ymin": -(scene.layout.ceiling_z - c[2]), "Ymax": -(scene.layout.floor_z - c[2]),
                    "rectangle": False, "X": rel[:, 0].tolist(), "Z": rel[:, 1].tolist()}]}]}
    polys, names = [], []
    for o in scene.objects:
        uv, z = cam.project(o.box.corners())
        if np.any(z <= 1e-3):
            continue
        hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
        polys.append({"x": np.round(hull[:, 0]).astype(int).tolist(), "y": np.round(hull[:, 1]).astype(int).tolist(),
                      "object": len(names)})
        names.append({"name": o.category})
    ann2d = {"name": scene.scene_id, "frames": [{"polygon": polys}], "objects": names,
             "extrinsics": EXPORT_EXTRINSICS, "conflictList": [None], "fileList": [image_name]}

    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{final.name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        for sub in ("image", "depth", "extrinsics", "annotation3Dfinal", "annotation3Dlayout", "annotation2Dfinal"):
            (tmp / sub).mkdir(parents=True)
        ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, 95])
        if not ok:
            raise SunRgbdError(f"scene {scene.scene_id!r}: could not encode the image as JPEG")
        (tmp / "image" / image_name).write_bytes(jpg.tobytes())
        ok, png = cv2.imencode(".png", encode_depth(depth))
        if not ok:
            raise SunRgbdError(f"scene {scene.scene_id!r}: could not encode the depth PNG")
        (tmp / "depth" / f"{scene.scene_id}.png").write_bytes(png.tobytes())
        (tmp / "intrinsics.txt").write_text("\n".join(" ".join(f"{v:.9f}" for v in row) for row in cam.K) + "\n")
        ext = np.concatenate([E, np.zeros((3, 1))], axis=1)
        (tmp / "extrinsics" / EXPORT_EXTRINSICS).write_text(
            "\n".join(" ".join(f"{v:.12f}" for v in row) for row in ext) + "\n")
        (tmp / "annotation3Dfinal" / "index.json").write_text(json.dumps(ann3d, indent=1))
        (tmp / "annotation3Dlayout" / "index.json").write_text(json.dumps(layout3d, indent=1))
        (tmp / "annotation2Dfinal" / "index.json").write_text(json.dumps(ann2d))
        (tmp / "scene.txt").write_text(scene.source or "procedural")
        if final.exists():  # overwrite: move the old folder aside, put the new one in, then delete the old
            old = final.parent / f".old-{final.name}-{os.getpid()}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final
