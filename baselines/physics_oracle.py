"""The physics oracle: the ceiling of what the scene's geometry decides, by re-simulating every push.

For each test push the oracle rebuilds its scene from the shard's ``scene.json`` in pybullet with the build's
own physics (``manifest.json``: ``build.physics``, ``build.labels``), perturbs the boxes by a geometric noise,
applies the stored impulse at the stored impact point and labels the motion with the dataset's quantiser.

Noise (one draw per scene and seed, ``SeedSequence([seed, stable_hash(scene_id)])``), for every object, the
rule of :mod:`benchmark.sim.noise` (the one the dataset's outcome distributions use): centre (x, y) N(0,
``noise`` m) per axis (default 2 cm), yaw N(0, ``noise_yaw_deg``) degrees (default 3), horizontal size
x (1 + N(0, ``noise_size``)) (default 5 %); bottoms and heights kept; the impact point moves with its object. Walls, floor and the camera are
not perturbed. With ``noise=0`` (``--set model_kwargs.noise=0``) nothing is perturbed and the oracle must
reproduce every stored label: 100.0 % exact is the standing check that a dataset is reproducible.
``noise_curve`` lists the centre noise levels (m) of the accuracy-against-noise figure (yaw and size noise
scale with it: 2 cm <-> 3 deg / 5 %).
"""

from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmark import arith
from benchmark.data.format import check_simulator
from benchmark.eval.metrics import evaluate
from benchmark.labels.directions import SEQUENCE_LENGTH, label_sequence
from benchmark.registry import register_rule
from benchmark.scenes.model import load_scene
from benchmark.scenes.splits import stable_hash
from benchmark.sim.noise import Noise, carry_point
from benchmark.sim.noise import perturb_scene as _perturb
from benchmark.sim.physics import PhysicsConfig, Simulator

DEFAULT_NOISE_M = 0.02
DEFAULT_NOISE_YAW_DEG = 3.0
DEFAULT_NOISE_SIZE = 0.05
NOISE_CURVE_M = (0.0, 0.01, 0.02, 0.05, 0.10)


def perturb_scene(scene, rng: np.random.Generator, noise: float, yaw_deg: float, size: float):
    """(perturbed scene, {object id: (old box, new box)}): :func:`benchmark.sim.noise.perturb_scene`."""
    return _perturb(scene, rng, Noise(float(noise), float(yaw_deg), float(size)))


def simulate_scene_pushes(job: tuple) -> tuple[list[int], np.ndarray]:
    """One scene: (row indices, (n, 6) labels) of its pushes re-simulated under one noise draw."""
    (scene_json, rows, object_ids, points, impulses, physics, labels_cfg, seed, scene_key, noise, mode) = job
    with arith.arithmetic(mode):  # the dataset's arithmetic (benchmark.arith)
        return _simulate_scene_pushes(scene_json, rows, object_ids, points, impulses, physics, labels_cfg, seed,
                                      scene_key, noise)


def _simulate_scene_pushes(scene_json, rows, object_ids, points, impulses, physics, labels_cfg, seed, scene_key,
                           noise) -> tuple[list[int], np.ndarray]:

    scene = load_scene(scene_json)
    noise_m, yaw_deg, size = noise
    rng = np.random.default_rng(np.random.SeedSequence([seed, stable_hash(scene_key)]))
    scene, moved = perturb_scene(scene, rng, noise_m, yaw_deg, size)
    out = np.empty((len(rows), SEQUENCE_LENGTH), np.int64)
    config = PhysicsConfig(**physics)  # stopped at the last sample tick: the label reads nothing later
    config = replace(config, max_ticks=min(config.max_ticks, max(labels_cfg["sample_ticks"])))
    with Simulator(scene, config) as sim:
        for i, (oid, point, impulse) in enumerate(zip(object_ids, points, impulses)):
            if oid in moved:
                point = carry_point(point, *moved[oid])
            traj = sim.push(int(oid), point, impulse)
            velocities = traj.sampled_velocities(tuple(labels_cfg["sample_ticks"]))
            out[i] = label_sequence(velocities, labels_cfg["stop_speed"])
    return list(rows), out


