"""The settings of the ``scene_features`` ceiling, chosen on the validation split (docs/ceilings.md).

    python experiments/scene_features_val.py --data data/forscene-procedural [--variants default,per_step,...]

Fits ``baselines.scene_features.SceneFeatures`` on the training split under each variant (its ``model_kwargs``)
and scores its exact accuracy on the validation split, beside ``force_lookup`` fitted on the same pushes. The
features are computed once; the test split is never read. Prints one line per variant: validation exact (%),
the fit time and the boosting iterations early stopping kept.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

VARIANTS = {  # model_kwargs of each variant; "default" is the registered setting
    "default": {},
    "world_frame": {"frame": "world"},
    "per_step": {"decode": "per_step"},
    "classes_32": {"classes": 32},
    "mirror": {"mirror": True},
    "no_l2": {"l2_regularization": 0.0},
    "early_stopping": {"early_stopping": True, "max_iter": 100},
    "iterations_60": {"max_iter": 60},
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    from baselines.rules import ForceLookup
    from baselines.scene_features import SceneFeatures, features_of
    from benchmark.data.format import LABEL_COLUMNS, load_pushes
    from benchmark.labels.directions import terminate

    table = load_pushes(args.data)
    train = table[table["split"] == "train"].reset_index(drop=True)
    val = table[table["split"] == "val"].reset_index(drop=True)
    truth = terminate(val[LABEL_COLUMNS].to_numpy(np.int64))
    t0 = time.perf_counter()
    cache: dict = {}
    x_train, x_val = features_of(train, args.data, cache), features_of(val, args.data, cache)
    print(f"features of {len(train)} train + {len(val)} val pushes: {time.perf_counter() - t0:.1f} s")
    lookup = ForceLookup(seed=args.seed).fit(train).predict(val)
    print(f"force_lookup: val exact {100 * (lookup == truth).all(1).mean():.2f}")
    for name in args.variants.split(","):
        rule = SceneFeatures(seed=args.seed, data_dir=args.data, **VARIANTS[name])
        t0 = time.perf_counter()
        rule.fit_arrays(x_train, train[LABEL_COLUMNS].to_numpy(np.int64), train["azimuth_deg"].to_numpy(float))
        fit_s = time.perf_counter() - t0
        pred = rule.predict_arrays(x_val, val["azimuth_deg"].to_numpy(float))
        print(f"{name}: val exact {100 * (pred == truth).all(1).mean():.2f}, fit {fit_s:.1f} s, "
              f"iterations {rule.n_iter}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
