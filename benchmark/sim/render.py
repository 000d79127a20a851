"""Render a scene with pybullet's TinyRenderer (CPU, DIRECT mode): RGB, metric depth and an instance mask.

The only place besides the physics adapter that speaks pybullet. Walls are the slabs of
:func:`benchmark.scenes.geometry.wall_slabs`, exactly as the simulator builds them. A :class:`Renderer` owns its own pybullet
client, so several renderers (and simulators) live in one process. Its procedural textures are made once,
when it starts; each :meth:`Renderer.render` call then loads the scene's boxes (as the links of one static
multi-body: far fewer pybullet calls than one body per box), takes one picture and removes them again, so a
renderer's output never depends on what it rendered before.

Conventions at this boundary:

* Camera: our ``Camera`` (OpenCV axes, ``K``, world -> camera ``R``) becomes an OpenGL view matrix
  (camera x right, y up, looking along -z) and a projection matrix with the principal point included, so a
  world point projected with ``Camera.project`` lands on the same pixel of the image (pixel centres at .5).
  TinyRenderer samples a pixel at its integer screen coordinate with rows counted from the bottom, hence the
  half-pixel shifts in :func:`gl_matrices` (measured: depth then matches the closed form to < 1 mm).
* Depth: pybullet's depth buffer ``d`` in [0, 1] is non-linear; the distance along the camera z axis is
  ``far * near / (far - (far - near) * d)``. Background (nothing hit) is 0 = invalid.
* Instances: the segmentation mask (flag ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX) holds
  ``body + ((link + 1) << 24)``, -1 = background; ``>> 24`` and a lookup table give the object id; floor,
  walls, ceiling and background are 0.

Appearance is randomised per object (HSV colour, one of a few procedural textures that TinyRenderer
multiplies by the colour), per room (floor and wall colours and textures) and per picture (light direction,
colour, ambient/diffuse/specular coefficients, shadows on or off; with shadows there is no ceiling, which
would shade the whole room). All randomness comes from the ``rng`` argument: the same scene with the same seed
gives byte-identical images.

Cost: TinyRenderer shades ~100-150 ns per covered pixel, so a 640x480 room takes 55-100 ms (shadows add a
depth pass from the light). Our own work per picture (creating the body, converting depth and ids) is ~3-4 ms;
:meth:`Renderer.raw_render_time` times the bare getCameraImage call for comparison.
"""

from __future__ import annotations

import colorsys
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from benchmark import arith
from benchmark.files.images import write_png
from benchmark.scenes.geometry import WALL_THICKNESS, wall_slabs, yaw_quaternion
from benchmark.scenes.model import Camera, Scene
from benchmark.sim.physics import import_pybullet


@dataclass(frozen=True)
class RenderConfig:
    near: float = 0.05  # near clipping plane, metres
    far: float = 30.0  # far clipping plane, metres (also bounds the shadow map seen from the light)
    texture_size: int = 128  # side of the procedural texture images, pixels
    textured_prob: float = 0.6  # probability that an object gets a texture (else a plain colour)
    shadow_prob: float = 0.3  # probability that a picture has shadows (they double TinyRenderer's time)
    light_elevation_deg: tuple[float, float] = (35.0, 80.0)  # light direction above the horizon, degrees
    light_distance: float = 15.0  # light position used for the shadow map, metres from the world origin
    ambient: tuple[float, float] = (0.45, 0.7)  # ambient coefficient range
    diffuse: tuple[float, float] = (0.25, 0.5)  # diffuse coefficient range
    specular: tuple[float, float] = (0.0, 0.1)  # specular coefficient range
    light_tint: float = 0.15  # each light colour channel is 1 - U(0, light_tint)
    wall_thickness: float = WALL_THICKNESS  # metres; walls: benchmark.scenes.geometry.wall_slabs
    ceiling: bool = True  # close the room with a ceiling at layout.ceiling_z (not with shadows: it would shade all)
    open_floor_half_size: float = 15.0  # a scene without a layout stands on a square floor this big, metres
    reset_every: int = 100  # pictures between resets of the pybullet world: removed bodies leave their visual
    #                         shapes behind (~30 KB a picture); a reset frees them (~10 ms, textures reloaded)


