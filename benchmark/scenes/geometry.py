"""Geometry facts written once: wall slabs of a room layout, ray–box intersection, footprint overlap, yaw.

Every stage that needs one of these imports it from here: the simulator (``benchmark.sim.physics``), the
renderer (``benchmark.sim.render``), the force sampler (``benchmark.labels.forces``), the procedural generator
(``benchmark.scenes.procedural``) and the SUN RGB-D reader and support policy (``benchmark.scenes.sunrgbd``).

Walls (:func:`wall_slabs`): each wall segment of ``layout.walls`` becomes a box ``thickness`` thick standing
on the *outer* side of the segment (its inner face lies on the segment), from ``layout.floor_z`` to
``layout.ceiling_z``.

* Inside: the side of the segment where the floor polygon is (a point 1 cm from the segment's middle, tested
  with the even–odd rule); a layout without a floor polygon has the camera on the inside of every wall.
* Corners: a slab is lengthened by ``thickness`` past an end whose corner is convex (the point just past the
  end on the outer side lies outside the floor polygon), which closes the corner; at the reflex corner of an L
  it is not lengthened, since that would poke a ``thickness`` x ``thickness`` post into the room. Without a
  floor polygon both ends are lengthened. (Dataset format 1's simulator lengthened every end, posts included.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from benchmark import arith
from benchmark.scenes.model import Box, Layout

WALL_THICKNESS = 0.10  # metres: the default thickness of every wall slab (physics and rendering)


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """The rotation by ``yaw`` radians about +z as a quaternion in pybullet's order (x, y, z, w)."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


# ---- walls -------------------------------------------------------------------------------------------------
def point_in_polygon(x: float, y: float, poly: np.ndarray) -> bool:
    """Even–odd rule: True when (x, y) lies inside the polygon (P, 2) of any winding."""
    inside = False
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def wall_slabs(layout: Layout, camera_xy, thickness: float = WALL_THICKNESS) -> list[Box]:
    """One static box per wall segment of ``layout``, by the rule of the module docstring (same order)."""
    height = layout.ceiling_z - layout.floor_z
    poly = np.asarray(layout.floor, float) if layout.floor is not None else None
    slabs = []
    for seg in layout.walls:
        a, b = np.asarray(seg[0], float), np.asarray(seg[1], float)
        length = arith.norm(b - a)
        d = (b - a) / length
        n = np.array([-d[1], d[0]])  # one side; flipped below to point out of the room
        mid = (a + b) / 2.0
        if poly is not None:
            outward = not point_in_polygon(*(mid + 0.01 * n), poly)
        else:
            outward = float(arith.matmul(mid - np.asarray(camera_xy, float)[:2], n)) > 0.0
        if not outward:
            n = -n
        ext = []  # lengthening past a, past b
        for end, away in ((a, -d), (b, d)):
            probe = end + 0.5 * thickness * (away + n)  # just past the end, on the outer side
            convex = poly is None or not point_in_polygon(*probe, poly)
            ext.append(thickness if convex else 0.0)
        lo, hi = -length / 2.0 - ext[0], length / 2.0 + ext[1]
        centre = mid + d * ((lo + hi) / 2.0) + n * (thickness / 2.0)
        slabs.append(Box(np.array([centre[0], centre[1], layout.floor_z + height / 2.0]),
                         np.array([(hi - lo) / 2.0, thickness / 2.0, height / 2.0]), math.atan2(d[1], d[0])))
    return slabs


# ---- rays ----------------------------------------------------------------------------------------------------
@dataclass
class RayHit:
    point: np.ndarray  # (3,) world, metres
    normal: np.ndarray  # (3,) outward normal of the hit face, world
    distance: float  # along the ray, in units of the direction's length


def ray_box_interval(origin, directions: np.ndarray, box: Box, dtype=np.float64):
    """Slab method for many rays from one origin: ``(t_near, t_far, axis)`` arrays of ``directions.shape[:-1]``.

    A ray ``origin + t * direction`` is inside the box for ``t_near <= t <= t_far`` (it misses when
    ``t_near > t_far``); ``axis`` is the box axis (0, 1, 2) of the face where it enters. A ray parallel to a
    slab's planes gives no bound from that slab. ``dtype`` is the precision of the per-ray work."""
    R = box.rotation()
    o = arith.matmul(np.asarray(origin, float) - box.center, R)  # the origin in the box frame
    d = arith.matmul(np.asarray(directions, dtype), R.astype(dtype))
    h = box.half_extents.astype(dtype)
    o = o.astype(dtype)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-h - o) / d
        t2 = (h - o) / d
    t_near = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
    t_far = np.where(np.isnan(t2), np.inf, np.maximum(t1, t2))
    axis = np.argmax(t_near, axis=-1)
    return np.max(t_near, axis=-1), np.min(t_far, axis=-1), axis


def ray_box(origin, direction, box: Box) -> RayHit | None:
    """First intersection of one ray with an upright oriented box, or None if it misses (or starts inside)."""
    direction = np.asarray(direction, float)
    enter, leave, axis = ray_box_interval(origin, direction, box)
    enter, leave, axis = float(enter), float(leave), int(axis)
    if enter > leave or leave < 0 or enter < 0:  # a miss, or the origin is inside the box
        return None
    normal_local = np.zeros(3)
    normal_local[axis] = -np.sign(arith.matmul(direction, box.rotation())[axis])
    return RayHit(np.asarray(origin) + enter * direction, arith.matmul(box.rotation(), normal_local), enter)


# ---- footprint overlap -------------------------------------------------------------------------------------
class Footprint:
    """An upright box's footprint as Python floats: centre, yaw cosine and sine, half sizes."""

    __slots__ = ("c", "cx", "cy", "hx", "hy", "s")

    def __init__(self, cx: float, cy: float, yaw: float, hx: float, hy: float):
        self.cx, self.cy, self.hx, self.hy = cx, cy, hx, hy
        self.c, self.s = math.cos(yaw), math.sin(yaw)

    @staticmethod
    def of(box: Box) -> Footprint:
        return Footprint(float(box.center[0]), float(box.center[1]), float(box.yaw), float(box.half_extents[0]),
                         float(box.half_extents[1]))


def separating_axis(a, b) -> tuple[float, float, float]:
    """Largest separating-axis gap between two footprints and its unit axis ``(gap, ux, uy)``.

    ``a`` and ``b`` are anything with ``cx, cy, c, s, hx, hy`` (a :class:`Footprint`). ``gap < 0``: they
    overlap, and moving ``a`` by ``-gap`` along ``(ux, uy)`` (which points from ``b`` towards ``a``) is the
    shortest way apart. ``gap >= 0``: they are apart (a lower bound on their distance)."""
    dx, dy = b.cx - a.cx, b.cy - a.cy
    best, bx, by = -math.inf, 0.0, 0.0
    for ux, uy in ((a.c, a.s), (-a.s, a.c), (b.c, b.s), (-b.s, b.c)):
        ra = a.hx * abs(ux * a.c + uy * a.s) + a.hy * abs(-ux * a.s + uy * a.c)
        rb = b.hx * abs(ux * b.c + uy * b.s) + b.hy * abs(-ux * b.s + uy * b.c)
        along = dx * ux + dy * uy
        gap = abs(along) - ra - rb
        if gap > best:
            best, bx, by = gap, (-ux if along > 0 else ux), (-uy if along > 0 else uy)
    return best, bx, by
