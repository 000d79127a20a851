"""The protocol's three choices, decided on the validation split of finished runs (docs/protocol.md).

    python experiments/protocol_on_val.py --tracking-uri sqlite:///runs-reference/mlflow.db [--out table.md]

Reads every FINISHED network run of the store that kept its validations (``validation/step*.npz``, written by
runs that validate on a fixed schedule: ``val_every_n_steps``) and never opens a test file. Per run, on its
validation pushes:

* **mirror average or not**: exact of the last validation with the mirror average (``pred``) and without
  (``pred_no_tta``), the same weights;
* **last weights or the best validation's**: "select" picks the validation step of highest exact on one half
  of the validation pushes and scores it on the other half (both ways round, averaged), against the last step
  scored on the same halves: what selection would buy on pushes it did not choose on (the halves are a fixed
  split by push order parity);
* **the force warm-up**: pairs of runs of the same model and seed that differ only in ``force_warmup_steps``,
  exact of their last validations.

Each comparison is pooled over runs and tested with a paired bootstrap over (run, push) pairs
(``benchmark.eval.significance.paired_bootstrap``, 10,000 resamples, seed 0).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from benchmark.eval.significance import paired_bootstrap
from benchmark.train.protocol import load_validations

WARMUP_PROBED = ("alexnet_depth", "resnet_depth")  # experiments/reference_runs.py PROBES: the same seed without warm-up


def exact(pred: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(N,) 1.0 where the whole sequence matches."""
    return (pred == labels).all(axis=1).astype(float)


def selection_gain(history: dict[int, dict]) -> tuple[np.ndarray, np.ndarray]:
    """(per-push exact of the split-half selected step, of the last step), over all validation pushes: each half
    scored with the step chosen on the other half."""
    steps = sorted(history)
    labels = history[steps[-1]]["labels"]
    halves = [np.arange(len(labels)) % 2 == h for h in (0, 1)]
    chosen, last = np.empty(len(labels)), np.empty(len(labels))
    for h in (0, 1):
        pick, score = halves[1 - h], halves[h]
        best = max(steps, key=lambda s: (exact(history[s]["pred"][pick], labels[pick]).mean(), s))
        chosen[score] = exact(history[best]["pred"][score], labels[score])
        last[score] = exact(history[steps[-1]]["pred"][score], labels[score])
    return chosen, last


def runs_with_validations(uri: str):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("forscene-bench")
    if exp is None:
        return []
    out = []
    for r in client.search_runs([exp.experiment_id], filter_string="attributes.status = 'FINISHED'", max_results=5000):
        folder = r.data.tags.get("forscene.run_dir")
        if not folder:
            continue
        history = load_validations(Path(folder) / "validation")
        if history:
            out.append((r, history))
    return out


def compare(name: str, a: list[np.ndarray], b: list[np.ndarray], runs: int) -> dict:
    a_all, b_all = np.concatenate(a), np.concatenate(b)
    t = paired_bootstrap(a_all, b_all, np.random.default_rng(0))
    return {"choice": name, "runs": runs, "pushes": len(a_all), "a": 100 * a_all.mean(), "b": 100 * b_all.mean(),
            "delta": 100 * t["delta"], "low": 100 * t["low"], "high": 100 * t["high"], "p": t["p"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracking-uri", required=True)
    ap.add_argument("--out", default=None, help="also write the tables as Markdown here")
    args = ap.parse_args(argv)
    runs = runs_with_validations(args.tracking_uri)
    if not runs:
        print(f"no finished run with validation/ predictions in {args.tracking_uri}", file=sys.stderr)
        return 2
    lines = ["| run | model | seed | warm-up | val exact, last, no mirror | with mirror | best-step (split-half) | "
             "last (same halves) | steps |", "|---|---|---|---|---|---|---|---|---|"]
    mirror_a, mirror_b, sel_a, sel_b, n_mirror = [], [], [], [], 0
    by_pair: dict[tuple, dict] = {}
    for r, history in sorted(runs, key=lambda x: (x[0].data.tags.get("forscene.model"), x[0].data.tags.get("seed"))):
        model, seed = r.data.tags.get("forscene.model"), r.data.tags.get("seed")
        warm = r.data.params.get("force_warmup_steps", "0")
        last = history[max(history)]
        plain, mirrored = exact(last["pred_no_tta"], last["labels"]), exact(last["pred"], last["labels"])
        if r.data.params.get("eval_mirror") == "True":
            mirror_a.append(plain)
            mirror_b.append(mirrored)
            n_mirror += 1
        chosen, at_last = selection_gain(history)
        if not (model in WARMUP_PROBED and warm == "0"):  # the profile's runs decide selection, not the probes
            sel_a.append(at_last)
            sel_b.append(chosen)
        by_pair.setdefault((model, seed), {})[warm] = mirrored
        lines.append(f"| {r.info.run_id[:8]} | {model} | {seed} | {warm} | {100 * plain.mean():.2f} | "
                     f"{100 * mirrored.mean():.2f} | {100 * chosen.mean():.2f} | {100 * at_last.mean():.2f} | "
                     f"{', '.join(map(str, sorted(history)))} |")
    rows = []
    if mirror_a:
        rows.append(compare("mirror average (b) vs none (a), last weights", mirror_a, mirror_b, n_mirror))
    if sel_a:
        rows.append(compare("best validation step, split-half (b) vs last (a)", sel_a, sel_b, len(sel_a)))
    warm_a = [p["0"] for p in by_pair.values() if "0" in p and len(p) > 1]
    warm_b = [next(v for k, v in p.items() if k != "0") for p in by_pair.values() if "0" in p and len(p) > 1]
    if warm_a:
        rows.append(compare("force warm-up (b) vs none (a)", warm_a, warm_b, len(warm_a)))
    summary = ["| choice | runs | val pushes (pooled) | a: val exact % | b: val exact % | b - a, points [95%] | p |",
               "|---|---|---|---|---|---|---|"]
    summary += [f"| {x['choice']} | {x['runs']} | {x['pushes']:,} | {x['a']:.2f} | {x['b']:.2f} | "
                f"{x['delta']:+.2f} [{x['low']:+.2f}, {x['high']:+.2f}] | {x['p']:.4f} |" for x in rows]
    text = "\n".join(summary + [""] + lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
