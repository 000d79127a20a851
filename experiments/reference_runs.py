"""The runs behind the reference table, in the order they are made: skips a run the store already has finished.

    python experiments/reference_runs.py --data data/forscene-procedural --runs-dir runs-reference [--only NAME ...] \
        [--seeds 0,1,2]
    forscene-bench leaderboard --tracking-uri sqlite:///runs-reference/mlflow.db --data data/forscene-procedural \
        --export-records leaderboards/results      # then commit the records

Each entry is ``forscene-bench run --model M --seed S [--set k=v ...]`` at the quick profile on the standard
dataset (``--data``), one after another (each uses every core). The list is the reference table's
(issue 25): the four CNN-RNNs, the regressions and the models beyond the paper at seeds 0-2, then the
nearest neighbours (which read a same-seed CNN-RNN's features), then the validation-only protocol probes
(``--set force_warmup_steps=0``: docs/protocol.md), seeds first so that a partial pass still gives one row of
each. Rules and the oracle take seconds: ``forscene-bench run --model force_lookup`` etc.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

NETWORKS = ("alexnet_depth", "resnet_depth", "alexnet", "resnet", "cropforce_depth", "cropforce",
            "regression_alexnet", "regression_resnet")
NEIGHBOURS = ("nearest_neighbour_alexnet", "nearest_neighbour_resnet")  # read the same seed's alexnet / resnet
NEIGHBOUR_SOURCE = {"nearest_neighbour_alexnet": "alexnet", "nearest_neighbour_resnet": "resnet"}
PROBES = [("alexnet_depth", 0, ("force_warmup_steps=0",)), ("resnet_depth", 0, ("force_warmup_steps=0",))]


def plan() -> list[tuple[str, int, tuple[str, ...]]]:
    """(model, seed, --set values) in run order: seed 0 of every network and the protocol probes, then seeds 1, 2
    (each seed's nearest neighbours after the CNN-RNNs whose features they read)."""
    out = [(m, 0, ()) for m in NETWORKS[:5]] + PROBES + [(m, 0, ()) for m in NETWORKS[5:] + NEIGHBOURS]
    for seed in (1, 2):
        out += [(m, seed, ()) for m in NETWORKS + NEIGHBOURS]
    return out


def finished(uri: str, model: str, seed: int, sets: tuple[str, ...]) -> bool:
    """Whether the store holds a FINISHED run of ``model`` at ``seed`` with these overrides (by params)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("forscene-bench")
    if exp is None:
        return False
    runs = client.search_runs([exp.experiment_id], filter_string=(
        f"tags.`forscene.model` = '{model}' and tags.seed = '{seed}' and attributes.status = 'FINISHED'"))
    want = dict(s.split("=", 1) for s in sets)
    for r in runs:
        if all(r.data.params.get(k) == v for k, v in want.items()) and (
                want or r.data.params.get("force_warmup_steps") in (None, "600", "0") and not _is_probe(r, model)):
            return True
    return False


def _is_probe(run, model: str) -> bool:
    """A probe run (force_warmup_steps=0 where the profile warms up) does not stand in for the profile's run."""
    return model in {m for m, _, _ in PROBES} and run.data.params.get("force_warmup_steps") == "0"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--runs-dir", default="runs-reference")
    ap.add_argument("--only", nargs="*", help="models to run (default: all of the plan)")
    ap.add_argument("--seeds", type=lambda v: {int(x) for x in v.split(",")}, default=None,
                    help="comma-separated seeds to run (default: all of the plan's); e.g. 2 to add one seed to a fresh "
                         "store whose other seeds are committed records already")
    ap.add_argument("--after", type=int, default=None, help="first wait for this process id to exit")
    args = ap.parse_args()
    while args.after and Path(f"/proc/{args.after}").exists():
        time.sleep(10)
    uri = f"sqlite:///{Path(args.runs_dir).resolve()}/mlflow.db"
    for model, seed, sets in plan():
        if args.only and model not in args.only or args.seeds is not None and seed not in args.seeds:
            continue
        if Path(args.runs_dir, "mlflow.db").exists() and finished(uri, model, seed, sets):
            print(f"[reference_runs] {model} seed {seed} {' '.join(sets)}: finished already", flush=True)
            continue
        source = NEIGHBOUR_SOURCE.get(model)
        if source and not (Path(args.runs_dir, "mlflow.db").exists() and finished(uri, source, seed, ())):
            # the rule refuses a store without a same-seed network (baselines.nearest_neighbour): say so, go on
            print(f"[reference_runs] {model} seed {seed}: skipped, no finished {source} seed {seed} to read", flush=True)
            continue
        # the command beside this interpreter: a venv's python runs the venv's forscene-bench without activating it
        cmd = [str(Path(sys.executable).with_name("forscene-bench")), "run", "--model", model, "--seed", str(seed),
               "--data", args.data, "--runs-dir", args.runs_dir, "--quiet", *[x for s in sets for x in ("--set", s)]]
        print(f"[reference_runs] {time.strftime('%H:%M:%S')} {' '.join(cmd)}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call(cmd)
        print(f"[reference_runs] exit {rc} after {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
