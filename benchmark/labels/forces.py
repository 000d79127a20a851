"""Sampling forces: impact pixels, the impact point on the object's box, the push direction and magnitudes.

The impact point is where the camera ray through the impact pixel first hits the object's box
(:func:`benchmark.scenes.geometry.ray_box`), so the same
code serves rendered and real images. The push is horizontal (f_z = 0, as the paper) and goes into the hit
face: for a side face its azimuth is within ``ForceConfig.max_angle_deg`` of the face's inward normal; for the
top face (a horizontal shove on top) any azimuth. The same direction is applied at ``levels`` magnitudes
(1x, 2x, 3x a per-push unit impulse), as the released code did.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from benchmark.scenes.geometry import ray_box
from benchmark.scenes.model import Box, Camera


@dataclass(frozen=True)
class ForceConfig:
    objects_per_scene: int = 10  # at most this many visible movable objects pushed per scene (random choice)
    points_per_object: int = 1  # impact pixels sampled per pushed object
    levels: int = 3  # magnitude levels: the same direction at 1x, 2x, ... levels x the unit impulse
    unit_impulse_min: float = 0.04  # N s; the per-push unit impulse is log-uniform in [min, max] ...
    unit_impulse_max: float = 1.20  # ... (mass 1 kg: 1x gives dv = unit m/s for a push through the centre)
    max_angle_deg: float = 60.0  # side faces: push azimuth within this of the face's inward normal
    min_visible_pixels: int = 20  # an object with fewer visible pixels is not pushed

    def to_dict(self) -> dict:
        return asdict(self)


def push_azimuth(normal: np.ndarray, rng: np.random.Generator, max_angle_deg: float) -> float:
    """Azimuth (degrees, [0, 360)) of a horizontal push into the face with outward ``normal``."""
    if abs(normal[2]) > 0.5:  # the top (or bottom) face: a horizontal shove in any direction
        return float(rng.uniform(0.0, 360.0))
    inward = math.degrees(math.atan2(-normal[1], -normal[0]))
    return float((inward + rng.uniform(-max_angle_deg, max_angle_deg)) % 360.0)


@dataclass
class Push:
    """One push of one object: where, which way, how hard."""

    object_id: int
    point_index: int  # which sampled impact pixel of this object
    level: int  # magnitude level, 1..levels
    pixel: tuple[int, int]  # impact pixel (column u, row v) at source resolution; the ray is through its centre
    point: np.ndarray  # (3,) impact point, world
    azimuth_deg: float  # direction of the force, degrees (0 along +x, 90 along +y)
    impulse: np.ndarray  # (3,) N s, horizontal


def sample_pushes(
    object_id: int,
    box: Box,
    camera: Camera,
    visible_pixels: np.ndarray,
    rng: np.random.Generator,
    config: ForceConfig = ForceConfig(),
) -> list[Push]:
    """Pushes for one object from its visible pixels ``(P, 2)`` as (u, v) integer pixel coordinates.

    Pixels whose ray misses the box (mask rounding at silhouettes) are redrawn, up to a bound.
    """
    pushes: list[Push] = []
    if len(visible_pixels) < config.min_visible_pixels:
        return pushes
    for k in range(config.points_per_object):
        hit = None
        for _ in range(16):
            u, v = (int(x) for x in visible_pixels[rng.integers(len(visible_pixels))])
            hit = ray_box(camera.position, camera.ray([u + 0.5], [v + 0.5])[0], box)  # through the pixel centre
            if hit is not None:
                break
        if hit is None:
            continue
        azimuth = push_azimuth(hit.normal, rng, config.max_angle_deg)
        unit = math.exp(rng.uniform(math.log(config.unit_impulse_min), math.log(config.unit_impulse_max)))
        direction = np.array([math.cos(math.radians(azimuth)), math.sin(math.radians(azimuth)), 0.0])
        for level in range(1, config.levels + 1):
            pushes.append(Push(object_id, k, level, (u, v), hit.point, azimuth, direction * unit * level))
    return pushes
