"""Probe: what ``eval_mirror`` would have given finished runs, from their own best checkpoints.

For each MLflow run id given, the run's ``checkpoints/best.ckpt`` predicts its test split twice: as the run
tested it (the paper's per-step argmax) and with the mirror average of ``eval_mirror`` (the push and its mirror
image, ``benchmark.inputs.batch.mirrored_model_inputs``, decoded by ``benchmark.train.recipe.predict_labels``).
The first column must equal the run's logged ``test/exact`` (checked: a mismatch is printed); the second is
what the same weights score with the mirror average. The checkpoint stays the one the run selected on plain
validation, so this is not a run made with ``eval_mirror`` (that also selects on mirrored validation).

    .venv/bin/python experiments/test_probes/mirror_probe.py RUN_ID [RUN_ID ...] [--tracking-uri URI] [--runs-dir runs]

Prints one line per run (model, seed, force warm-up steps, the two test exact figures) and the mean change.
"""

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from benchmark.eval.metrics import evaluate
from benchmark.inputs.batch import make_model_inputs, mirrored_model_inputs
from benchmark.inputs.datamodule import ForSceneDataModule
from benchmark.train.recipe import load_checkpoint, needs_depth, predict_labels


def test_exact(run_dir: Path, checkpoint: str = "best.ckpt") -> tuple[float, float]:
    """(plain, mirror-averaged) test exact, %, of a run's checkpoint (``checkpoints/<checkpoint>``, by default the
    one the run tested) on its dataset's test split."""
    model, config = load_checkpoint(run_dir / "checkpoints" / checkpoint)
    dm = ForSceneDataModule(config.data or "data/forscene-procedural",
                            replace(config.input, depth=needs_depth(config.model)))
    dm.setup("fit")
    split, depth, sigma = dm.splits["test"], dm.config.depth, config.force_sigma_min_px
    plain, mirrored = [], []
    with torch.no_grad():
        for start in range(0, len(split), 256):
            raw = split.__getitems__(list(range(start, min(len(split), start + 256))))
            logits = model(make_model_inputs(raw, depth, sigma))
            plain.append(predict_labels(logits))
            mirrored.append(predict_labels(logits, model(mirrored_model_inputs(raw, depth, sigma))))
    labels = split.labels
    return tuple(100.0 * float(evaluate(labels, torch.cat(p).numpy())["exact"]) for p in (plain, mirrored))


def probe_runs(description: str, compare) -> None:
    """The command line both probes share: ``RUN_ID ... [--tracking-uri URI] [--runs-dir runs]``. For each run,
    ``compare(client, run, run_dir)`` gives (the figure the run logged as ``test/exact``, recomputed; the probe's figure;
    the text between them); one line per run (a recomputed figure unequal to the logged one is flagged), then the
    mean change."""
    from mlflow.tracking import MlflowClient

    ap = argparse.ArgumentParser(description=description)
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
        before, after, text = compare(client, run, Path(args.runs_dir) / run_id)
        check = "" if logged is not None and abs(100 * logged - before) < 1e-6 else f"  (logged {logged}: MISMATCH)"
        gains.append(after - before)
        print(f"{run_id}  {p.get('model'):14s} seed {p.get('seed')}  {text} ({after - before:+.2f}){check}", flush=True)
    g = np.array(gains)
    print(f"{len(g)} runs: mean change {g.mean():+.2f}, {int((g > 0).sum())} up, {int((g < 0).sum())} down, "
          f"range {g.min():+.2f} .. {g.max():+.2f}")


def _mirror_change(client, run, run_dir: Path) -> tuple[float, float, str]:
    plain, mirror = test_exact(run_dir)
    warm_up = run.data.params.get("force_warmup_steps", "0")
    return plain, mirror, f"warm-up {warm_up:>4s}  test exact {plain:5.2f} -> mirror {mirror:5.2f}"


if __name__ == "__main__":
    probe_runs(__doc__.splitlines()[0], _mirror_change)
