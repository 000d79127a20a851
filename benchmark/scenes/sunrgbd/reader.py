"""One SUN RGB-D scene folder read into a :class:`benchmark.scenes.model.Scene`, and its images loaded.

The reading rules are in the package docstring (``benchmark.scenes.sunrgbd``). Instances of a real image
are the boxes hit first by each pixel's ray (:func:`box_instances`).
"""

from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmark.errors import SunRgbdError
from benchmark.files.images import decode_rgb
from benchmark.scenes.categories import normalise_name
from benchmark.scenes.geometry import WALL_THICKNESS, ray_box_interval
from benchmark.scenes.model import Scene, SceneObject
from benchmark.scenes.model import SceneImages
from benchmark.scenes.sunrgbd.files import (SkipScene, check_depth_png, decode_depth, image_size, read_json_lenient,
                                            read_matrix, skip)
from benchmark.scenes.sunrgbd.frames import box_from_polygon, camera_from_extrinsics, layout_from_room, orthonormalise
from benchmark.scenes.sunrgbd.support import SupportConfig, apply_support

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def box_instances(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Object id per pixel where the pixel-centre camera ray first hits that object's box (0: none), and the
    distance along the camera z axis to that hit (0: none). ``(H, W) uint16, (H, W) float32``.

    :func:`benchmark.scenes.geometry.ray_box_interval` in float32 per box, over the pixels of the box's
    projected bounding rectangle only.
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
        t_near, t_far, _ = ray_box_interval(cam.position, dirs[y0:y1, x0:x1], box, np.float32)
        region = best[y0:y1, x0:x1]
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < region)
        region[hit] = t_near[hit]
        ids[y0:y1, x0:x1][hit] = obj.id
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
    return ids, depth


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
               support: SupportConfig | None = SupportConfig(),
               wall_thickness: float = WALL_THICKNESS) -> SunRgbdScene:
    """Read one scene folder (annotations, camera, layout; image and depth headers only).

    Raises :class:`SkipScene` (a SunRgbdError naming the file) when the scene cannot be used.
    ``support=None`` returns the boxes as annotated; else the support policy is applied with the build's
    ``wall_thickness``.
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
        scene, counts = apply_support(scene, support, wall_thickness)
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
    try:
        data = record.image_path.read_bytes()
    except OSError as e:
        raise SkipScene("unreadable image", f"{record.image_path}: cannot read ({e.strerror})") from None
    rgb = decode_rgb(data, str(record.image_path), error=skip("unreadable image"))
    cam = record.scene.camera
    if rgb.shape[:2] != (cam.height, cam.width):
        raise SkipScene("unreadable image", f"{record.image_path}: decoded size differs from its header")
    depth = decode_depth(record.depth_path)
    instances, _ = box_instances(record.scene)
    suffix = ".jpg" if record.image_path.suffix.lower() in (".jpg", ".jpeg") else record.image_path.suffix.lower()
    return SceneImages(record.scene, rgb, depth, instances, rgb_bytes=data, rgb_suffix=suffix)
