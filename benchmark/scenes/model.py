"""The scene model: one plain description shared by every scene source (procedural rooms, SUN RGB-D).

It knows nothing about physics or rendering. Frame and units (docs/conventions.md, "World frame and units"): the
SUN RGB-D upright frame in metres, x right, y forward (the camera's viewing direction projected on the floor), z up.

The *scene JSON* is the documented, hand-writable form of a :class:`Scene`::

    {
      "scene_id": "my-room",                      # any string without '/'
      "source": "hand",                           # free text: procedural | sunrgbd | hand | ...
      "camera": {
        "width": 640, "height": 480,              # image size in pixels
        "K": [[520, 0, 320], [0, 520, 240], [0, 0, 1]],   # intrinsics, row-major 3x3
        "position": [0, 0, 1.2],                  # camera centre in the world frame, metres
        "R": [[...], [...], [...]]                # optional: world -> camera rotation (OpenCV camera: x right,
                                                  #   y down, z forward); or give "pitch_deg": 15 instead
      },
      "objects": [
        {"id": 1, "category": "box",              # id: positive integer, unique (also the instance-mask value)
         "center": [0, 2, 0.25],                  # box centre, metres
         "half_extents": [0.25, 0.25, 0.25],      # half sizes along the box's own x, y, z; all > 0
         "yaw_deg": 0,                            # rotation about +z, degrees (or "yaw" in radians)
         "static": false,                         # optional, default false
         "box2d": [x0, y0, x1, y1]}               # optional 2D box in pixels; computed from the camera if absent
      ],
      "layout": {                                 # optional; no layout = an open floor at floor_z
        "floor_z": 0.0, "ceiling_z": 2.6,
        "floor": [[x, y], ...],                   # floor polygon, counter-clockwise or not
        "walls": [[[x0, y0], [x1, y1]], ...]      # vertical wall quads as floor segments, floor to ceiling
      },
      "rgb": "rgb.png", "depth": "depth.png"      # optional image paths, relative to the JSON file
    }

Every error in a scene JSON raises :class:`SceneError` naming the file and the field.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmark import arith
from benchmark.errors import SceneError
from benchmark.files.atomic import write_json
from benchmark.scenes.categories import KNOWN_CATEGORIES, is_static

SCENE_FORMAT = "forscene-scene/1"


@dataclass
class Camera:
    width: int  # pixels
    height: int  # pixels
    K: np.ndarray  # (3, 3) intrinsics
    position: np.ndarray  # (3,) camera centre, world frame, metres
    R: np.ndarray  # (3, 3) world -> camera rotation, OpenCV camera axes (x right, y down, z forward)

    @staticmethod
    def look(width: int, height: int, focal: float, position, pitch_deg: float, yaw_deg: float = 0.0) -> "Camera":
        """A camera looking along +y (rotated by ``yaw_deg`` about z), pitched down by ``pitch_deg``."""
        K = np.array([[focal, 0, width / 2.0], [0, focal, height / 2.0], [0, 0, 1.0]])
        return Camera(width, height, K, np.asarray(position, float), rotation_from_angles(pitch_deg, yaw_deg))

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixels (N, 2) and camera depth z (N,)."""
        p_cam = arith.matmul(np.asarray(points, float) - self.position, self.R.T)  # (N, 3)
        z = p_cam[:, 2]
        uvw = arith.matmul(p_cam, self.K.T)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = uvw[:, :2] / uvw[:, 2:3]
        return uv, z

    def ray(self, u, v) -> np.ndarray:
        """Unit world-frame directions (N, 3) of the rays through pixel coordinates (u, v) (pixel centres at .5)."""
        u = np.atleast_1d(np.asarray(u, float))
        v = np.atleast_1d(np.asarray(v, float))
        if arith.fixed():  # K^-1 (u, v, 1) solved from K's upper triangle: no LAPACK
            (fx, s, cx), (_, fy, cy) = self.K[0], self.K[1]
            yc = (v - cy) / fy
            d_cam = np.stack([(u - cx - s * yc) / fx, yc, np.ones_like(u)], axis=1)
        else:
            pix = np.stack([u, v, np.ones_like(u)], axis=1)
            d_cam = pix @ np.linalg.inv(self.K).T
        d = arith.matmul(d_cam, self.R)  # camera -> world: R^T d
        return d / arith.row_norms(d)


