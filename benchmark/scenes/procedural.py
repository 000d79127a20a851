"""The built-in scene source: procedural furnished rooms, seen from a SUN RGB-D-like viewpoint.

A room is a rectangle or an L (a rectangle with one corner cut out), a few metres across, floor at z = 0.
Furniture from the paper's 50 pushed categories, plus static fixtures, stands on the floor against the walls
(yaw aligned with the wall, within ~1 cm of it) and next to each other (gaps of a few cm); a few pieces stand
free in the room; small objects (cups, books, monitors, ...) rest *on* tables, desks, beds, shelves, with some
within a few cm of the supporter's edge. Together these give every case of the paper's Figure 2: an object
flush against a wall, an object near a support edge, objects touching a neighbour, and free objects.

Placement is done in a *room frame* (axis-aligned walls, camera near the wall ``y = 0`` looking into the room),
then everything is moved into the project's world frame (docs/conventions.md, "World frame and units"): camera
above the origin, x right, y forward (the camera heading projected on the floor), z up. So the walls are not
axis-aligned in the world, as in SUN RGB-D.

``generate_scene(scene_id, rng, config)`` is pure Python + numpy and takes about 1 ms (~30 boxes). The same rng
seed gives the same scene. Public: :class:`ProceduralConfig`, :func:`generate_scene`, :data:`SIZE_PRIORS` and
:func:`supporter_of` (which object another rests on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from benchmark import arith
from benchmark.scenes.furniture import SIZE_PRIORS, FIXTURES, WALL_PIECES, WALL_FIXTURES, ONCE_PER_ROOM, FOLLOWERS, FREE_PIECES, SUPPORT_MENU, FACING  # noqa: F401  (SIZE_PRIORS is public here)
from benchmark.scenes.geometry import separating_axis
from benchmark.scenes.model import Box, Camera, Layout, Scene, SceneObject, rotation_from_angles


@dataclass(frozen=True)
class ProceduralConfig:
    # ---- camera (SUN RGB-D-like: Kinect at eye/chest height, looking slightly down into the room) ----
    width: int = 640  # image width, pixels
    height: int = 480  # image height, pixels
    focal_px: float = 520.0  # focal length fx = fy, pixels
    focal_jitter_px: float = 15.0  # the focal length varies uniformly by +- this, pixels
    principal_jitter_px: float = 4.0  # principal point offset from the image centre, uniform +- this, pixels
    camera_height: tuple[float, float] = (0.9, 1.7)  # camera centre above the floor, metres
    camera_pitch_deg: tuple[float, float] = (0.0, 30.0)  # downward tilt, degrees
    camera_yaw_jitter_deg: float = 20.0  # heading relative to the far wall's normal, uniform +- this, degrees
    camera_wall_distance: tuple[float, float] = (0.2, 0.8)  # camera distance from the wall behind it, metres
    camera_lateral: tuple[float, float] = (0.3, 0.7)  # camera position along that wall, fraction of its length
    camera_clearance: float = 0.8  # no object's footprint comes closer than this to the camera (xy), metres

    # ---- room ----
    room_width: tuple[float, float] = (3.0, 6.0)  # extent across the view (room-frame x), metres
    room_depth: tuple[float, float] = (3.0, 6.5)  # extent along the view (room-frame y), metres
    ceiling_height: tuple[float, float] = (2.4, 3.0)  # floor to ceiling, metres
    l_shape_prob: float = 0.35  # probability that the room is an L (one corner cut out)
    l_cut_fraction: tuple[float, float] = (0.3, 0.5)  # the cut corner's size, fraction of width and of depth
    include_back_wall: bool = True  # list the wall behind the camera in layout.walls (it is never furnished)

    # ---- furniture on the floor ----
    size_jitter: float = 0.15  # each half-extent is scaled by a uniform factor in 1 +- this
    wall_gap: tuple[float, float] = (0.001, 0.01)  # gap between a piece and the wall it stands against, metres
    neighbour_gap: tuple[float, float] = (0.001, 0.03)  # gap between touching neighbours, metres
    touch_prob: float = 0.5  # probability that the next piece along a wall touches the previous one
    spread_gap: tuple[float, float] = (0.15, 0.9)  # otherwise the gap along the wall, metres
    follower_prob: float = 0.7  # probability of a companion (night stand by a bed, chair at a desk, ...)
    chair_gap: tuple[float, float] = (0.001, 0.3)  # gap between a chair and its desk or table, metres
    fixture_prob: float = 0.15  # probability that a wall piece is a static fixture (counter, radiator, ...)
    n_free: tuple[int, int] = (1, 4)  # free-standing pieces in the room's interior (inclusive range)
    free_clearance: float = 0.3  # free pieces keep at least this from every other piece and wall, metres
    free_distance: tuple[float, float] = (1.5, 4.5)  # free pieces' distance from the camera, metres
    free_bearing_deg: float = 25.0  # free pieces lie within +- this of the camera heading, degrees

    # ---- small objects on supporting furniture ----
    small_per_m2: float = 7.0  # expected small objects per m^2 of a supporter's top (Poisson)
    max_small_per_support: int = 6  # at most this many small objects on one supporter
    near_edge_prob: float = 0.35  # probability a small object is placed near an edge of its supporter's top
    near_edge_gap: tuple[float, float] = (0.001, 0.03)  # then the gap to that edge, metres
    max_support_top: float = 1.9  # supporters whose top is higher than this carry nothing, metres
    max_tries: int = 6  # placement attempts for one object before it is dropped


class _Rect:
    """A placed box in the room frame, flattened to Python floats for fast overlap tests."""

    __slots__ = ("cx", "cy", "cz", "hx", "hy", "hz", "yaw", "c", "s", "r", "zmin", "zmax", "category", "wall")

    def __init__(self, cx, cy, cz, hx, hy, hz, yaw, category, wall=None):
        self.cx, self.cy, self.cz = cx, cy, cz
        self.hx, self.hy, self.hz = hx, hy, hz
        self.yaw = yaw
        self.c, self.s = math.cos(yaw), math.sin(yaw)
        self.r = math.hypot(hx, hy)
        self.zmin, self.zmax = cz - hz, cz + hz
        self.category = category
        self.wall = wall  # index of the wall it stands against, or None

    def corners(self):
        c, s, hx, hy = self.c, self.s, self.hx, self.hy
        local = ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
        return [(self.cx + c * x - s * y, self.cy + s * x + c * y) for x, y in local]


def _separation(a: _Rect, b: _Rect) -> float:
    """Largest separating-axis gap between two footprints (< 0: they overlap by that much); see
    :func:`benchmark.scenes.geometry.separating_axis`."""
    return separating_axis(a, b)[0]


def _conflicts(a: _Rect, b: _Rect, clearance: float = 0.0, tol: float = 1e-6) -> bool:
    """True when a and b interpenetrate in 3D, or (clearance > 0) their footprints come closer than that."""
    if clearance <= 0.0 and (a.zmax <= b.zmin + tol or b.zmax <= a.zmin + tol):
        return False
    d = math.hypot(b.cx - a.cx, b.cy - a.cy)
    if d >= a.r + b.r + clearance + tol:
        return False
    return _separation(a, b) < clearance - tol


class _Room:
    """An axis-aligned rectangle [0, W] x [0, D], optionally minus a corner rectangle (the L's notch)."""

    def __init__(self, W: float, D: float, notch: _Rect | None):
        self.W, self.D, self.notch = W, D, notch

    def contains(self, r: _Rect, margin: float = 0.0) -> bool:
        lo_x, hi_x, lo_y, hi_y = margin, self.W - margin, margin, self.D - margin
        for x, y in r.corners():
            if x < lo_x - 1e-9 or x > hi_x + 1e-9 or y < lo_y - 1e-9 or y > hi_y + 1e-9:
                return False
        if self.notch is not None and _separation(r, self.notch) < margin - 1e-9:
            return False
        return True


def _polygon(W: float, D: float, corner: int | None, nx: float, ny: float) -> list[tuple[float, float]]:
    """The floor polygon, counter-clockwise; ``corner`` (0 back-left, 1 back-right, 2 far-right, 3 far-left)
    is cut out by an nx x ny rectangle, or None for a rectangle."""
    if corner is None:
        return [(0, 0), (W, 0), (W, D), (0, D)]
    if corner == 0:
        return [(nx, 0), (W, 0), (W, D), (0, D), (0, ny), (nx, ny)]
    if corner == 1:
        return [(0, 0), (W - nx, 0), (W - nx, ny), (W, ny), (W, D), (0, D)]
    if corner == 2:
        return [(0, 0), (W, 0), (W, D - ny), (W - nx, D - ny), (W - nx, D), (0, D)]
    return [(0, 0), (W, 0), (W, D), (nx, D), (nx, D - ny), (0, D - ny)]


class _Draws:
    """Random draws from the caller's generator, taken in blocks (numpy's per-call cost would dominate); the
    sequence depends on the generator's state only, so the same seed still gives the same scene."""

    def __init__(self, rng: np.random.Generator, block: int = 512):
        self.rng, self.block = rng, block
        self.buf: list[float] = []
        self.i = 0

    def random(self) -> float:
        if self.i >= len(self.buf):
            self.buf, self.i = self.rng.random(self.block).tolist(), 0
        self.i += 1
        return self.buf[self.i - 1]

    def uniform(self, lo_hi) -> float:
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * self.random()

    def integers(self, lo: int, hi: int) -> int:
        """Uniform in lo..hi-1."""
        return min(lo + int((hi - lo) * self.random()), hi - 1)

    def choice(self, weights: dict[str, float], exclude=()) -> str | None:
        names = [n for n in weights if n not in exclude]
        if not names:
            return None
        x = self.random() * sum(weights[n] for n in names)
        for n in names:
            x -= weights[n]
            if x < 0:
                return n
        return names[-1]

    def poisson(self, lam: float) -> int:
        """Knuth's method (lam is small here)."""
        limit, k, prod = math.exp(-lam), 0, self.random()
        while prod > limit:
            k += 1
            prod *= self.random()
        return k


class _Builder:
    """Places one room's boxes in the room frame."""

    def __init__(self, rng: _Draws, cfg: ProceduralConfig, room: _Room, camera_xy, ceiling: float):
        self.rng, self.cfg, self.room = rng, cfg, room
        self.cam = _Rect(camera_xy[0], camera_xy[1], 0.0, 1e-3, 1e-3, 10.0, 0.0, "camera")
        self.ceiling = ceiling
        self.boxes: list[_Rect] = []  # floor pieces and small objects, in placement order
        self.used: set[str] = set()

    # ---- sampling helpers ----
    def uniform(self, lo_hi) -> float:
        return self.rng.uniform(lo_hi)

    def choice(self, weights: dict[str, float], exclude=()) -> str | None:
        return self.rng.choice(weights, exclude)

    def size(self, category: str) -> tuple[float, float, float]:
        j = (1 - self.cfg.size_jitter, 1 + self.cfg.size_jitter)
        hx, hy, hz = (h * self.rng.uniform(j) for h in SIZE_PRIORS[category])
        if category == "column":
            hz = self.ceiling / 2
        return hx, hy, hz

    def free_of(self, r: _Rect, skip: int = -1, clearance: float = 0.0) -> bool:
        """No conflict with the room, the camera or any placed box (except index ``skip``)."""
        if not self.room.contains(r, clearance):
            return False
        if _separation(r, self.cam) < self.cfg.camera_clearance:
            return False
        for i, b in enumerate(self.boxes):
            if i != skip and _conflicts(r, b, clearance if b.zmin < 1e-6 else 0.0):
                return False
        return True

    # ---- floor pieces ----
    def line_wall(self, wall_index: int, a, b) -> None:
        """Walk along the wall from a to b, placing pieces with their back to the wall."""
        cfg, rng = self.cfg, self.rng
        ax, ay = a
        L = math.hypot(b[0] - ax, b[1] - ay)
        ux, uy = (b[0] - ax) / L, (b[1] - ay) / L  # along the wall
        nx, ny = -uy, ux  # inward normal (the polygon is counter-clockwise)
        yaw = math.atan2(ny, nx) - math.pi / 2  # the box's local +y points into the room
        t = self.uniform((0.0, 0.6))
        while t < L - 0.2:
            fixture = rng.random() < cfg.fixture_prob
            cat = self.choice(WALL_FIXTURES if fixture else WALL_PIECES, exclude=self.used & ONCE_PER_ROOM)
            hx, hy, hz = self.size(cat)
            along = t + hx
            off = self.uniform(cfg.wall_gap) + hy
            r = _Rect(ax + ux * along + nx * off, ay + uy * along + ny * off, hz, hx, hy, hz, yaw, cat, wall_index)
            if along + hx <= L and self.free_of(r):
                self.boxes.append(r)
                self.used.add(cat)
                t = along + hx
                t += self.followers(r, wall_index, a, (ux, uy), (nx, ny), t, L)
                touch = rng.random() < cfg.touch_prob
                t += self.uniform(cfg.neighbour_gap if touch else cfg.spread_gap)
            else:
                t += 0.25

    def followers(self, host: _Rect, wall_index: int, a, u, n, t: float, L: float) -> float:
        """Companions of ``host`` (it ends at ``t`` along the wall from ``a``); returns how far they advanced."""
        cfg, rng = self.cfg, self.rng
        advanced = 0.0
        for cat, where in FOLLOWERS.get(host.category, ()):
            if rng.random() >= cfg.follower_prob or cat in self.used & ONCE_PER_ROOM:
                continue
            if where == "front":  # in front of the host, facing it
                self.place_front(host, cat, n)
                continue
            hx, hy, hz = self.size(cat)  # next along the wall, touching
            gap = self.uniform(cfg.neighbour_gap)
            along = t + advanced + gap + hx
            off = self.uniform(cfg.wall_gap) + hy
            r = _Rect(a[0] + u[0] * along + n[0] * off, a[1] + u[1] * along + n[1] * off, hz, hx, hy, hz,
                      host.yaw, cat, wall_index)
            if along + hx <= L and self.free_of(r):
                self.boxes.append(r)
                self.used.add(cat)
                advanced += gap + 2 * hx
        return advanced

    def place_front(self, host: _Rect, cat: str, n) -> bool:
        """Put ``cat`` in front of ``host`` (along the inward direction n), facing it, a small gap away."""
        cfg = self.cfg
        hx, hy, hz = self.size(cat)
        dyaw = self.uniform((-0.25, 0.25))
        yaw = host.yaw + math.pi + dyaw
        ey = abs(math.cos(dyaw)) * hy + abs(math.sin(dyaw)) * hx  # its half depth along n
        gap = self.uniform(cfg.chair_gap if cat == "chair" else (0.3, 0.5))
        lateral = self.uniform((-0.5, 0.5)) * max(host.hx - hx, 0.0)
        ux, uy = n[1], -n[0]
        dist = host.hy + gap + ey
        r = _Rect(host.cx + n[0] * dist + ux * lateral, host.cy + n[1] * dist + uy * lateral, hz, hx, hy, hz, yaw, cat)
        if self.free_of(r):
            self.boxes.append(r)
            return True
        return False

    def place_free(self, cam_xy, heading: float) -> None:
        """A piece in the room's interior, in front of the camera, with space around it."""
        cfg = self.cfg
        cat = self.choice(FREE_PIECES)
        hx, hy, hz = self.size(cat)
        for _ in range(cfg.max_tries):
            dist = self.uniform(cfg.free_distance)
            bearing = heading + math.radians(self.uniform((-cfg.free_bearing_deg, cfg.free_bearing_deg)))
            x = cam_xy[0] + dist * math.cos(bearing)
            y = cam_xy[1] + dist * math.sin(bearing)
            r = _Rect(x, y, hz, hx, hy, hz, self.uniform((-math.pi, math.pi)), cat)
            if self.free_of(r, clearance=cfg.free_clearance):
                self.boxes.append(r)
                if cat == "table" and self.rng.random() < cfg.follower_prob:
                    side = 1.0 if self.rng.random() < 0.5 else -1.0
                    self.place_front(r, "chair", (-r.s * side, r.c * side))
                return

    # ---- small objects ----
    def furnish_tops(self) -> None:
        cfg, rng = self.cfg, self.rng
        n_floor = len(self.boxes)
        for si in range(n_floor):
            sup = self.boxes[si]
            menu = SUPPORT_MENU.get(sup.category)
            if menu is None or sup.zmax > cfg.max_support_top:
                continue
            area = 4 * sup.hx * sup.hy
            k = min(rng.poisson(cfg.small_per_m2 * area), cfg.max_small_per_support)
            if sup.category in ("bed", "sofa"):
                k = max(k, 1)
            for _ in range(k):
                self.place_on(si, self.choice(menu))

    def place_on(self, si: int, cat: str) -> bool:
        cfg, rng = self.cfg, self.rng
        sup = self.boxes[si]
        hx, hy, hz = self.size(cat)
        facing = cat in FACING
        against_wall = sup.wall is not None
        for _ in range(cfg.max_tries):
            dyaw = self.uniform((-0.25, 0.25)) if facing else self.uniform((-math.pi, math.pi))
            ex = abs(math.cos(dyaw)) * hx + abs(math.sin(dyaw)) * hy  # footprint half sizes in the supporter frame
            ey = abs(math.sin(dyaw)) * hx + abs(math.cos(dyaw)) * hy
            mx, my = sup.hx - ex, sup.hy - ey  # room to move the centre in, supporter frame
            if mx < 0 or my < 0:
                return False
            lx = self.uniform((-mx, mx))
            ly = self.uniform((-my, -my + 0.6 * (2 * my))) if facing and against_wall else self.uniform((-my, my))
            if rng.random() < cfg.near_edge_prob:
                gap = min(self.uniform(cfg.near_edge_gap), mx, my)
                # an edge a push can send it over: front or sides, or any edge of a free-standing supporter
                edge = rng.integers(0, 3 if against_wall else 4)
                if edge == 0:
                    ly = my - gap
                elif edge == 1:
                    lx = mx - gap
                elif edge == 2:
                    lx = -(mx - gap)
                else:
                    ly = -(my - gap)
            x = sup.cx + sup.c * lx - sup.s * ly
            y = sup.cy + sup.s * lx + sup.c * ly
            r = _Rect(x, y, sup.zmax + hz, hx, hy, hz, sup.yaw + dyaw, cat)
            if self.free_of(r, skip=si):
                self.boxes.append(r)
                return True
        return False


def generate_scene(scene_id: str, rng: np.random.Generator, config: ProceduralConfig = ProceduralConfig()) -> Scene:
    """One procedural furnished room with its camera. ``rng`` is required; the same seed gives the same scene."""
    cfg = config
    draws = _Draws(rng)
    u = draws.uniform

    # ---- the room, in the room frame: [0, W] x [0, D], camera near the wall y = 0 ----
    W, D = u(cfg.room_width), u(cfg.room_depth)
    ceiling = u(cfg.ceiling_height)
    corner, nx, ny, notch = None, 0.0, 0.0, None
    if draws.random() < cfg.l_shape_prob:
        corner = draws.integers(0, 4)
        nx, ny = W * u(cfg.l_cut_fraction), D * u(cfg.l_cut_fraction)
        ncx = nx / 2 if corner in (0, 3) else W - nx / 2
        ncy = ny / 2 if corner in (0, 1) else D - ny / 2
        notch = _Rect(ncx, ncy, 0.0, nx / 2, ny / 2, 10.0, 0.0, "notch")
    poly = _polygon(W, D, corner, nx, ny)
    room = _Room(W, D, notch)

    # the wall behind the camera: the edge on y = 0 (shortened by a back notch)
    bx0, bx1 = (nx if corner == 0 else 0.0), (W - nx if corner == 1 else W)
    cam_x = bx0 + (bx1 - bx0) * u(cfg.camera_lateral)
    cam_y = u(cfg.camera_wall_distance)
    heading = math.pi / 2 + math.radians(u((-cfg.camera_yaw_jitter_deg, cfg.camera_yaw_jitter_deg)))
    cam_h = u(cfg.camera_height)
    pitch = u(cfg.camera_pitch_deg)

    builder = _Builder(draws, cfg, room, (cam_x, cam_y), ceiling)
    walls = [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]
    back = next(i for i, (a, b) in enumerate(walls) if a[1] == 0 and b[1] == 0)
    # furnish the far walls first (they are in view), then the side walls
    order = sorted((i for i in range(len(walls)) if i != back),
                   key=lambda i: -(walls[i][0][1] + walls[i][1][1]))
    for i in order:
        builder.line_wall(i, *walls[i])
    for _ in range(draws.integers(cfg.n_free[0], cfg.n_free[1] + 1)):
        builder.place_free((cam_x, cam_y), heading)
    builder.furnish_tops()

    # ---- into the world frame: camera above the origin, its heading along +y ----
    psi = heading - math.pi / 2
    c, s = math.cos(-psi), math.sin(-psi)

    def to_world(x, y):
        dx, dy = x - cam_x, y - cam_y
        return c * dx - s * dy, s * dx + c * dy

    objects = []
    for k, r in enumerate(builder.boxes):
        x, y = to_world(r.cx, r.cy)
        yaw = math.remainder(r.yaw - psi, 2 * math.pi)
        objects.append(SceneObject(
            id=k + 1,
            category=r.category,
            box=Box(np.array([x, y, r.cz]), np.array([r.hx, r.hy, r.hz]), yaw),
            static=r.category in FIXTURES,
        ))
    floor = np.array([to_world(x, y) for x, y in poly])
    wall_segments = [np.array([to_world(*a), to_world(*b)]) for i, (a, b) in enumerate(walls)
                     if cfg.include_back_wall or i != back]
    layout = Layout(floor_z=0.0, ceiling_z=ceiling, floor=floor, walls=wall_segments)

    f = cfg.focal_px + u((-cfg.focal_jitter_px, cfg.focal_jitter_px))
    j = cfg.principal_jitter_px
    cx, cy = cfg.width / 2 + u((-j, j)), cfg.height / 2 + u((-j, j))
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    camera = Camera(cfg.width, cfg.height, K, np.array([0.0, 0.0, cam_h]), rotation_from_angles(pitch, 0.0))
    return Scene(scene_id=scene_id, camera=camera, objects=objects, layout=layout, source="procedural")


def supporter_of(scene: Scene, obj: SceneObject, tol: float = 1e-6) -> SceneObject | None:
    """The object ``obj`` rests on (its top equals obj's bottom and its top contains obj's centre), or None."""
    for other in scene.objects:
        if other is obj or abs(other.box.top - obj.box.bottom) > tol:
            continue
        d = obj.box.center[:2] - other.box.center[:2]
        local = arith.matmul(other.box.rotation()[:2, :2].T, d)
        if np.all(np.abs(local) <= other.box.half_extents[:2] + tol):
            return other
    return None
