"""Physics against closed-form answers, and the paper's Figure 2 cases on a hand-written scene JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmark.labels.directions import STOP, label_sequence
from benchmark.sim.physics import PhysicsConfig, Simulator
from benchmark.scenes.model import Box, Camera, Layout, Scene, SceneObject, load_scene

FIGURE2 = Path(__file__).parent / "scenes" / "figure2.json"
DOWNWARD = set(range(8, 17))  # the 45-degree-below directions and straight down


def one_box(center, half=(0.2, 0.2, 0.2), walls=()):
    camera = Camera.look(640, 480, 520.0, [0.0, -2.0, 1.2], 20.0)
    obj = SceneObject(1, "box", Box(np.array(center, float), np.array(half, float), 0.0))
    return Scene("t", camera, [obj], Layout(0.0, 2.6, None, [np.array(w, float) for w in walls]))


def test_free_fall_matches_half_g_t_squared():
    config = PhysicsConfig(settle_ticks=0, linear_damping=0.0, max_ticks=60, rest_linear=-1.0)
    with Simulator(one_box([0.0, 1.0, 30.0]), config) as sim:
        traj = sim.push(1, [0.0, 1.0, 30.0], [0.0, 0.0, 0.0])
    n = np.arange(1, 61)
    dt, g = config.dt, config.gravity
    drop = 30.0 - traj.position[:, 2]
    # Bullet integrates semi-implicitly (v first, then x): after n ticks the drop is g dt^2 n (n + 1) / 2 exactly ...
    np.testing.assert_allclose(drop, g * dt**2 * n * (n + 1) / 2, rtol=1e-4)
    # ... which converges to the closed form 1/2 g t^2: within 2% after one second.
    assert drop[-1] == pytest.approx(0.5 * g * 1.0**2, rel=0.02)
    np.testing.assert_allclose(traj.linear_velocity[:, 2], -g * dt * n, rtol=1e-4)


@pytest.mark.parametrize("speed", [1.0, 2.0, 3.0])
def test_sliding_distance_matches_v2_over_2_mu_g(speed):
    config = PhysicsConfig(settle_ticks=0, linear_damping=0.0, max_ticks=200)
    mu = config.friction * config.friction  # Bullet multiplies the two bodies' coefficients: 0.25 box-on-floor
    with Simulator(one_box([0.0, 1.0, 0.2]), config) as sim:
        traj = sim.push(1, [-0.2, 1.0, 0.2], [speed * config.mass, 0.0, 0.0])  # through the centre: no spin
    assert traj.rested
    distance = traj.position[-1, 0] - 0.0
    assert distance == pytest.approx(speed**2 / (2 * mu * config.gravity), rel=0.10)
    assert abs(traj.position[-1, 1] - 1.0) < 0.01  # straight along the force


def test_impulse_through_centre_gives_dv_equal_j_over_m():
    config = PhysicsConfig(settle_ticks=0, mass=2.0, linear_damping=0.0, angular_damping=0.0)
    with Simulator(one_box([0.0, 1.0, 5.0]), config) as sim:  # in the air: no friction in tick 1
        traj = sim.push(1, [0.0, 1.0, 5.0], [1.0, 0.5, 0.0])
    np.testing.assert_allclose(traj.linear_velocity[0, :2], [0.5, 0.25], atol=1e-6)
    np.testing.assert_allclose(traj.angular_velocity[0], 0.0, atol=1e-6)


def test_push_restores_the_settled_state_every_time():
    with Simulator(one_box([0.0, 1.0, 0.2]), PhysicsConfig()) as sim:
        a = sim.push(1, [-0.2, 1.0, 0.25], [0.8, 0.0, 0.0])
        sim.push(1, [0.0, 0.8, 0.2], [0.0, 2.0, 0.0])
        b = sim.push(1, [-0.2, 1.0, 0.25], [0.8, 0.0, 0.0])
    np.testing.assert_array_equal(a.position, b.position)


def test_overlapping_boxes_are_not_pushed_apart_and_floating_ones_are_unstable():
    camera = Camera.look(640, 480, 520.0, [0.0, -2.0, 1.2], 20.0)
    shelf = SceneObject(1, "bookshelf", Box(np.array([0.0, 1.0, 0.5]), np.array([0.4, 0.2, 0.5])))
    book = SceneObject(2, "book", Box(np.array([0.0, 1.0, 0.5]), np.array([0.1, 0.1, 0.12])))  # inside the shelf
    floating = SceneObject(3, "box", Box(np.array([1.5, 1.0, 0.5]), np.array([0.2, 0.2, 0.2])))  # 30 cm up
    scene = Scene("overlap", camera, [shelf, book, floating], Layout(0.0, 2.6, None, []))
    with Simulator(scene, PhysicsConfig()) as sim:
        assert sim.ignored_pairs == [(1, 2)]
        assert sim.unstable == {2, 3}  # the book falls inside the shelf box; the box falls to the floor
        assert np.linalg.norm(sim.pose(1)[0] - shelf.box.center) < 0.005


# ---- the Figure 2 cases ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def figure2():
    scene = load_scene(FIGURE2)
    with Simulator(scene, PhysicsConfig()) as sim:
        assert sim.unstable == set(), "the hand-written scene must be at rest"
        yield scene, sim


def _labels(traj):
    return label_sequence(traj.sampled_velocities())


def test_pushed_into_a_wall_does_not_move(figure2):
    scene, sim = figure2
    box = scene.object(1).box  # flush against the back wall at y = 2.6
    traj = sim.push(1, [box.center[0], box.center[1] - 0.2, 0.2], [0.0, 1.2, 0.0])
    assert _labels(traj).tolist() == [STOP] * 6
    assert np.linalg.norm(traj.position[-1] - box.center) < 0.01


def test_pushed_off_a_desk_edge_falls(figure2):
    scene, sim = figure2
    cup = scene.object(3).box  # 1 cm from the desk's right edge
    traj = sim.push(3, [cup.center[0] - 0.04, cup.center[1], cup.center[2]], [0.6, 0.0, 0.0])
    labels = _labels(traj)
    assert labels[0] in (0, 8)  # first it goes right
    assert DOWNWARD & set(labels.tolist()), labels
    assert traj.position[-1, 2] < 0.1  # it ends on the floor


def test_free_box_moves_in_the_force_direction_first(figure2):
    scene, sim = figure2
    box = scene.object(4).box
    for azimuth, expected in [(0, 0), (90, 2), (180, 4), (225, 5)]:
        direction = np.array([np.cos(np.radians(azimuth)), np.sin(np.radians(azimuth)), 0.0])
        traj = sim.push(4, box.center - 0.2 * direction, 0.8 * direction)
        assert _labels(traj)[0] == expected, azimuth


def test_static_object_never_moves(figure2):
    scene, sim = figure2
    toilet = scene.object(5).box
    for force in ([5.0, 0.0, 0.0], [0.0, -5.0, 0.0]):
        traj = sim.push(5, toilet.center, force)
        assert _labels(traj).tolist() == [STOP] * 6
        np.testing.assert_allclose(traj.position[-1], toilet.center, atol=1e-6)


def test_pushed_into_a_heavy_neighbour_does_not_go_through(figure2):
    scene, sim = figure2
    box, counter = scene.object(6).box, scene.object(7).box  # 5 cm gap in y, the counter is a fixture
    traj = sim.push(6, [box.center[0], box.center[1] + 0.2, 0.2], [0.0, -2.0, 0.0])
    assert _labels(traj)[0] == 6  # toward the camera (-y) ...
    front_of_counter = counter.center[1] + counter.half_extents[1]
    deepest = traj.position[:, 1].min() - box.half_extents[1]
    assert deepest > front_of_counter - 0.02  # ... at most a contact's worth of penetration, never through
    assert traj.position[-1, 1] - box.half_extents[1] > front_of_counter - 0.005  # and it ends outside
    assert traj.ticks < 40  # and it stops (or bounces) right there


def test_simulate_cli_prints_velocities_and_labels(capsys):
    from benchmark.cli import main

    code = main(["simulate", "--scene", str(FIGURE2), "--object", "4", "--point=-0.4,1.2,0.2",
                 "--force", "0.5,0,0", "--level", "2"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["labels"][0] == 0 and out["names"][0] == "right"
    assert len(out["velocities"]) == 6 and out["impulse"] == [1.0, 0.0, 0.0]


def test_static_bodies_as_rigid_bodies_change_no_trajectory():
    """Floor, walls and immovable objects as plain static rigid bodies (the default) against the same world with
    every body a multibody: the same labels and trajectories to rounding (1e-9 m; measured up to 5e-13 m), push
    after push, on the Figure 2 room and a procedural one."""
    from benchmark.data.build import scene_rng
    from benchmark.scenes.procedural import generate_scene

    rooms = [load_scene(FIGURE2), generate_scene("proc-000003", scene_rng(0, "proc-000003").spawn(3)[0].spawn(2)[0])]
    rng = np.random.default_rng(0)
    for scene in rooms:
        pushes = []
        for obj in scene.objects:
            if not obj.immovable:
                direction = rng.normal(size=2)
                direction /= np.linalg.norm(direction)
                pushes.append((obj.id, obj.box.center, np.r_[direction * rng.uniform(0.1, 2.0), 0.0]))
        results = []
        for rigid in (True, False):
            with Simulator(scene, PhysicsConfig(static_rigid_bodies=rigid)) as sim:
                results.append([sim.push(o, p, j) for o, p, j in pushes[:12]])
        assert len(results[0]) >= 4
        for a, b in zip(*results):
            np.testing.assert_array_equal(_labels(a), _labels(b))
            assert a.ticks == b.ticks
            np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-9)


def test_pybullet_is_imported_without_its_banner():
    """Each build worker imports pybullet; its C banner ("pybullet build time: ...") would cross the progress bar."""
    import subprocess
    import sys

    code = "from benchmark.sim.physics import import_pybullet; p = import_pybullet(); print(p.DIRECT)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "2"
    assert "pybullet build time" not in proc.stderr and "pybullet build time" not in proc.stdout
