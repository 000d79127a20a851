"""The geometric noise of what a camera cannot resolve: one rule for the physics oracle and the outcome
distributions of dataset format 3 (``benchmark.data.build``).

A draw perturbs every object of a scene (one draw per object, in scene order, so the same scene and generator
give the same noise):

* centre (x, y): N(0, ``noise.centre_m``) per axis; the box's bottom height is kept, so supports hold;
* yaw: N(0, ``noise.yaw_deg``) degrees;
* horizontal size (half-extents x, y): x (1 + N(0, ``noise.size``)), clipped to [0.5, 1.5]; the height is kept
  (a taller table would bury what stands on it).

The impact point moves with its object (:func:`carry_point` keeps it in the box's own, scaled frame). Walls,
floor and the camera are not perturbed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from benchmark import arith
from benchmark.scenes.model import Box, Scene


@dataclass(frozen=True)
class Noise:
    centre_m: float  # metres, standard deviation per horizontal axis of every box centre
    yaw_deg: float  # degrees, standard deviation of every box's yaw
    size: float  # relative standard deviation of every box's horizontal half-extents

    @staticmethod
    def scaled(centre_m: float) -> "Noise":
        """The oracle's family: yaw and size noise scale with the centre noise (2 cm <-> 3 deg / 5 %)."""
        return Noise(float(centre_m), 150.0 * centre_m, 2.5 * centre_m)

    def is_zero(self) -> bool:
        return self.centre_m <= 0 and self.yaw_deg <= 0 and self.size <= 0

    def to_dict(self) -> dict:
        return asdict(self)


def perturb_scene(scene: Scene, rng: np.random.Generator, noise: Noise) -> tuple[Scene, dict]:
    """(perturbed scene, {object id: (old box, new box)}); zero noise returns the scene unchanged."""
    if noise.is_zero():
        return scene, {}
    moved, objects = {}, []
    for obj in scene.objects:
        d_xy = rng.normal(0.0, noise.centre_m, 2) if noise.centre_m > 0 else np.zeros(2)
        d_yaw = np.deg2rad(rng.normal(0.0, noise.yaw_deg)) if noise.yaw_deg > 0 else 0.0
        scale = np.clip(1.0 + rng.normal(0.0, noise.size, 2), 0.5, 1.5) if noise.size > 0 else np.ones(2)
        old = obj.box
        half = np.array([old.half_extents[0] * scale[0], old.half_extents[1] * scale[1], old.half_extents[2]])
        centre = np.array([old.center[0] + d_xy[0], old.center[1] + d_xy[1], old.center[2]])
        new = Box(centre, half, float(old.yaw + d_yaw))
        moved[obj.id] = (old, new)
        objects.append(replace(obj, box=new))
    return replace(scene, objects=objects), moved


def carry_point(point: np.ndarray, old: Box, new: Box) -> np.ndarray:
    """The world point at the same place of the box's own frame (scaled with the box) after a perturbation."""
    local = arith.matmul(old.rotation().T, np.asarray(point, float) - old.center) / old.half_extents
    return new.center + arith.matmul(new.rotation(), local * new.half_extents)
