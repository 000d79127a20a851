"""The settings of ``depth_geometry``, chosen on the validation split (docs/models.md, "depth_geometry").

    python experiments/depth_geometry_val.py --data data/forscene-procedural [--variants default,...] \
        [--features-cache FILE.npz]

Computes ``baselines.depth_geometry`` features of the training and validation pushes once (or reads them from
``--features-cache``, written on first use: keyed by the dataset checksum), fits the model under each variant
(``model_kwargs``, or a subset of the features) on the training split and prints its exact accuracy on the
validation split, beside ``force_lookup`` and the paired difference to it (bootstrap over the validation pushes,
95 % interval). The test split is never read.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from baselines.depth_geometry import CELLS, DROPS, FEATURES, DepthGeometry, features_of
from baselines.rules import ForceLookup
from benchmark.data.format import LABEL_COLUMNS, load_manifest, load_pushes
from benchmark.eval.significance import paired_bootstrap
from benchmark.labels.directions import terminate

FORCE = ("azimuth_sin", "azimuth_cos", "azimuth_residual_deg", "impulse")
DERIVED = tuple(f for f in FEATURES if f not in CELLS and f not in DROPS)
VARIANTS = {  # (model_kwargs, features kept: None = all); "default" is the registered setting (no cells, no drops)
    "default": ({}, DERIVED),
    "drops": ({}, tuple(f for f in FEATURES if f not in CELLS)),
    "cells": ({}, None),
    "force_and_view": ({}, FORCE + ("impact_depth", "box_w_m", "box_h_m", "box_aspect", "impact_box_u",
                                    "impact_box_v")),
    "force_only": ({}, FORCE),
    "world_frame": ({"frame": "world"}, DERIVED),
    "iterations_60": ({"max_iter": 60}, DERIVED),
    "leaves_63": ({"max_leaf_nodes": 63}, DERIVED),
    "per_step": ({"decode": "per_step"}, DERIVED),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--features-cache", help="an .npz to keep the features in between invocations")
    args = p.parse_args(argv)

    table = load_pushes(args.data)
    checksum = load_manifest(args.data)["checksum"]
    train = table[table["split"] == "train"].reset_index(drop=True)
    val = table[table["split"] == "val"].reset_index(drop=True)
    truth = terminate(val[LABEL_COLUMNS].to_numpy(np.int64))
    cached = args.features_cache and Path(args.features_cache).exists()
    if cached:
        z = np.load(args.features_cache, allow_pickle=False)
        cached = str(z["checksum"]) == checksum and list(z["features"]) == list(FEATURES)
    if cached:
        x_train, x_val = z["train"], z["val"]
        print(f"features from {args.features_cache}")
    else:
        t0 = time.perf_counter()
        x_train, x_val = features_of(train, args.data), features_of(val, args.data)
        print(f"features of {len(train)} train + {len(val)} val pushes: {time.perf_counter() - t0:.1f} s", flush=True)
        if args.features_cache:
            np.savez(args.features_cache, train=x_train, val=x_val, checksum=checksum, features=np.array(FEATURES))
    lookup = ForceLookup(seed=args.seed).fit(train).predict(val)
    lookup_hit = (lookup == truth).all(1)
    print(f"force_lookup: val exact {100 * lookup_hit.mean():.2f}")
    for name in args.variants.split(","):
        kwargs, keep = VARIANTS[name]
        cols = [FEATURES.index(f) for f in (keep or FEATURES)]
        rule = DepthGeometry(seed=args.seed, data_dir=args.data, cells=True, **kwargs)  # columns chosen here
        t0 = time.perf_counter()
        rule.fit_arrays(x_train[:, cols], train[LABEL_COLUMNS].to_numpy(np.int64), train["azimuth_deg"].to_numpy(float))
        fit_s = time.perf_counter() - t0
        hit = (rule.predict_arrays(x_val[:, cols], val["azimuth_deg"].to_numpy(float)) == truth).all(1)
        d = paired_bootstrap(lookup_hit.astype(float), hit.astype(float), np.random.default_rng(0))
        print(f"{name}: val exact {100 * hit.mean():.2f}, vs force_lookup {100 * d['delta']:+.2f} "
              f"[{100 * d['low']:+.2f}, {100 * d['high']:+.2f}] p={d['p']:.4f}, fit {fit_s:.1f} s, iterations {rule.n_iter}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
