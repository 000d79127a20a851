"""The ``scene_features`` ceiling: its geometric features on a hand-made room, the label rotation, and the rule
fitted and tested on the tiny dataset (deterministic for a seed, a ceiling on the leaderboard)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines.scene_features import (
    FAR_M,
    FEATURES,
    SceneFeatures,
    push_features,
    rotate_labels,
    scene_geometry,
    sweep_distance,
)
from benchmark.labels.directions import STOP
from benchmark.scenes.model import Box, Camera, Layout, Scene, SceneObject

S = STOP


def room(*objects) -> Scene:
    """A 6 m x 4 m room, x in [-3, 3], y in [-1, 3], with the given objects."""
    corners = np.array([[-3, -1], [3, -1], [3, 3], [-3, 3]], float)
    walls = [corners[[i, (i + 1) % 4]] for i in range(4)]
    return Scene("hand", Camera.look(640, 480, 520, [0, 0, 1.2], 15), list(objects), Layout(0.0, 2.6, corners, walls))


def features(scene, object_id, impact, impulse) -> dict:
    return dict(zip(FEATURES, push_features(scene_geometry(scene), object_id, np.array(impact, float),
                                            np.array(impulse, float))))


BOX = SceneObject(1, "box", Box(np.array([0.0, 2.0, 0.25]), np.array([0.25, 0.2, 0.25]), 0.0))  # 1 m from y = 3


def test_wall_distance_toward_a_wall_and_the_sentinel_away_from_it():
    toward = features(room(BOX), 1, [0.0, 1.8, 0.25], [0.0, 0.6, 0.0])  # along +y, into the wall at y = 3
    assert toward["wall_m"] == pytest.approx(1.0 - 0.2, abs=1e-6)  # 1 m from the centre less the half-extent
    assert toward["wall_cone_m"] == pytest.approx(0.8, abs=1e-6)  # the straight push meets it first
    assert toward["extent_along"] == pytest.approx(0.2) and toward["extent_across"] == pytest.approx(0.25)
    away = features(room(BOX), 1, [0.0, 2.2, 0.25], [0.0, -0.6, 0.0])  # the wall at y = -1 is 2.8 m off
    assert away["wall_m"] == FAR_M and away["object_m"] == FAR_M and away["object_static"] == -1
    assert away["support_edge_m"] == FAR_M and away["on_furniture"] == 0 and away["support_height"] == 0


def test_a_turned_box_slides_until_its_corner_meets_the_wall():
    turned = SceneObject(1, "box", Box(np.array([0.0, 2.0, 0.25]), np.array([0.2, 0.2, 0.25]), math.radians(45)))
    f = features(room(turned), 1, [0.0, 2.0 - 0.2 * math.sqrt(2), 0.25], [0.0, 1.0, 0.0])
    assert f["extent_along"] == pytest.approx(0.2 * math.sqrt(2))
    assert f["wall_m"] == pytest.approx(1.0 - 0.2 * math.sqrt(2), abs=2e-3)  # the sweep is shrunk by 1 mm


def test_a_box_flush_beside_a_wall_slides_along_it():
    flush = SceneObject(1, "box", Box(np.array([2.75, 1.0, 0.25]), np.array([0.25, 0.2, 0.25]), 0.0))  # x = 3 wall
    f = features(room(flush), 1, [2.75, 0.8, 0.25], [0.0, 0.5, 0.0])  # along +y, parallel to the wall it touches
    assert f["wall_m"] == pytest.approx(3.0 - 1.0 - 0.2, abs=1e-6)  # the far wall at y = 3, not the one beside it


def test_objects_ahead_supports_edges_and_the_lever_arm():
    desk = SceneObject(2, "desk", Box(np.array([-1.5, 2.0, 0.4]), np.array([0.5, 0.3, 0.4]), 0.0))
    cup = SceneObject(3, "cup", Box(np.array([-1.2, 2.0, 0.85]), np.array([0.04, 0.04, 0.05]), 0.0))
    counter = SceneObject(4, "counter", Box(np.array([1.5, 2.0, 0.4]), np.array([0.3, 0.3, 0.4]), 0.0))
    scene = room(BOX, desk, cup, counter)
    to_desk = features(scene, 1, [0.25, 2.05, 0.4], [-0.5, 0.0, 0.0])  # along -x: the desk's face at x = -1
    assert to_desk["object_m"] == pytest.approx(0.75, abs=1e-6) and to_desk["object_static"] == 0
    assert to_desk["lever_along"] == pytest.approx(-0.25) and to_desk["lever_across"] == pytest.approx(-0.05)
    assert to_desk["impact_height"] == pytest.approx(0.4) and to_desk["impact_height_frac"] == pytest.approx(0.8)
    to_counter = features(scene, 1, [-0.25, 2.0, 0.25], [0.5, 0.0, 0.0])  # along +x: the counter is immovable
    assert to_counter["object_m"] == pytest.approx(1.2 - 0.25, abs=1e-6) and to_counter["object_static"] == 1
    off = features(scene, 1, [0.0, 1.8, 0.25], [0.0, 0.5, 0.0])  # along +y: desk and counter 60 degrees aside
    assert off["object_m"] == FAR_M and off["wall_m"] == pytest.approx(0.8, abs=1e-6)
    to_edge = features(scene, 3, [-1.24, 2.0, 0.85], [0.3, 0.0, 0.0])  # the cup, towards the desk's edge at -1.0
    assert to_edge["support_edge_m"] == pytest.approx(0.2) and to_edge["on_furniture"] == 1
    assert to_edge["support_height"] == pytest.approx(0.8) and to_edge["object_m"] == FAR_M  # the desk: its support
    assert features(scene, 3, [-1.16, 2.0, 0.85], [-0.3, 0.0, 0.0])["support_edge_m"] == pytest.approx(0.8)
    assert features(scene, 2, [-1.0, 2.0, 0.4], [-0.3, 0.0, 0.0])["n_on_top"] == 1
    assert to_edge["aspect"] == pytest.approx(0.05 / 0.04) and to_edge["category"] == 36  # cup: PUSHED_CATEGORIES


def test_sweep_distance_hand_cases():
    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    ahead = square + [3.0, 0.0]  # a unit square 2 m of gap to the right
    aside = square + [0.0, 3.0]
    d = sweep_distance(square, np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]), np.stack([ahead, aside]))
    np.testing.assert_allclose(d, [[2.0, np.inf], [np.inf, 2.0], [np.inf, np.inf]])
    assert sweep_distance(square, np.array([[1.0, 0.0]]), np.stack([square + [0.5, 0.2]]))[0, 0] == 0.0  # overlap


def test_labels_turn_into_the_force_frame_and_back():
    labels = np.array([[2, 2, S, S, S, S], [10, 16, S, S, S, S], [1, 7, 0, S, S, S]])
    k = np.array([2, 3, 7])
    turned = rotate_labels(labels, k)
    np.testing.assert_array_equal(turned, [[0, 0, S, S, S, S], [15, 16, S, S, S, S], [2, 0, 1, S, S, S]])
    np.testing.assert_array_equal(rotate_labels(turned, -k), labels)


def test_the_rule_fits_predicts_and_is_deterministic_for_a_seed(tiny_dataset):
    from benchmark.data.format import load_pushes

    table = load_pushes(tiny_dataset)
    train = table[table["split"] == "train"].reset_index(drop=True)
    test = table[table["split"] == "test"].reset_index(drop=True)
    first = SceneFeatures(seed=3, data_dir=str(tiny_dataset)).fit(train)
    pred = first.predict(test)
    assert pred.shape == (len(test), 6) and pred.dtype == np.int64
    assert ((pred >= 0) & (pred <= S)).all()
    after_stop = np.cumsum(pred == S, axis=1) > 0
    assert (pred[after_stop] == S).all()  # stop-padded
    again = SceneFeatures(seed=3, data_dir=str(tiny_dataset)).fit(train)
    np.testing.assert_array_equal(again.predict(test), pred)
    assert again.state() == first.state() and first.state()["features"] == list(FEATURES)
    x = first.features(test)
    assert x.shape == (len(test), len(FEATURES)) and np.isfinite(x).all()


def test_the_rule_is_a_ceiling_and_refuses_bad_kwargs(tiny_dataset):
    from benchmark.errors import ConfigError
    from benchmark.eval.rules import build_rule
    from benchmark.leaderboard import _model_kind

    assert _model_kind("scene_features") == "ceiling" == _model_kind("physics_oracle")
    with pytest.raises(ConfigError, match="decode"):
        build_rule("scene_features", 0, tiny_dataset, {"decode": "greedy"})
    with pytest.raises(ConfigError, match="mirror"):
        build_rule("scene_features", 0, tiny_dataset, {"mirror": True, "frame": "world"})