@dataclass
class RenderResult:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres along the camera z axis; 0 = invalid (nothing hit)
    instances: np.ndarray  # (H, W) uint16 object id; 0 = floor, walls, ceiling, background
    light: dict = field(default_factory=dict)  # the lighting this picture used (for provenance)


def gl_matrices(camera: Camera, near: float, far: float) -> tuple[list[float], list[float]]:
    """pybullet's (column-major, OpenGL) view and projection matrices for our camera, 16 floats each."""
    W, H = camera.width, camera.height
    D = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes -> OpenGL camera axes
    view = np.eye(4)
    view[:3, :3] = arith.matmul(D, camera.R)
    view[:3, 3] = arith.matmul(-arith.matmul(D, camera.R), np.asarray(camera.position, float))
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    # TinyRenderer samples pixel column i at screen x = i and row r (from the top) at screen y = H - r, so
    # our pixel centre (i + .5, r + .5) needs these half-pixel shifts of the principal point.
    cx, cy = camera.K[0, 2] - 0.5, camera.K[1, 2] + 0.5
    s = camera.K[0, 1]  # skew, normally 0
    proj = np.zeros((4, 4))
    proj[0, 0] = 2 * fx / W
    proj[0, 1] = -2 * s / W
    proj[0, 2] = 1 - 2 * cx / W
    proj[1, 1] = 2 * fy / H
    proj[1, 2] = 2 * cy / H - 1
    proj[2, 2] = -(far + near) / (far - near)
    proj[2, 3] = -2 * far * near / (far - near)
    proj[3, 2] = -1.0
    return view.T.ravel().tolist(), proj.T.ravel().tolist()


# ---- procedural textures (grey levels; TinyRenderer multiplies them by the body's colour) ----------------

def _textures(size: int) -> dict[str, np.ndarray]:
    """A small fixed set of (size, size, 3) uint8 textures; the same every time (fixed seed)."""
    import cv2

    g = np.random.default_rng(12345)
    n = size
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n

    def grey(a, lo=0.55):  # [0, 1] -> grey levels in [lo, 1], so the tint dominates
        a = (a - a.min()) / max(float(a.max() - a.min()), 1e-6)
        return np.repeat((255 * (lo + (1 - lo) * a))[..., None], 3, axis=2).astype(np.uint8)

    def blurred_noise(sigma):  # smooth noise, unit standard deviation
        a = cv2.GaussianBlur(g.standard_normal((n, n)).astype(np.float32), (0, 0), sigma)
        return a / max(float(a.std()), 1e-6)

    planks = np.floor(y * 8) + 0.0  # 8 boards across
    tex = {
        # objects
        "stripes": grey((np.sin(2 * np.pi * 6 * x) > 0).astype(np.float32)),
        "stripes_fine": grey(0.5 + 0.5 * np.sin(2 * np.pi * 16 * y)),
        "checker": grey(((np.floor(x * 4) + np.floor(y * 4)) % 2).astype(np.float32)),
        "checker_fine": grey(((np.floor(x * 12) + np.floor(y * 12)) % 2).astype(np.float32)),
        "noise": grey(blurred_noise(1.5)),
        "blotches": grey(blurred_noise(8.0)),
        "wood": grey(np.sin(2 * np.pi * (6 * y + 0.15 * blurred_noise(10.0))) + 0.3 * blurred_noise(1.0)),
        "fabric": grey(0.5 * np.sin(2 * np.pi * 40 * x) * np.sin(2 * np.pi * 40 * y) + blurred_noise(2.0)),
        # floors
        "planks": grey(np.sin(2 * np.pi * (24 * x + 3 * planks % 1.7 + 0.1 * blurred_noise(8.0))) * 0.3
                       + (np.abs((y * 8) % 1 - 0.5) < 0.47) + 0.15 * blurred_noise(1.0), lo=0.6),
        "tiles": grey(1.0 - (np.minimum(x * 6 % 1, y * 6 % 1) < 0.04) + 0.1 * blurred_noise(2.0), lo=0.7),
        "carpet": grey(blurred_noise(0.7) + 0.5 * blurred_noise(6.0), lo=0.75),
        "floor_checker": grey(((np.floor(x * 8) + np.floor(y * 8)) % 2).astype(np.float32), lo=0.7),
        # walls
        "plaster": grey(blurred_noise(2.0) + blurred_noise(12.0), lo=0.9),
        "wallpaper": grey(0.5 + 0.5 * np.sin(2 * np.pi * 20 * x), lo=0.85),
    }
    return tex


