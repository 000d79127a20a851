"""How many re-simulations K an outcome distribution needs: the plug-in ``ceiling_exact`` against K.

    .venv/bin/python experiments/outcome_samples.py [--scenes 12] [--k-max 32] [--seed 0]

For the first ``--scenes`` val / test scenes of the procedural source (seed ``--seed``), every push is
re-simulated ``--k-max`` times under the build's perception-limit noise, one draw at a time, exactly as the
builder draws them (``benchmark.data.build.outcome_distribution``: the draws of K are the first K of K-max).
For K = 4, 8, ..., K-max it prints ``ceiling_exact`` (mean over pushes of the largest share) averaged over the
disjoint groups of K draws, and the change when K doubles. The mean largest share of K draws is biased upward
(the largest of noisy shares); the bias shrinks as K grows, and the build's K is the smallest whose doubling
moves the ceiling by at most ``--tolerance`` points.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark.data.build import BuildConfig, OutcomeConfig, outcome_distribution, scene_rng, simulate_scene  # noqa: E402
from benchmark.sources import ProceduralSource  # noqa: E402


def draws(n_scenes: int, k_max: int, seed: int) -> np.ndarray:
    """(k_max, pushes) codes of the sampled label sequences, scene after scene."""
    config = BuildConfig(seed=seed)
    one = replace(config, outcomes=replace(config.outcomes, samples=1))
    no_outcomes = replace(config, outcomes=OutcomeConfig(samples=0))
    source = ProceduralSource(scenes=10 * n_scenes)
    ids = [s for s in source.scene_ids() if source.split_of(s, seed) in config.outcomes.splits][:n_scenes]
    columns = []
    for sid in ids:
        load_rng, force_rng, outcome_rng = scene_rng(seed, sid).spawn(3)  # as benchmark.data.build.build_shard
        images = source.load(sid, load_rng)
        rows, _, _, _ = simulate_scene(images, force_rng, no_outcomes, "train")
        pushes = [(r["object_id"], np.array([r["impact_x"], r["impact_y"], r["impact_z"]]),
                   np.array([r["force_x"], r["force_y"], r["force_z"]])) for r in rows]
        codes = np.zeros((k_max, len(pushes)), np.int64)
        for k in range(k_max):  # successive single draws: the same draws as one call with samples=k_max
            for i, dist in enumerate(outcome_distribution(images.scene, pushes, outcome_rng, one)):
                (seq,) = dist
                codes[k, i] = int(np.dot(seq, 18 ** np.arange(5, -1, -1)))
        columns.append(codes)
        print(f"{sid}: {len(pushes)} pushes", file=sys.stderr, flush=True)
    return np.concatenate(columns, axis=1)


def ceiling(codes: np.ndarray) -> float:
    """Mean over pushes (columns) of the largest share among the rows (draws)."""
    return float(np.mean([np.unique(c, return_counts=True)[1].max() / len(c) for c in codes.T]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--k-max", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tolerance", type=float, default=0.5, help="points")
    args = ap.parse_args(argv)
    codes = draws(args.scenes, args.k_max, args.seed)
    print(f"{codes.shape[1]} pushes, {args.k_max} draws each")
    k, previous = 4, None
    while k <= args.k_max:
        groups = [ceiling(codes[j * k:(j + 1) * k]) for j in range(args.k_max // k)]
        value = 100 * float(np.mean(groups))
        change = "" if previous is None else f"  doubling from {k // 2}: {value - previous:+.2f} points"
        print(f"K = {k:3d}: ceiling_exact {value:.2f} (mean of {len(groups)} disjoint groups){change}")
        previous, k = value, 2 * k
    return 0


if __name__ == "__main__":
    sys.exit(main())
