"""The label space: 17 quantised velocity directions plus ``stop`` (docs/conventions.md, "Directions and stop").

World frame (docs/conventions.md, "World frame and units"): x right, y forward (away from the camera), z up.

* 0-7   horizontal, azimuth 0, 45, ..., 315 degrees (0 along +x, 90 along +y, counter-clockwise from above)
* 8-15  the same azimuths, 45 degrees below the horizontal
* 16    straight down
* 17    stop

A velocity maps to the direction of largest cosine; a speed under the stop threshold maps to stop. A
sequence ends at its first stop and is stored as ``SEQUENCE_LENGTH`` labels padded with stop.
"""

from __future__ import annotations

import math

import numpy as np

from benchmark import arith

NUM_DIRECTIONS = 17
STOP = 17  # the stop class index
NUM_CLASSES = NUM_DIRECTIONS + 1
SEQUENCE_LENGTH = 6  # T in the paper: at most 6 sampled velocities per push
SAMPLE_TICKS = (1, 7, 13, 19, 25, 31)  # ticks (1/60 s) at whose end the velocity is sampled
DEFAULT_STOP_SPEED = 0.05  # m/s; a sampled centre-of-mass speed below this is "stop" (our convention)


def _direction_vectors() -> np.ndarray:
    az = np.deg2rad(np.arange(8) * 45.0)
    horizontal = np.stack([np.cos(az), np.sin(az), np.zeros(8)], axis=1)
    c = np.sqrt(0.5)
    below = np.stack([c * np.cos(az), c * np.sin(az), -c * np.ones(8)], axis=1)
    down = np.array([[0.0, 0.0, -1.0]])
    return np.concatenate([horizontal, below, down], axis=0)


DIRECTIONS: np.ndarray = _direction_vectors()  # (17, 3) unit vectors, row i is class i
DIRECTIONS.setflags(write=False)


def _direction_vectors_fixed() -> np.ndarray:
    """:data:`DIRECTIONS` from the C library's sine and cosine, one value at a time (``benchmark.arith``, fixed)."""
    c = math.sqrt(0.5)
    rows = []
    for scale, z in ((1.0, 0.0), (c, -c)):
        for k in range(8):
            az = math.radians(45.0 * k)
            rows.append([scale * math.cos(az), scale * math.sin(az), z])
    return np.array(rows + [[0.0, 0.0, -1.0]])


_FIXED_DIRECTIONS = _direction_vectors_fixed()
_FIXED_DIRECTIONS.setflags(write=False)

_AZIMUTH_NAMES = ("right", "right-away", "away", "left-away", "left", "left-toward", "toward", "right-toward")
CLASS_NAMES: tuple[str, ...] = (
    _AZIMUTH_NAMES
    + tuple(f"{n}-down" for n in _AZIMUTH_NAMES)
    + ("down", "stop")
)


def quantise(velocities: np.ndarray, stop_speed: float = DEFAULT_STOP_SPEED) -> np.ndarray:
    """Map velocities ``(..., 3)`` to class indices ``(...)``: largest cosine, or STOP under ``stop_speed``.

    Ties in cosine go to the lower class index (``argmax`` takes the first maximum).
    """
    v = np.asarray(velocities, dtype=np.float64)
    if v.shape[-1] != 3:
        raise ValueError(f"velocities must have a last axis of size 3, got shape {v.shape}")
    if arith.fixed():
        speed = arith.row_norms(v)[..., 0]
        cosine = arith.fixed_matmul(v, _FIXED_DIRECTIONS.T)  # (..., 17), proportional to the cosine
    else:
        speed = np.linalg.norm(v, axis=-1)
        cosine = v @ DIRECTIONS.T
    return np.where(speed < stop_speed, STOP, np.argmax(cosine, axis=-1)).astype(np.int64)


def terminate(labels):
    """Everything after the first stop becomes stop (a sequence ends at its first stop). ``(..., T)``.

    One rule for both array kinds: a numpy array (or list) gives a new int64 numpy array; a torch tensor gives
    a tensor on its own device (greedy decoding calls it on the model's output).
    """
    if not hasattr(labels, "masked_fill"):  # numpy (or a list): work on an int64 copy
        labels = np.array(labels, dtype=np.int64, copy=True)
    stopped = (labels == STOP).cumsum(-1) > 0  # (..., T) True from the first stop on
    return labels * ~stopped + STOP * stopped


def pad(labels, length: int = SEQUENCE_LENGTH) -> np.ndarray:
    """Pad (or cut) a 1-D label sequence to ``length`` with stop, then terminate at its first stop."""
    seq = np.full(length, STOP, dtype=np.int64)
    labels = np.asarray(labels, dtype=np.int64)[:length]
    seq[: len(labels)] = labels
    return terminate(seq)


def label_sequence(sampled_velocities: np.ndarray, stop_speed: float = DEFAULT_STOP_SPEED) -> np.ndarray:
    """The stored label sequence of one push: the (<= 6, 3) sampled velocities quantised, padded with stop."""
    return pad(quantise(np.asarray(sampled_velocities).reshape(-1, 3), stop_speed))


def sequence_length(labels: np.ndarray) -> np.ndarray:
    """The paper's sequence length: labels up to and including the first stop (no motion = 1), at most T."""
    labels = np.asarray(labels)
    moving = np.cumprod(labels != STOP, axis=-1).sum(axis=-1)
    return np.minimum(moving + 1, labels.shape[-1])


def describe(labels) -> list[str]:
    """Human names of a sequence up to and including its first stop, e.g. ``['away', 'away-down', 'stop']``."""
    out = []
    for label in np.asarray(labels).tolist():
        out.append(CLASS_NAMES[label])
        if label == STOP:
            break
    return out
