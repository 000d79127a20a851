"""``depth_geometry`` run time: its features and its fit against ``scene_features`` (the ceiling with the same
learner) on the same pushes, and the full run it extrapolates to.

    .venv/bin/python speed/bench_depth_geometry.py --data data/forscene-procedural [--scenes 40] [--out bench_out]

Takes the pushes of the first ``--scenes`` training scenes and of as many test scenes, computes both models'
features of them (``baselines.depth_geometry.features_of`` back-projects each image's depth;
``baselines.scene_features.features_of`` reads the ground-truth boxes) and fits both on the training part,
timing each step in the same process, one after the other. Prints seconds per push of each feature step and the
fits, the ratios depth_geometry / scene_features, and the standard dataset's run time they extrapolate to (the
features of every train and test push, a fit on all training pushes scaled linearly with their count: an
upper bound, histogram boosting is sub-linear in the rows). Target (the zoo's): a run within 15 minutes on 2
cores. Writes ``bench_depth_geometry.json`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from baselines import depth_geometry, scene_features
from benchmark.data.format import LABEL_COLUMNS, load_pushes

TARGET_S = 15 * 60


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="dataset folder (the standard one for the extrapolation)")
    p.add_argument("--scenes", type=int, default=40, help="training scenes, and as many test scenes (default 40)")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    table = load_pushes(args.data)
    parts = {}
    for split in ("train", "test"):
        rows = table[table["split"] == split]
        keep = sorted(rows["scene_id"].unique())[:args.scenes]
        parts[split] = rows[rows["scene_id"].isin(keep)].reset_index(drop=True)
    n_train, n_test = len(parts["train"]), len(parts["test"])
    report = {"scenes": args.scenes, "pushes_train": n_train, "pushes_test": n_test}
    for name, module, cls in (("scene_features", scene_features, scene_features.SceneFeatures),
                              ("depth_geometry", depth_geometry, depth_geometry.DepthGeometry)):
        x_train, t_train = _timed(module.features_of, parts["train"], args.data)
        x_test, t_test = _timed(module.features_of, parts["test"], args.data)
        model = cls(seed=0, data_dir=args.data)
        if name == "depth_geometry":
            x_train, x_test = x_train[:, model.columns], x_test[:, model.columns]
        labels = parts["train"][LABEL_COLUMNS].to_numpy(np.int64)
        _, t_fit = _timed(model.fit_arrays, x_train, labels, parts["train"]["azimuth_deg"].to_numpy(float))
        report[name] = {"features_s_per_push": (t_train + t_test) / (n_train + n_test), "fit_s": t_fit,
                        "features": x_train.shape[1]}
        print(f"{name}: {x_train.shape[1]} features, {1000 * report[name]['features_s_per_push']:.2f} ms a push; "
              f"fit on {n_train} pushes {t_fit:.1f} s", flush=True)
    dg, sf = report["depth_geometry"], report["scene_features"]
    report["ratio_features"] = dg["features_s_per_push"] / sf["features_s_per_push"]
    report["ratio_fit"] = dg["fit_s"] / sf["fit_s"]
    full_train = int((table["split"] == "train").sum())
    full_test = int((table["split"] == "test").sum())
    estimate = dg["features_s_per_push"] * (full_train + full_test) + dg["fit_s"] * full_train / n_train
    report.update(estimated_run_s=estimate, target_s=TARGET_S, meets_target=bool(estimate <= TARGET_S))
    print(f"depth_geometry / scene_features: features x{report['ratio_features']:.2f}, fit x{report['ratio_fit']:.2f}; "
          f"a run on {args.data} ({full_train} train + {full_test} test pushes): about {estimate / 60:.1f} min "
          f"(target {TARGET_S / 60:.0f} min: {'met' if report['meets_target'] else 'NOT met'})")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_depth_geometry.json").write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
