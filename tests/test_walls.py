"""Physics walls against rendered walls in an L-shaped room.

Each rendered wall pixel's ray is cast again, in closed form, against the wall boxes read back from the
simulator's Bullet world (their collision shapes and poses, as built). The rasteriser and the collision world
must put the same wall at the same depth, the L's reflex corner included (dataset format 1's simulator closed
it with a post the renderer did not draw).
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.scenes.model import Camera, Layout, Scene
from benchmark.sim.physics import PhysicsConfig, Simulator
from benchmark.sim.render import Renderer

REFLEX = np.array([1.5, 2.0])  # the L's inner corner


def l_room() -> Scene:
    floor = np.array([[1.5, 0.0], [4.0, 0.0], [4.0, 5.0], [0.0, 5.0], [0.0, 2.0], [1.5, 2.0]])  # CCW, one notch
    walls = [np.stack([floor[i], floor[(i + 1) % 6]]) for i in range(6)]
    # looking towards the reflex corner from the far side of the room (azimuth 135 degrees), pitched down
    camera = Camera.look(640, 480, 520.0, [3.4, 0.6, 1.4], pitch_deg=12.0, yaw_deg=45.0)
    return Scene("l-room", camera, [], Layout(0.0, 2.6, floor, walls))


@pytest.fixture(scope="module")
def measured():
    scene = l_room()
    cam = scene.camera
    with Renderer() as r:
        res = r.render(scene, np.random.default_rng(0))
    vv, uu = np.mgrid[1:cam.height - 1:3, 1:cam.width - 1:3]
    vv, uu = vv.ravel(), uu.ravel()
    depth = res.depth[vv, uu].astype(float)
    d = cam.ray(uu + 0.5, vv + 0.5)
    along = d @ cam.R[2]  # camera-z depth per unit of ray length
    hit = cam.position + d * (depth / along)[:, None]
    # wall pixels: something hit, neither floor nor ceiling, and not on a depth edge
    smooth = np.ones(len(vv), bool)
    for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        smooth &= np.abs(res.depth[vv + dv, uu + du] - res.depth[vv, uu]) < 0.02
    wall = (depth > 0) & (hit[:, 2] > 0.05) & (hit[:, 2] < 2.55) & smooth & (res.instances[vv, uu] == 0)
    # Bullet answers shape queries for multibodies only: the walls are built as such here (their geometry is the same
    # either way; tests/test_physics.py checks that the body type changes no trajectory)
    with Simulator(scene, PhysicsConfig(static_rigid_bodies=False)) as sim:
        boxes = []
        for body in sim.walls:  # the boxes as Bullet holds them: full extents, pose, quaternion (x, y, z, w)
            dims = np.array(sim.p.getCollisionShapeData(body, -1, physicsClientId=sim.client)[0][3])
            pos, orn = sim.p.getBasePositionAndOrientation(body, physicsClientId=sim.client)
            R = np.array(sim.p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            boxes.append((np.array(pos), R, dims / 2))
    t_best = np.full(wall.sum(), np.inf)
    for centre, R, half in boxes:  # slab test in each box's frame
        o, dl = (cam.position - centre) @ R, d[wall] @ R
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o) / dl, (half - o) / dl
        t_in, t_out = np.nanmax(np.minimum(t1, t2), axis=1), np.nanmin(np.maximum(t1, t2), axis=1)
        t_best = np.where((t_in <= t_out) & (t_in > 0) & (t_in < t_best), t_in, t_best)
    phys_depth = t_best * along[wall]
    phys_hit = cam.position + d[wall] * t_best[:, None]
    near_reflex = (np.hypot(*(hit[wall][:, :2] - REFLEX).T) < 0.25) | (np.hypot(*(phys_hit[:, :2] - REFLEX).T) < 0.25)
    return {"render": depth[wall], "physics": phys_depth, "is_wall": np.isfinite(t_best), "near_reflex": near_reflex}


def test_the_view_holds_many_wall_pixels_and_the_reflex_corner(measured):
    assert len(measured["render"]) > 5000
    assert measured["near_reflex"].sum() > 50


def test_away_from_the_reflex_corner_physics_and_render_meet_the_same_wall(measured):
    away = ~measured["near_reflex"]
    assert measured["is_wall"][away].all()
    err = np.abs(measured["physics"][away] - measured["render"][away])
    assert np.percentile(err, 99) < 0.005 and err.max() < 0.02, np.percentile(err, [50, 99, 100])


def test_at_the_reflex_corner_physics_and_render_agree_too(measured):
    near = measured["near_reflex"]
    err = np.abs(measured["physics"][near] - measured["render"][near])
    assert err.max() < 0.02, np.percentile(err, [50, 99, 100])
