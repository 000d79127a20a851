"""The label convention of docs/conventions.md, "Directions and stop": 17 directions + stop, quantisation, stop
threshold, padding."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.labels.directions import (
    CLASS_NAMES, DEFAULT_STOP_SPEED, DIRECTIONS, NUM_CLASSES, SEQUENCE_LENGTH, STOP, describe, label_sequence,
    pad, quantise, sequence_length,
)


def test_seventeen_unit_vectors_in_the_fixed_order():
    assert DIRECTIONS.shape == (17, 3) and NUM_CLASSES == 18 and STOP == 17
    np.testing.assert_allclose(np.linalg.norm(DIRECTIONS, axis=1), 1.0)
    np.testing.assert_allclose(DIRECTIONS[0], [1, 0, 0], atol=1e-12)  # azimuth 0 along +x
    np.testing.assert_allclose(DIRECTIONS[2], [0, 1, 0], atol=1e-12)  # azimuth 90 along +y, away from the camera
    np.testing.assert_allclose(DIRECTIONS[1], [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-12)  # counter-clockwise
    np.testing.assert_allclose(DIRECTIONS[10], [0, np.sqrt(0.5), -np.sqrt(0.5)], atol=1e-12)  # away, 45 deg down
    np.testing.assert_allclose(DIRECTIONS[16], [0, 0, -1], atol=1e-12)
    assert CLASS_NAMES[2] == "away" and CLASS_NAMES[10] == "away-down" and CLASS_NAMES[16] == "down"
    assert CLASS_NAMES[STOP] == "stop"


def test_each_direction_maps_to_itself_at_any_speed_above_the_threshold():
    for speed in (DEFAULT_STOP_SPEED * 1.01, 1.0, 10.0):
        np.testing.assert_array_equal(quantise(DIRECTIONS * speed), np.arange(17))


def test_boundaries_between_directions():
    # 22.4 deg is nearer 0 deg, 22.6 deg nearer 45 deg (horizontal)
    for deg, expected in [(22.4, 0), (22.6, 1), (337.6, 0), (337.4, 7)]:
        v = [np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0]
        assert quantise(np.array(v)) == expected, deg
    # elevation: -22.4 deg is horizontal, -22.6 deg is the 45-deg-down ring, -67.6 deg is straight down
    for elev, expected in [(-22.4, 2), (-22.6, 10), (-67.4, 10), (-67.6, 16)]:
        e = np.radians(elev)
        assert quantise(np.array([0.0, np.cos(e), np.sin(e)])) == expected, elev
    # upward motion (the other half-sphere, rare) goes to the nearest horizontal direction
    assert quantise(np.array([0.0, 1.0, 0.9])) == 2
    # a tie goes to the lower class index: 22.5 deg is as near 0 (class 0) as 45 (class 1), 67.5 deg 45 and 90,
    # -22.5 deg 0 and 315 (class 7)
    for deg, expected in [(22.5, 0), (67.5, 1), (112.5, 2), (-22.5, 0)]:
        v = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0])
        assert quantise(v) == expected, deg


def test_stop_threshold():
    assert quantise(np.array([DEFAULT_STOP_SPEED * 0.99, 0, 0])) == STOP
    assert quantise(np.array([DEFAULT_STOP_SPEED * 1.01, 0, 0])) == 0
    assert quantise(np.zeros(3)) == STOP
    assert quantise(np.array([0.2, 0, 0]), stop_speed=0.3) == STOP


def test_padding_and_termination_at_the_first_stop():
    np.testing.assert_array_equal(pad([2, 10]), [2, 10, STOP, STOP, STOP, STOP])
    np.testing.assert_array_equal(pad([]), [STOP] * 6)
    np.testing.assert_array_equal(pad([1, STOP, 3]), [1, STOP, STOP, STOP, STOP, STOP])  # motion after a stop is cut
    np.testing.assert_array_equal(pad([0] * 8), [0] * 6)
    velocities = np.array([[0.5, 0, 0], [0.3, 0, 0], [0.01, 0, 0], [0.4, 0, 0]])
    np.testing.assert_array_equal(label_sequence(velocities), [0, 0, STOP, STOP, STOP, STOP])


def test_sequence_length_and_names():
    assert sequence_length(np.array([STOP] * 6)) == 1  # no motion is length 1 (the paper)
    assert sequence_length(np.array([2, 10, STOP, STOP, STOP, STOP])) == 3
    assert sequence_length(np.array([2] * 6)) == SEQUENCE_LENGTH
    np.testing.assert_array_equal(sequence_length(np.array([[STOP] * 6, [0, STOP, 0, 0, 0, 0]])), [1, 2])
    assert describe([2, 10, 16, STOP, STOP, STOP]) == ["away", "away-down", "down", "stop"]


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="last axis of size 3"):
        quantise(np.zeros((4, 2)))
