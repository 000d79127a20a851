"""Probe: what model selection on validation bought finished runs: their best checkpoint against their last weights.

For each MLflow run id given (a run made with ``model_selection: true``), the run's ``checkpoints/best.ckpt``
(the step of best validation exact) and ``checkpoints/last.ckpt`` (the weights after the last step, written by
the periodic checkpoint at ``max_steps``) predict the run's test split, each decoded as the run decoded
(greedy, with the mirror average where the run had ``eval_mirror``). The best column must equal the run's logged
``test/exact`` (checked: a mismatch is printed); the last column is what a run with ``model_selection: false``
and otherwise the same config tests, since validation draws no random numbers and so leaves the training
unchanged step for step.

    .venv/bin/python leaderboards/probes/selection_probe.py RUN_ID [RUN_ID ...] [--tracking-uri URI] [--runs-dir runs]

Prints one line per run (model, seed, selected step, the two test exact figures) and the mean change.
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from mirror_probe import test_exact  # the same directory: one test-split pass for both probes


def main() -> None:
    from mlflow.tracking import MlflowClient

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_ids", nargs="+")
    ap.add_argument("--tracking-uri", default="sqlite:///runs/mlflow.db")
    ap.add_argument("--runs-dir", default="runs")
    args = ap.parse_args()
    torch.set_num_threads(1)
    client = MlflowClient(tracking_uri=args.tracking_uri)
    gains = []
    for run_id in args.run_ids:
        run = client.get_run(run_id)
        p, logged = run.data.params, run.data.metrics.get("test/exact")
        if p.get("model_selection", "True") != "True":
            raise SystemExit(f"{run_id}: model_selection={p.get('model_selection')}: its best.ckpt is its last weights")
        col = 1 if p.get("eval_mirror") == "True" else 0  # the run's own decoding
        best = test_exact(Path(args.runs_dir) / run_id, "best.ckpt")[col]
        last = test_exact(Path(args.runs_dir) / run_id, "last.ckpt")[col]
        history = client.get_metric_history(run_id, "val/exact")
        step = max(history, key=lambda m: (m.value, -m.step)).step if history else None  # the first best, as Lightning keeps
        check = "" if logged is not None and abs(100 * logged - best) < 1e-6 else f"  (logged {logged}: MISMATCH)"
        gains.append(last - best)
        print(f"{run_id}  {p.get('model'):14s} seed {p.get('seed')}  mirror {p.get('eval_mirror', 'False'):5s}"
              f"  best (step {step}) {best:5.2f}  last (step {p.get('max_steps')}) {last:5.2f} ({last - best:+.2f}){check}",
              flush=True)
    g = np.array(gains)
    print(f"{len(g)} runs: mean change {g.mean():+.2f}, {int((g > 0).sum())} up, {int((g < 0).sum())} down, "
          f"range {g.min():+.2f} .. {g.max():+.2f}")


if __name__ == "__main__":
    main()