def rotation_from_angles(pitch_deg: float, yaw_deg: float = 0.0) -> np.ndarray:
    """World -> camera rotation for a camera looking along azimuth 90deg+yaw, pitched down by ``pitch_deg``."""
    # Camera axes in the world when level and looking along +y: x_c = +x, y_c = -z, z_c = +y.
    level = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # rows: camera axes in world coordinates
    p = math.radians(pitch_deg)
    pitch = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])  # about x_c
    y = math.radians(yaw_deg)
    yaw = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])  # about world z
    # R maps world -> camera: first undo yaw, then the level frame, then pitch about the camera x axis.
    return arith.matmul(arith.matmul(pitch, level), yaw.T)


@dataclass
class Box:
    """An upright oriented 3D box."""

    center: np.ndarray  # (3,) metres
    half_extents: np.ndarray  # (3,) metres, along the box's own axes
    yaw: float = 0.0  # radians about +z

    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # box -> world

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3) in the world frame."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return self.center + arith.matmul(signs * self.half_extents, self.rotation().T)

    @property
    def bottom(self) -> float:
        return float(self.center[2] - self.half_extents[2])

    @property
    def top(self) -> float:
        return float(self.center[2] + self.half_extents[2])

    def footprint(self) -> np.ndarray:
        """The 4 bottom corners' (x, y) in order around the box (4, 2)."""
        hx, hy = self.half_extents[:2]
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return self.center[:2] + arith.matmul(local, self.rotation()[:2, :2].T)


@dataclass
class SceneObject:
    id: int  # positive, unique in the scene; the value of this object in the instance mask
    category: str  # normalised category name
    box: Box
    static: bool = False  # immovable (annotation flag or a static category)
    box2d: np.ndarray | None = None  # (4,) x0, y0, x1, y1 pixels; None: compute from the camera

    @property
    def immovable(self) -> bool:
        return is_static(self.category, self.static)


@dataclass
class Layout:
    floor_z: float = 0.0
    ceiling_z: float = 2.6
    floor: np.ndarray | None = None  # (P, 2) floor polygon
    walls: list[np.ndarray] = field(default_factory=list)  # each (2, 2): a wall's floor segment


@dataclass
class Scene:
    scene_id: str
    camera: Camera
    objects: list[SceneObject]
    layout: Layout | None = None
    source: str = "hand"
    rgb: str | None = None  # path of the RGB image, relative to the scene JSON's folder
    depth: str | None = None  # path of the depth PNG (uint16 millimetres), relative likewise

    def object(self, object_id: int) -> SceneObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        known = ", ".join(str(o.id) for o in self.objects)
        raise SceneError(f"scene {self.scene_id!r}: no object with id {object_id} (ids: {known})")

    def box2d(self, obj: SceneObject) -> np.ndarray:
        """The object's 2D box: annotated, else the projection of its 3D box clipped to the image."""
        if obj.box2d is not None:
            return np.asarray(obj.box2d, float)
        uv, z = self.camera.project(obj.box.corners())
        uv = uv[z > 1e-6]
        if len(uv) == 0:
            return np.array([0.0, 0.0, 0.0, 0.0])
        w, h = self.camera.width, self.camera.height
        x0, y0 = np.clip(uv.min(axis=0), 0, [w, h])
        x1, y1 = np.clip(uv.max(axis=0), 0, [w, h])
        return np.array([x0, y0, x1, y1])

    # ---- JSON ---------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = {
            "format": SCENE_FORMAT,
            "scene_id": self.scene_id,
            "source": self.source,
            "camera": {
                "width": int(self.camera.width),
                "height": int(self.camera.height),
                "K": _list(self.camera.K),
                "position": _list(self.camera.position),
                "R": _list(self.camera.R),
            },
            "objects": [
                {
                    "id": int(o.id),
                    "category": o.category,
                    "center": _list(o.box.center),
                    "half_extents": _list(o.box.half_extents),
                    "yaw": float(o.box.yaw),
                    "static": bool(o.static),
                    **({"box2d": _list(o.box2d)} if o.box2d is not None else {}),
                }
                for o in self.objects
            ],
        }
        if self.layout is not None:
            d["layout"] = {
                "floor_z": float(self.layout.floor_z),
                "ceiling_z": float(self.layout.ceiling_z),
                **({"floor": _list(self.layout.floor)} if self.layout.floor is not None else {}),
                "walls": [_list(w) for w in self.layout.walls],
            }
        if self.rgb is not None:
            d["rgb"] = self.rgb
        if self.depth is not None:
            d["depth"] = self.depth
        return d

    @staticmethod
    def from_dict(d: dict, where: str = "<scene>") -> "Scene":
        return _SceneParser(where).scene(d)

    def save(self, path: str | os.PathLike) -> None:
        """Write the scene JSON atomically (temporary name, then rename)."""
        write_json(path, self.to_dict())


