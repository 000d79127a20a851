"""The zoo beside its floors and ceiling, from MLflow: mean +- std over seeds, one dataset at a time.

    python leaderboards/zoo_table.py                       # print the table of the runs already in the store
    python leaderboards/zoo_table.py --run                 # first run every missing (model, seed), then print
    python leaderboards/zoo_table.py --run --models alexnet,force_direction --seeds 0,1,2 --out table.md

Runs are found by their tags (model, profile, seed, dataset checksum) among FINISHED runs of the store; a
(model, seed) already finished is not run again. Numbers never mix datasets: only runs of the dataset given by
``--data`` (its checksum) are read. The physics oracle runs at its default noise (2 cm / 3 deg / 5 %).
"""

from __future__ import annotations

import argparse
import sys

NETWORKS = ("resnet_depth", "resnet", "alexnet_depth", "alexnet")
RULES = ("chance", "most_frequent", "force_direction", "force_lookup", "physics_oracle")
COLUMNS = ("exact", "exact_moving", "edit_1", "knear_1")


def finished_runs(uri: str, checksum: str, profile: str) -> dict[tuple[str, str], dict]:
    """{(model, seed): test metrics} of the newest FINISHED run per (model, seed) on the dataset."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("forscene-bench")
    if exp is None:
        return {}
    runs = client.search_runs([exp.experiment_id], order_by=["attributes.start_time DESC"], max_results=5000,
                              filter_string=f"tags.`dataset.checksum` = '{checksum}' and attributes.status = 'FINISHED'"
                                            f" and tags.`forscene.profile` = '{profile}'")
    out: dict[tuple[str, str], dict] = {}
    for r in runs:
        key = (r.data.tags.get("forscene.model", ""), r.data.tags.get("seed", ""))
        out.setdefault(key, {k[len("test/"):]: v for k, v in r.data.metrics.items() if k.startswith("test/")})
    return out


def table(results: dict, models, seeds):
    """A pandas DataFrame: per model, mean +- std (%) over the seeds found, and n."""
    import numpy as np
    import pandas as pd

    rows = []
    for model in models:
        found = [results[(model, str(s))] for s in seeds if (model, str(s)) in results]
        row = {"model": model, "n": len(found)}
        for c in COLUMNS:
            vals = np.array([100.0 * m[c] for m in found if c in m])
            row[c] = f"{vals.mean():.1f} ± {vals.std(ddof=1) if len(vals) > 1 else 0.0:.1f}" if len(vals) else "-"
        rows.append(row)
    return pd.DataFrame(rows).set_index("model")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", default=",".join(NETWORKS + RULES))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--data", default="data/forscene-procedural")
    p.add_argument("--profile", default="quick")
    p.add_argument("--tracking-uri", default=None)
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--run", action="store_true", help="run the missing (model, seed) pairs first")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="overrides for the runs")
    p.add_argument("--out", default=None, help="also write the table as Markdown here")
    args = p.parse_args(argv)

    from benchmark.data.format import load_manifest
    from benchmark.tracking import resolve_tracking_uri
    from benchmark.train.config import resolve_config
    from benchmark.train.run import run_experiment

    models = [m for m in args.models.split(",") if m]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    uri = resolve_tracking_uri(args.tracking_uri, args.runs_dir)
    checksum = load_manifest(args.data)["checksum"]
    if args.run:
        done = finished_runs(uri, checksum, args.profile)
        for model in models:
            for seed in seeds:
                if (model, str(seed)) in done:
                    continue
                print(f"[zoo_table] running {model} seed {seed}", file=sys.stderr, flush=True)
                config = resolve_config(model, args.profile, {"seed": seed, "data": args.data}, args.set)
                run_experiment(config, tracking_uri=uri, runs_dir=args.runs_dir, progress=False)
    df = table(finished_runs(uri, checksum, args.profile), models, seeds)
    print(f"dataset {args.data} (checksum {checksum[:12]}), profile {args.profile}, test %, mean ± std over seeds")
    print(df.to_string())
    if args.out:
        from benchmark.files.atomic import write_text

        cols = ["model", *df.columns]
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join([str(i), *(str(v) for v in row)]) + " |" for i, row in df.iterrows()]
        write_text(args.out, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