class PhysicsOracle:
    """Re-simulates each push in its (perturbed) scene; see the module docstring."""

    needs_data_dir = True

    def __init__(self, seed: int = 0, data_dir: str | None = None, noise: float = DEFAULT_NOISE_M,
                 noise_yaw_deg: float | None = None, noise_size: float | None = None, workers: int = 2,
                 noise_curve=NOISE_CURVE_M):
        if data_dir is None:
            raise ValueError("physics_oracle needs the dataset folder (data_dir)")
        self.seed, self.data_dir, self.workers = int(seed), Path(data_dir), int(workers)
        scale = noise / DEFAULT_NOISE_M if DEFAULT_NOISE_M else 0.0
        self.noise = (float(noise),
                      DEFAULT_NOISE_YAW_DEG * scale if noise_yaw_deg is None else float(noise_yaw_deg),
                      DEFAULT_NOISE_SIZE * scale if noise_size is None else float(noise_size))
        self.noise_curve = tuple(float(n) for n in noise_curve)
        manifest = json.loads((self.data_dir / "manifest.json").read_text())
        self.physics, self.labels_cfg = manifest["build"]["physics"], manifest["build"]["labels"]
        self.arithmetic = arith.check_mode(manifest["build"].get("arithmetic", arith.DEFAULT),
                                           f"{self.data_dir / 'manifest.json'}: field 'build.arithmetic'")
        warning = check_simulator(manifest, self.data_dir)  # another pybullet may not reproduce the labels
        if warning:
            print(f"WARNING: {warning}", file=sys.stderr, flush=True)

    def fit(self, train) -> "PhysicsOracle":
        return self  # nothing is learned: the oracle knows the scene

    def predict(self, table, noise: tuple[float, float, float] | None = None) -> np.ndarray:
        noise = self.noise if noise is None else noise
        jobs = []
        for scene_id, group in table.reset_index(drop=True).groupby("scene_id", sort=True):
            jobs.append((str(self.data_dir / "scenes" / scene_id / "scene.json"), group.index.to_numpy(),
                         group["object_id"].to_numpy(np.int64),
                         group[["impact_x", "impact_y", "impact_z"]].to_numpy(np.float64),
                         group[["force_x", "force_y", "force_z"]].to_numpy(np.float64),
                         self.physics, self.labels_cfg, self.seed, str(scene_id), noise, self.arithmetic))
        out = np.empty((len(table), SEQUENCE_LENGTH), np.int64)
        if self.workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(self.workers) as pool:
                results = list(pool.map(simulate_scene_pushes, jobs, chunksize=4))
        else:
            results = [simulate_scene_pushes(job) for job in jobs]
        for rows, labels in results:
            out[rows] = labels
        return out

    def curve(self, table, truth: np.ndarray, known: dict | None = None) -> dict[float, float]:
        """Exact accuracy at each centre noise level of ``noise_curve`` (yaw and size noise scaled with it).

        ``known``: {noise tuple: predictions of ``table``} already made (not simulated again)."""

        out = {}
        for n in self.noise_curve:
            s = n / DEFAULT_NOISE_M
            noise = (n, DEFAULT_NOISE_YAW_DEG * s, DEFAULT_NOISE_SIZE * s)
            preds = (known or {}).get(noise)
            if preds is None:
                preds = self.predict(table, noise)
            out[n] = float(evaluate(truth, preds, n_boot=1)["exact"])
        return out

    def state(self) -> dict:
        return {"seed": self.seed, "noise_m": self.noise[0], "noise_yaw_deg": self.noise[1],
                "noise_size": self.noise[2], "physics": self.physics, "labels": self.labels_cfg}


register_rule("physics_oracle", PhysicsOracle,
              "ceiling: re-simulates each push in its scene with boxes perturbed by 2 cm / 3 deg / 5 % noise",
              reads="scene boxes, force")
