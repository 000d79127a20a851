"""The support policy for annotated SUN RGB-D boxes, which float and overlap (:func:`apply_support`).

In this order (defaults in :class:`SupportConfig`):

1. *Floor and stacks*, boxes taken from the lowest bottom up: a box rests on the box below it whose top is
   within ``stack_snap`` under its bottom (or at most ``stack_sink`` above it) and whose footprint holds the
   box's centre (the nearest such top wins); else on the floor if its bottom is within ``floor_snap`` of
   ``layout.floor_z`` (above or below). Its bottom is moved onto that surface and its top stays where the
   annotator put it (the visible top face keeps its place in the image); only when that would leave less
   than ``min_height_kept`` of the annotated height does the whole box move instead.
2. *Held in place*: a movable box left with no support (books inside a bookshelf's box, a switch on a
   wall, a projector on an unannotated shelf) is made static. It stays an obstacle where it is annotated but
   is never pushed; without this it would fall through its container while settling.
3. *Walls*: a movable box whose footprint overlaps a wall slab exactly as the simulator builds it
   (:func:`benchmark.scenes.geometry.wall_slabs` with the build's ``wall_thickness`` and the simulator's
   corner rule) by at most ``wall_snap`` is moved out along the shortest way
   (:func:`benchmark.scenes.geometry.separating_axis`), carrying the boxes that rest on it. A box overlapping
   more is left where it is and counted.
4. *Overlaps*: pairs that still interpenetrate (a chair tucked under a desk, books in their shelf) are left
   to :class:`benchmark.sim.physics.Simulator`, which never lets two boxes collide that overlap by more than
   ``overlap_tolerance`` when the scene is built.

Tested on the real fixture, where it takes every box from "falls or slides while settling" to "moves < 2 cm".
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from benchmark.scenes.geometry import Footprint, WALL_THICKNESS, separating_axis, wall_slabs
from benchmark.scenes.model import Box, Scene, SceneObject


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


def _point_in_box_footprint(xy: np.ndarray, box: Box, margin: float = 1e-6) -> bool:
    local = box.rotation()[:2, :2].T @ (np.asarray(xy, float) - box.center[:2])
    return bool(np.all(np.abs(local) <= box.half_extents[:2] + margin))


def apply_support(scene: Scene, config: SupportConfig = SupportConfig(),
                  wall_thickness: float = WALL_THICKNESS) -> tuple[Scene, dict]:
    """The support policy of the module docstring; returns a new scene and the counts of each step.

    ``wall_thickness`` must be the build's (``BuildConfig.physics.wall_thickness``): the walls are then the
    simulator's slabs."""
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
    walls = [Footprint.of(w) for w in wall_slabs(layout, scene.camera.position[:2], wall_thickness)]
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
                gap, ux, uy = separating_axis(Footprint.of(o.box), wall)
                depth = -gap
                if depth <= 1e-4:
                    continue
                if depth > config.wall_snap:
                    crossing = True
                    continue
                for c in carried(o.id):
                    c.box.center[:2] += np.array([ux, uy]) * (depth + 1e-3)
                moved = True
            moved_any |= moved
            if not moved:
                break
        counts["moved_out_of_wall"] += moved_any
        counts["crossing_wall"] += crossing
    return replace(scene, objects=objects), counts
