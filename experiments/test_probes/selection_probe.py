"""Probe: what model selection on validation bought finished runs: their best checkpoint against their last weights.

For each MLflow run id given (a run made with ``model_selection: true``), the run's ``checkpoints/best.ckpt``
(the step of best validation exact) and ``checkpoints/last.ckpt`` (the weights after the last step, written by
the periodic checkpoint at ``max_steps``) predict the run's test split, each decoded as the run decoded
(greedy, with the mirror average where the run had ``eval_mirror``). The best column must equal the run's logged
``test/exact`` (checked: a mismatch is printed); the last column is what a run with ``model_selection: false``
and otherwise the same config tests, since validation draws no random numbers and so leaves the training
unchanged step for step.

    .venv/bin/python experiments/test_probes/selection_probe.py RUN_ID [RUN_ID ...] [--tracking-uri URI] [--runs-dir runs]

Prints one line per run (model, seed, selected step, the two test exact figures) and the mean change.
"""

from pathlib import Path

from mirror_probe import probe_runs, test_exact  # the same directory: one test-split pass, one command line


def _selection_change(client, run, run_dir: Path) -> tuple[float, float, str]:
    p = run.data.params
    if p.get("model_selection", "True") != "True":
        raise SystemExit(f"{run.info.run_id}: model_selection={p.get('model_selection')}: its best.ckpt is its last weights")
    col = 1 if p.get("eval_mirror") == "True" else 0  # the run's own decoding
    best, last = (test_exact(run_dir, name)[col] for name in ("best.ckpt", "last.ckpt"))
    history = client.get_metric_history(run.info.run_id, "val/exact")
    step = max(history, key=lambda m: (m.value, -m.step)).step if history else None  # the first best, as Lightning keeps
    return best, last, (f"mirror {p.get('eval_mirror', 'False'):5s}  best (step {step}) {best:5.2f}"
                        f"  last (step {p.get('max_steps')}) {last:5.2f}")


if __name__ == "__main__":
    probe_runs(__doc__.splitlines()[0], _selection_change)