OBJECT_TEXTURES = ("stripes", "stripes_fine", "checker", "checker_fine", "noise", "blotches", "wood", "fabric")
FLOOR_TEXTURES = ("planks", "tiles", "carpet", "floor_checker")
WALL_TEXTURES = ("plaster", "wallpaper")


def _hsv_to_rgb(h: float, s: float, v: float) -> list[float]:
    return list(colorsys.hsv_to_rgb(h, s, v))


class Renderer:
    """A TinyRenderer on its own pybullet client. Use as a context manager or call :meth:`close`."""

    def __init__(self, config: RenderConfig = RenderConfig()):
        p = import_pybullet()
        self.config = config
        self._p = p
        self.client = p.connect(p.DIRECT)
        self._tmpdir = tempfile.mkdtemp(prefix="forscene-textures-")
        self._texture_ids: dict[str, int] = {}
        import cv2

        self._cv2 = cv2
        for name, img in _textures(config.texture_size).items():
            write_png(os.path.join(self._tmpdir, f"{name}.png"), img)
        self._load_textures()
        self._loads = 0  # scenes loaded since the last reset
        self._closed = False

    def _load_textures(self) -> None:
        for name in sorted(os.listdir(self._tmpdir)):
            self._texture_ids[name[:-4]] = self._p.loadTexture(os.path.join(self._tmpdir, name),
                                                               physicsClientId=self.client)

    def _reset_if_due(self) -> None:
        if self._loads >= max(self.config.reset_every, 1):
            self._p.resetSimulation(physicsClientId=self.client)
            self._load_textures()
            self._loads = 0

    # ---- lifecycle ----
    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._p.disconnect(physicsClientId=self.client)
            finally:
                shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # ---- scene loading ----
    def _load(self, scene: Scene, rng: np.random.Generator) -> tuple[list[int], list[np.ndarray], dict]:
        """Create the scene as multi-link bodies (one link per box: the fastest way to make many bodies in
        pybullet) with random appearance. Returns the body ids, for each body a link -> object id lookup
        table (indexed by ``segmentation >> 24``, i.e. link index + 1; entry 255 = background) and the
        lighting arguments for getCameraImage."""
        cfg = self.config
        self._reset_if_due()
        self._loads += 1
        u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
        boxes: list[tuple] = []  # (centre, half extents, yaw, rgba, texture or None, object id)

        # the objects, nearest to the camera first (TinyRenderer then shades fewer hidden fragments)
        objs = scene.objects
        if objs:
            _, z = scene.camera.project(np.array([o.box.center for o in objs]))
            order = np.argsort(z, kind="stable")
        else:
            order = []
        for k in order:
            obj = objs[int(k)]
            rgba = _hsv_to_rgb(u(0, 1), u(0.1, 0.85), u(0.3, 1.0)) + [1.0]
            tex = OBJECT_TEXTURES[int(rng.integers(len(OBJECT_TEXTURES)))] if rng.random() < cfg.textured_prob else None
            boxes.append((obj.box.center, obj.box.half_extents, float(obj.box.yaw), rgba, tex, obj.id))

        # the room (instance 0): walls, floor, ceiling
        lay = scene.layout
        floor_z = lay.floor_z if lay is not None else 0.0
        floor_rgba = _hsv_to_rgb(u(0, 1), u(0.05, 0.5), u(0.35, 0.9)) + [1.0]
        floor_tex = FLOOR_TEXTURES[int(rng.integers(len(FLOOR_TEXTURES)))]
        wall_rgba = _hsv_to_rgb(u(0, 1), u(0.0, 0.25), u(0.6, 1.0)) + [1.0]
        wall_tex = WALL_TEXTURES[int(rng.integers(len(WALL_TEXTURES)))] if rng.random() < 0.5 else None
        ceil_rgba = _hsv_to_rgb(u(0, 1), u(0.0, 0.1), u(0.8, 1.0)) + [1.0]
        shadow = int(rng.random() < cfg.shadow_prob)
        center, half, yaw = _floor_box(scene, cfg)
        if lay is not None:
            for slab in wall_slabs(lay, scene.camera.position[:2], cfg.wall_thickness):
                boxes.append((slab.center, slab.half_extents, slab.yaw, wall_rgba, wall_tex, 0))
        boxes.append((center + [floor_z - 0.05], half + [0.05], yaw, floor_rgba, floor_tex, 0))
        if lay is not None and cfg.ceiling and not shadow:  # a ceiling would shadow the whole room
            boxes.append((center + [lay.ceiling_z + 0.05], half + [0.05], yaw, ceil_rgba, None, 0))

        bodies, luts = [], []
        for start in range(0, len(boxes), _MAX_LINKS):
            body, lut = self._multibody(boxes[start:start + _MAX_LINKS])
            bodies.append(body)
            luts.append(lut)

        az = u(0, 2 * math.pi)
        el = math.radians(u(*cfg.light_elevation_deg))
        light = dict(
            lightDirection=[math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)],
            lightColor=[1.0 - u(0, cfg.light_tint) for _ in range(3)],
            lightDistance=cfg.light_distance,
            shadow=shadow,
            lightAmbientCoeff=u(*cfg.ambient),
            lightDiffuseCoeff=u(*cfg.diffuse),
            lightSpecularCoeff=u(*cfg.specular),
        )
        return bodies, luts, light

    def _multibody(self, boxes: list[tuple]) -> tuple[int, np.ndarray]:
        """One static body whose links are the given boxes; returns it and its link -> object id table."""
        p, cid = self._p, self.client
        n = len(boxes)
        shapes = [p.createVisualShape(p.GEOM_BOX, halfExtents=[float(v) for v in half], rgbaColor=rgba,
                                      physicsClientId=cid) for _, half, _, rgba, _, _ in boxes]
        body = p.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
            linkMasses=[0.0] * n, linkCollisionShapeIndices=[-1] * n, linkVisualShapeIndices=shapes,
            linkPositions=[[float(v) for v in c] for c, _, _, _, _, _ in boxes],
            linkOrientations=[list(yaw_quaternion(y)) for _, _, y, _, _, _ in boxes],
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n, linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkParentIndices=[0] * n, linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0.0, 0.0, 1.0]] * n,
            physicsClientId=cid)
        lut = np.zeros(256, np.uint16)  # index: link index + 1; 0 = the base (no shape), 255 = background
        for link, (_, _, _, rgba, tex, oid) in enumerate(boxes):
            lut[link + 1] = oid
            if tex is not None:
                p.changeVisualShape(body, link, textureUniqueId=self._texture_ids[tex], rgbaColor=rgba,
                                    physicsClientId=cid)
        return body, lut

    def _unload(self, bodies: list[int]) -> None:
        for b in reversed(bodies):
            self._p.removeBody(b, physicsClientId=self.client)

    def _camera_image(self, camera: Camera, view, proj, light: dict):
        p = self._p
        return p.getCameraImage(camera.width, camera.height, view, proj, renderer=p.ER_TINY_RENDERER,
                                flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, physicsClientId=self.client,
                                **light)

    # ---- rendering ----
    def render(self, scene: Scene, rng: np.random.Generator) -> RenderResult:
        """RGB, metric depth and instance mask of ``scene`` seen from its camera (RuntimeError once closed)."""
        if self._closed:
            raise RuntimeError("Renderer.render: this renderer is closed (its pybullet client is gone)")
        cfg = self.config
        cam = scene.camera
        H, W = cam.height, cam.width
        view, proj = gl_matrices(cam, cfg.near, cfg.far)
        bodies, luts, light = self._load(scene, rng)
        try:
            _, _, rgba, zbuf, seg = self._camera_image(cam, view, proj, light)
        finally:
            self._unload(bodies)
        rgb = self._cv2.cvtColor(np.asarray(rgba, np.uint8).reshape(H, W, 4), self._cv2.COLOR_RGBA2RGB)
        depth = _metric_depth(np.asarray(zbuf, np.float32).reshape(H, W), cfg.near, cfg.far)
        seg = np.asarray(seg, np.int32).reshape(H, W)
        if len(bodies) == 1:
            link = seg.view(np.uint32)
            np.right_shift(link, 24, out=link)  # in place: link index + 1, background (-1) -> 255
            instances = luts[0].take(link)
        else:  # more than _MAX_LINKS boxes: several bodies
            link = seg.view(np.uint32) >> 24
            owner = seg & 0xFFFFFF
            instances = np.zeros((H, W), np.uint16)
            for b, lut in zip(bodies, luts):
                m = (owner == b) & (link != 255)
                instances[m] = lut[link[m]]
        return RenderResult(rgb=rgb, depth=depth, instances=instances, light=light)

    def raw_render_time(self, scene: Scene, rng: np.random.Generator, repeats: int = 3) -> float:
        """Median seconds of the bare ``getCameraImage`` call for ``scene`` (loaded once, the same bodies and
        lighting as :meth:`render` makes with this rng): the baseline for :meth:`render`'s overhead."""
        cfg = self.config
        view, proj = gl_matrices(scene.camera, cfg.near, cfg.far)
        bodies, _, light = self._load(scene, rng)
        try:
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                self._camera_image(scene.camera, view, proj, light)
                times.append(time.perf_counter() - t)
        finally:
            self._unload(bodies)
        return float(np.median(times))


