"""``depth_geometry``: the geometry it measures in a depth image ray-cast by hand here (a floor, a wall, a box), and
the rule fitted on the tiny dataset (deterministic for a seed; a method on the leaderboard, not a ceiling)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.depth_geometry import (
    AHEAD_M,
    BIN_M,
    CELLS,
    DROPS,
    FEATURES,
    DepthGeometry,
    DepthScene,
    back_project,
    push_features,
)
from benchmark.scenes.model import Camera

W, H, F = 320, 240, 260.0
CAMERA = Camera.look(W, H, F, [0.0, 0.0, 1.2], 25)  # looking along +y, pitched 25 degrees down
BOX_LO, BOX_HI = np.array([-0.2, 1.9, 0.0]), np.array([0.2, 2.2, 0.3])  # a 40 x 30 x 30 cm box on the floor


def render(wall_y: float | None) -> np.ndarray:
    """The uint16 mm depth image of a floor at z = 0, the box, and (if given) a wall y = wall_y, ray-cast here."""
    v, u = np.mgrid[0:H, 0:W]
    rays = CAMERA.ray((u + 0.5).ravel(), (v + 0.5).ravel())  # (N, 3) unit, world frame
    o = CAMERA.position
    t = np.full(len(rays), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        floor = np.where(rays[:, 2] < 0, -o[2] / rays[:, 2], np.inf)
        t = np.minimum(t, floor)
        if wall_y is not None:
            t = np.minimum(t, np.where(rays[:, 1] > 0, (wall_y - o[1]) / rays[:, 1], np.inf))
        t0, t1 = (BOX_LO - o) / rays, (BOX_HI - o) / rays  # slab test
        near = np.nanmax(np.minimum(t0, t1), axis=1)
        far = np.nanmin(np.maximum(t0, t1), axis=1)
    t = np.where((near <= far) & (near > 0), np.minimum(t, near), t)
    forward = CAMERA.R[2]  # the camera's optical axis in the world frame
    z = t * (rays @ forward)  # depth along the optical axis
    return np.where(np.isfinite(z), np.round(z * 1000), 0).astype(np.uint16).reshape(H, W)


def box_pixels() -> np.ndarray:
    corners = np.array([[x, y, z] for x in (BOX_LO[0], BOX_HI[0]) for y in (BOX_LO[1], BOX_HI[1])
                        for z in (BOX_LO[2], BOX_HI[2])])
    uv, _ = CAMERA.project(corners)
    return np.array([*uv.min(axis=0), *uv.max(axis=0)])


def push(depth, azimuth, impact_world) -> dict:
    scene = DepthScene(depth, CAMERA.K, CAMERA.R, CAMERA.position)
    uv, _ = CAMERA.project(np.array([impact_world], float))
    return dict(zip(FEATURES, push_features(scene, box_pixels(), np.floor(uv[0]).astype(int), azimuth, 0.8)))


def test_back_projection_puts_a_pixel_where_its_ray_meets_the_floor():
    depth = render(None)
    points, _, pixels = back_project(depth, CAMERA.K, CAMERA.R, CAMERA.position, stride=1)
    assert len(points) == (depth > 0).sum()
    floor_points = points[points[:, 2] < 0.01]
    assert np.abs(floor_points[:, 2]).max() < 0.01  # mm rounding of the depth only
    # the bottom row's middle pixel: its ray meets z = 0 at the distance we compute from the pitch alone
    row, col = H - 1, W // 2
    ray = CAMERA.ray([col + 0.5], [row + 0.5])[0]
    expected = CAMERA.position - ray * CAMERA.position[2] / ray[2]
    i = np.flatnonzero((np.arange(H * W) == row * W + col)[depth.ravel() > 0])[0]
    np.testing.assert_allclose(points[i], expected, atol=5e-3)
    assert tuple(pixels[i]) == (col, row)  # each point comes with its own pixel, (column, row)


def test_a_wall_ahead_is_found_at_its_distance_and_not_when_pushed_away():
    depth = render(wall_y=3.0)  # 0.8 m beyond the box's far face
    toward = push(depth, 90.0, [0.0, 1.9, 0.15])  # into the box's near face, along +y
    assert toward["object_height"] == pytest.approx(0.3, abs=0.03)
    assert toward["impact_height"] == pytest.approx(0.15, abs=0.03)
    assert toward["bottom_above_floor"] == pytest.approx(0.0, abs=0.02)
    assert abs(toward["lever_across"]) < 0.05  # pushed through the middle
    assert toward["obstacle_m"] == pytest.approx(3.0 - 1.9, abs=BIN_M + 1e-9)  # the wall, binned
    assert toward["drop_m"] == AHEAD_M  # the floor goes on: no edge
    no_wall = push(render(wall_y=None), 90.0, [0.0, 1.9, 0.15])
    assert no_wall["obstacle_m"] == AHEAD_M  # the same push without the wall: nothing ahead
    away = push(depth, 270.0, [0.0, 2.2, 0.15])  # toward the camera: open floor
    assert away["obstacle_cone_m"] == AHEAD_M


def test_an_off_centre_impact_has_a_lever_arm_of_its_offset():
    depth = render(wall_y=None)
    left = push(depth, 90.0, [-0.15, 1.9, 0.15])  # 15 cm left of the middle, pushed along +y
    assert left["lever_across"] == pytest.approx(0.15, abs=0.04)  # across = 90 degrees left of the push: +x is -n
    assert left["extent_across"] == pytest.approx(0.2, abs=0.04)


def test_the_rule_fits_predicts_deterministically_and_is_a_method(tiny_dataset):
    from benchmark.data.format import load_pushes
    from benchmark.leaderboard import _model_kind

    table = load_pushes(tiny_dataset)
    train = table[table["split"] == "train"].reset_index(drop=True)
    test = table[table["split"] == "test"].reset_index(drop=True)
    first = DepthGeometry(seed=1, data_dir=str(tiny_dataset)).fit(train)
    pred = first.predict(test)
    assert pred.shape == (len(test), 6) and pred.dtype == np.int64
    again = DepthGeometry(seed=1, data_dir=str(tiny_dataset)).fit(train)
    np.testing.assert_array_equal(again.predict(test), pred)
    used = first.state()["features"]
    assert used == [f for f in FEATURES if f not in CELLS and f not in DROPS]  # cells and drops are off by default
    assert {"obstacle_m", "obstacle_cone_m", "obstacle_gap"} <= set(used) and len(used) == 25  # docs/models.md
    assert not any(f.startswith(("obst_centre_", "support_", "drop_")) for f in used)  # no cells, no drops
    with_drops = DepthGeometry(seed=1, data_dir=str(tiny_dataset), drops=True).state()["features"]
    assert set(with_drops) - set(used) == {"drop_m", "drop_gap"}
    assert first.features(test).shape == (len(test), len(FEATURES) - len(CELLS) - len(DROPS))
    assert _model_kind("depth_geometry") == "baseline"  # a method: ranked, never a floor or a ceiling
