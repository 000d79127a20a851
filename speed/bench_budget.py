"""The quick profile's time budget: one `forscene-bench run` per model, alone, timed as a new user meets it.

Each model runs in a fresh runs folder (a new MLflow store and no cached force warm-up, so the warm-up is
computed and counted), as ``forscene-bench run --model M --seed S --runs-dir TMP --data DIR --quiet``
in a subprocess, one after the other. The dataset is built beforehand and not counted (the issue's budget:
"in at most 10 minutes of training per run on 2 CPU cores, the dataset build not counted").

Reported per run: the process's wall time (start-up, warm-up, training loop, test with the mirror average,
figures, MLflow logging), the warm-up's share, the test exact, and whether the wall time is within
``--budget-s``. Because this machine's speed drifts from day to day (the same loop has run at 50 and at 95
samples/s on different days), a reference throughput is measured in the same run, before and after the runs:
``resnet_depth`` training samples/s at a fixed setting (batch 32, 64 px, fp32, unfused AdamW, synthetic
batches; ``bench_training.model_throughput``). Compare wall times across days only together with it.

    .venv/bin/python speed/bench_budget.py [--models resnet_depth,alexnet_depth] [--seed 0] [--data DIR]
        [--budget-s 600] [--threads 2] [--set KEY=VALUE ...]

The last line printed is a one-line JSON summary. Exit status 0 when every run is within the budget.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "speed") not in sys.path:  # bench_training beside this file (imported lazily: it imports torch)
    sys.path.insert(0, str(ROOT / "speed"))
BUDGET_S = 600.0
REFERENCE = {"model": "resnet_depth", "batch_size": 32, "sets": ("fused_optimizer=false",)}


def reference_rate(threads: int, steps: int = 6) -> float:
    """Training samples/s of the fixed reference workload (module docstring) on ``threads`` threads."""
    import torch
    from bench_training import model_throughput

    torch.set_num_threads(threads)
    row = model_throughput(steps, device="cpu", profile="quick", sets=REFERENCE["sets"], models=[REFERENCE["model"]],
                           batch_size=REFERENCE["batch_size"], autocast_dtype=None, warmup=2)[0]
    return float(row["images_per_s"])


def timed_run(model: str, seed: int, data: Path, threads: int, sets=()) -> dict:
    """Run ``model`` once in a fresh runs folder; its wall time and what its MLflow run recorded."""
    import mlflow

    exe = Path(sys.executable).with_name("forscene-bench")
    with tempfile.TemporaryDirectory(prefix=f"budget-{model}-") as runs:
        cmd = [str(exe) if exe.exists() else "forscene-bench", "run", "--model", model, "--seed", str(seed),
               "--data", str(data), "--runs-dir", runs, "--quiet", "--set", f"threads={threads}",
               *[arg for kv in sets for arg in ("--set", kv)]]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
        client = mlflow.tracking.MlflowClient(f"sqlite:///{runs}/mlflow.db")
        run = client.search_runs([e.experiment_id for e in client.search_experiments()])[0]
    m, p = run.data.metrics, run.data.params
    warm = m.get("warmup/force_warmup_seconds", 0.0)
    return {"model": model, "seed": seed, "batch_size": int(p["batch_size"]), "max_steps": int(p["max_steps"]),
            "fused_optimizer": p.get("fused_optimizer", "False"), "wall_s": round(wall, 1),
            "warmup_s": round(warm, 1), "rest_s": round(wall - warm, 1), "test_exact": round(100 * m["test/exact"], 2),
            "force_direction_exact": round(100 * m["floor/force_direction/exact"], 2), "run_id": run.info.run_id}


def within_budget(rows: list[dict], budget_s: float) -> bool:
    """Whether every run's whole wall time (warm-up included) is at most ``budget_s``."""
    return all(r["wall_s"] <= budget_s for r in rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default="resnet_depth,alexnet_depth")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default="data/forscene-procedural")
    ap.add_argument("--budget-s", type=float, default=BUDGET_S)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run (e.g. batch_size=32, to time a recipe the profile lacks)")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference throughput (tests)")
    args = ap.parse_args(argv)

    data = (ROOT / args.data).resolve() if not Path(args.data).is_absolute() else Path(args.data)
    if not (data / "manifest.json").exists():
        print(f"bench_budget: no dataset at {data} (build it first: forscene-bench data build --out {args.data})",
              file=sys.stderr)
        return 2
    before = float("nan") if args.no_reference else reference_rate(args.threads)
    rows = []
    for model in [m for m in args.models.split(",") if m]:
        rows.append(timed_run(model, args.seed, data, args.threads, args.set))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    after = float("nan") if args.no_reference else reference_rate(args.threads)

    print(f"reference ({REFERENCE['model']}, batch {REFERENCE['batch_size']}, fp32, unfused AdamW, synthetic): "
          f"{before:.1f} samples/s before the runs, {after:.1f} after; {args.threads} threads")
    print(f"{'model':<16}{'batch':>6}{'steps':>7}{'wall s':>9}{'warm-up s':>11}{'rest s':>8}"
          f"{'budget':>8}{'test exact':>12}{'rule':>7}")
    for r in rows:
        ok = "yes" if within_budget([r], args.budget_s) else "NO"
        print(f"{r['model']:<16}{r['batch_size']:>6}{r['max_steps']:>7}{r['wall_s']:>9.0f}{r['warmup_s']:>11.0f}"
              f"{r['rest_s']:>8.0f}{ok:>8}{r['test_exact']:>12.2f}{r['force_direction_exact']:>7.2f}")
    summary = {"budget_s": args.budget_s, "threads": args.threads, "reference_samples_per_s": [before, after],
               "runs": rows, "within_budget": within_budget(rows, args.budget_s)}
    print(json.dumps(summary))
    return 0 if summary["within_budget"] else 1


if __name__ == "__main__":
    sys.exit(main())