_MAX_LINKS = 127  # boxes per body: pybullet's createMultiBody silently keeps only the first 127 links


def _metric_depth(zbuf: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer (H, W) in [0, 1] -> metres along the camera z axis; background -> 0."""
    a = np.float32(far * near / (far - near))
    b = np.float32(far / (far - near))
    depth = np.subtract(b, zbuf, dtype=np.float32)
    np.divide(a, depth, out=depth)
    np.putmask(depth, depth > np.float32(0.999 * far), np.float32(0.0))
    return depth


def _floor_box(scene: Scene, cfg: RenderConfig) -> tuple[list[float], list[float], float]:
    """(centre xy, half xy, yaw) of a box covering the floor polygon, aligned with its longest edge."""
    lay = scene.layout
    if lay is None or lay.floor is None:
        c = scene.camera.position
        h = cfg.open_floor_half_size
        return [float(c[0]), float(c[1])], [h, h], 0.0
    poly = np.asarray(lay.floor, float)
    edges = np.roll(poly, -1, axis=0) - poly
    e = edges[int(np.argmax(np.hypot(edges[:, 0], edges[:, 1])))]
    yaw = math.atan2(e[1], e[0])
    c, s = math.cos(yaw), math.sin(yaw)
    local = arith.matmul(poly, np.array([[c, -s], [s, c]]))  # rows: points in the edge-aligned frame
    lo, hi = local.min(axis=0) - cfg.wall_thickness, local.max(axis=0) + cfg.wall_thickness
    mid = (lo + hi) / 2
    center = [c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]]
    return [float(v) for v in center], [float(v) for v in (hi - lo) / 2], yaw