def load_scene(path: str | os.PathLike) -> Scene:
    """Read and validate a scene JSON; errors name the file and the field."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SceneError(f"{path}: cannot read scene file ({e.strerror})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}: invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    return Scene.from_dict(d, where=str(path))


def _list(a) -> list:
    """Floats written in full (the shortest repr that reads back to the same float64): a scene read from its
    JSON is the very scene that was simulated, so a fresh simulation reproduces its labels exactly."""
    return np.asarray(a, float).tolist()


class _SceneParser:
    """Validates a scene dict field by field; every error names the file and the field path."""

    def __init__(self, where: str):
        self.where = where

    def fail(self, field_path: str, problem: str):
        raise SceneError(f"{self.where}: field '{field_path}': {problem}")

    def get(self, d: dict, key: str, path: str, default=...):
        if not isinstance(d, dict):
            self.fail(path, f"expected an object, got {type(d).__name__}")
        if key not in d:
            if default is ...:
                self.fail(f"{path}.{key}" if path else key, "missing")
            return default
        return d[key]

    def number(self, x, path: str, positive: bool = False, nonnegative: bool = False) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            self.fail(path, f"expected a number, got {x!r}")
        x = float(x)
        if not math.isfinite(x):
            self.fail(path, f"must be finite, got {x}")
        if positive and x <= 0:
            self.fail(path, f"must be > 0, got {x}")
        if nonnegative and x < 0:
            self.fail(path, f"must be >= 0, got {x}")
        return x

    def vector(self, x, path: str, n: int, positive: bool = False) -> np.ndarray:
        if not isinstance(x, (list, tuple)) or len(x) != n:
            self.fail(path, f"expected a list of {n} numbers, got {x!r}")
        return np.array([self.number(v, f"{path}[{i}]", positive=positive) for i, v in enumerate(x)])

    def matrix(self, x, path: str, rows: int, cols: int) -> np.ndarray:
        if not isinstance(x, (list, tuple)) or len(x) != rows:
            self.fail(path, f"expected {rows} rows of {cols} numbers, got {x!r}")
        return np.stack([self.vector(r, f"{path}[{i}]", cols) for i, r in enumerate(x)])

    def scene(self, d: dict) -> Scene:
        if not isinstance(d, dict):
            self.fail("", f"the scene must be a JSON object, got {type(d).__name__}")
        fmt = d.get("format", SCENE_FORMAT)
        if fmt != SCENE_FORMAT:
            self.fail("format", f"unsupported scene format {fmt!r} (this version reads {SCENE_FORMAT!r})")
        scene_id = self.get(d, "scene_id", "")
        if not isinstance(scene_id, str) or not scene_id or "/" in scene_id:
            self.fail("scene_id", f"must be a non-empty string without '/', got {scene_id!r}")
        camera = self.camera(self.get(d, "camera", ""))
        objs = self.get(d, "objects", "")
        if not isinstance(objs, list):
            self.fail("objects", "expected a list")
        source = str(d.get("source", "hand"))
        # SUN RGB-D scenes carry ~1,000 annotated names as obstacles; other sources use the known list.
        open_vocabulary = source == "sunrgbd"
        objects = [self.object(o, f"objects[{i}]", open_vocabulary) for i, o in enumerate(objs)]
        seen: set[int] = set()
        for i, o in enumerate(objects):
            if o.id in seen:
                self.fail(f"objects[{i}].id", f"duplicate id {o.id}")
            seen.add(o.id)
        layout = self.layout(d["layout"]) if d.get("layout") is not None else None
        return Scene(
            scene_id=scene_id,
            camera=camera,
            objects=objects,
            layout=layout,
            source=source,
            rgb=d.get("rgb"),
            depth=d.get("depth"),
        )

    def camera(self, c: dict) -> Camera:
        width = self.get(c, "width", "camera")
        height = self.get(c, "height", "camera")
        for name, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                self.fail(f"camera.{name}", f"must be a positive integer, got {v!r}")
        K = self.matrix(self.get(c, "K", "camera"), "camera.K", 3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            self.fail("camera.K", "focal lengths K[0][0] and K[1][1] must be > 0")
        position = self.vector(self.get(c, "position", "camera"), "camera.position", 3)
        if "R" in c:
            R = self.matrix(c["R"], "camera.R", 3, 3)
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
                self.fail("camera.R", "must be a rotation matrix (orthonormal, det +1)")
        else:
            pitch = self.number(self.get(c, "pitch_deg", "camera"), "camera.pitch_deg")
            yaw = self.number(c.get("yaw_deg", 0.0), "camera.yaw_deg")
            R = rotation_from_angles(pitch, yaw)
        return Camera(width, height, K, position, R)

    def object(self, o: dict, path: str, open_vocabulary: bool = False) -> SceneObject:
        oid = self.get(o, "id", path)
        if isinstance(oid, bool) or not isinstance(oid, int) or oid <= 0 or oid > 65535:
            self.fail(f"{path}.id", f"must be an integer in 1..65535, got {oid!r}")
        category = self.get(o, "category", path)

        if not isinstance(category, str) or not category or (not open_vocabulary and category not in KNOWN_CATEGORIES):
            self.fail(f"{path}.category", f"unknown category {category!r} (see benchmark.scenes.categories.KNOWN_CATEGORIES)")
        center = self.vector(self.get(o, "center", path), f"{path}.center", 3)
        half = self.vector(self.get(o, "half_extents", path), f"{path}.half_extents", 3, positive=True)
        if "yaw_deg" in o:
            yaw = math.radians(self.number(o["yaw_deg"], f"{path}.yaw_deg"))
        else:
            yaw = self.number(o.get("yaw", 0.0), f"{path}.yaw")
        static = o.get("static", False)
        if not isinstance(static, bool):
            self.fail(f"{path}.static", f"must be true or false, got {static!r}")
        box2d = None
        if o.get("box2d") is not None:
            box2d = self.vector(o["box2d"], f"{path}.box2d", 4)
            if box2d[2] < box2d[0] or box2d[3] < box2d[1]:
                self.fail(f"{path}.box2d", f"must be [x0, y0, x1, y1] with x1 >= x0 and y1 >= y0, got {box2d.tolist()}")
        return SceneObject(oid, category, Box(center, half, yaw), static, box2d)

    def layout(self, lay: dict) -> Layout:
        if not isinstance(lay, dict):
            self.fail("layout", f"expected an object (floor_z, ceiling_z, floor, walls), got {type(lay).__name__}")
        floor_z = self.number(lay.get("floor_z", 0.0), "layout.floor_z")
        ceiling_z = self.number(lay.get("ceiling_z", floor_z + 2.6), "layout.ceiling_z")
        if ceiling_z <= floor_z:
            self.fail("layout.ceiling_z", f"must be above floor_z ({floor_z}), got {ceiling_z}")
        floor = None
        if lay.get("floor") is not None:
            pts = lay["floor"]
            if not isinstance(pts, list) or len(pts) < 3:
                self.fail("layout.floor", f"expected a polygon of at least 3 [x, y] points, got {pts!r}")
            floor = np.stack([self.vector(p, f"layout.floor[{i}]", 2) for i, p in enumerate(pts)])
        walls_raw = lay.get("walls", [])
        if not isinstance(walls_raw, list):
            self.fail("layout.walls", "expected a list of [[x0, y0], [x1, y1]] segments")
        walls = [self.matrix(w, f"layout.walls[{i}]", 2, 2) for i, w in enumerate(walls_raw)]
        for i, w in enumerate(walls):
            if np.linalg.norm(w[1] - w[0]) < 1e-6:
                self.fail(f"layout.walls[{i}]", "wall segment has zero length")
        return Layout(floor_z, ceiling_z, floor, walls)


@dataclass
class SceneImages:
    scene: Scene
    rgb: np.ndarray  # (H, W, 3) uint8, the image the models see
    depth: np.ndarray  # (H, W) float32 metres along the camera axis, 0 = invalid
    instances: np.ndarray  # (H, W) uint16, object id per pixel, 0 = none
    rgb_bytes: bytes | None = None  # the source's encoded image (e.g. a real JPEG), stored as is if given
    rgb_suffix: str = ".png"
