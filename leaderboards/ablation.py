"""The ablation of the beyond-the-paper model (``cropforce_depth``), printed beside its floor and ceiling.

    python leaderboards/ablation.py                         # the table of the runs already in the store
    python leaderboards/ablation.py --run                   # first sweep every missing (row, seed), then print
    python leaderboards/ablation.py --run --rows full,no_crop --seeds 0,1,2 --data DIR --out table.md

Each row is ``cropforce_depth`` (or its no-depth twin ``cropforce``) with one switch of
``baselines.feedback_net.FeedbackConfig`` moved (``ROWS``). ``--run`` sweeps the missing (row, seed) pairs with
the sweep's resume rule (``benchmark.sweep``), on ``--data`` under ``--profile``. Printed per row, over the
seeds found: test exact and edit <= 1 (mean ± std, %), the share of the floor-to-ceiling gap it closes,
``(exact - force_direction) / (physics_oracle - force_direction)`` with the oracle at its default noise, and
its difference in exact to the best of the paper's four CNN-RNNs on this dataset (the one with the highest
mean), with the paired bootstrap p-value over the test pushes (each push scored by the share of a method's
seeds that got it right, ``benchmark.eval.significance``). The floors, the oracle and the four CNN-RNNs are
printed as rows too.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

MODEL = "cropforce_depth"
ROWS: dict[str, tuple[str, list[str], str]] = {  # name: (model, --set overrides, what moved)
    "full": (MODEL, [], "as registered: the crop tower, the force numbers, the per-step layer"),
    "whole_image": (MODEL, ["model_kwargs.global_image=true"], "+ a whole-image tower beside the crop"),
    "whole_image_no_crop": (MODEL, ["model_kwargs.global_image=true", "model_kwargs.crop=false"],
                            "a whole-image tower instead of the crop"),
    "no_depth": ("cropforce", [], "- the depth channel (RGB-M only)"),
    "force_image": (MODEL, ["model_kwargs.force_vector=false", "model_kwargs.force_image=true"],
                    "the force as the paper's force image (AlexNet tower), not as numbers"),
    "feedback_decoder": (MODEL, ["model_kwargs.decoder=feedback"], "a GRU fed its previous label (teacher forcing)"),
    "paper_decoder": (MODEL, ["model_kwargs.decoder=paper"], "the paper's ReLU RNN instead of the per-step layer"),
    "aux_velocity": (MODEL, ["model_kwargs.aux_velocity=1.0"], "+ auxiliary velocity regression (weight 1)"),
    "aux_category": (MODEL, ["model_kwargs.aux_category=1.0"], "+ auxiliary category classification (weight 1)"),
    "resnet_towers": (MODEL, ["model_kwargs.tower=resnet18"], "ResNet-18 towers instead of the small ones"),
}
PAPER_FOUR = ("resnet_depth", "resnet", "alexnet_depth", "alexnet")
FLOORS = ("most_frequent", "force_direction", "force_lookup")
ORACLE = "physics_oracle"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated rows of {', '.join(ROWS)}")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--data", default="data/forscene-procedural")
    p.add_argument("--profile", default="quick")
    p.add_argument("--tracking-uri", default=None)
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--run", action="store_true", help="run the missing (row, seed) pairs first")
    p.add_argument("--out", default=None, help="also write the table as Markdown here")
    args = p.parse_args(argv)
    rows = [r for r in args.rows.split(",") if r]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        p.error(f"unknown rows {unknown}; known: {', '.join(ROWS)}")
    seeds = [int(s) for s in args.seeds.split(",") if s]

    import pandas as pd

    from benchmark.data.format import dataset_key, load_manifest
    from benchmark.eval.significance import paired_bootstrap
    from benchmark.leaderboard import (
        collect,
        fmt,
        markdown_table,
        mean_std,
        method_of,
        seed_share_by_push,
    )
    from benchmark.sweep import config_params, grid_configs, run_sweep
    from benchmark.tracking import resolve_tracking_uri

    uri = resolve_tracking_uri(args.tracking_uri, args.runs_dir)
    checksum = dataset_key(load_manifest(args.data))
    configs = {r: grid_configs([ROWS[r][0]], seeds, profile=args.profile, data=args.data, sets=ROWS[r][1])
               for r in rows}
    if args.run:
        for r in rows:
            model, sets, _ = ROWS[r]
            run_sweep("grid", configs[r], {"models": [model], "seeds": seeds, "profile": args.profile,
                                           "sets": list(sets)}, tracking_uri=uri, runs_dir=args.runs_dir)
    records = [x for x in collect(uri) if x.dataset_id == checksum and x.held_out is None and x.seed in map(str, seeds)]

    def runs_of(model: str, label: str | None = None) -> list:
        found = {}
        for x in records:  # newest first: keep each seed's newest run
            if x.model == model and (label is None or x.label == label):
                found.setdefault(x.seed, x)
        return list(found.values())

    def summary(runs) -> dict:
        return {"runs": len(runs), "exact": mean_std([100 * x.metrics["exact"] for x in runs]),
                "edit_1": mean_std([100 * x.metrics["edit_1"] for x in runs]), "score": seed_share_by_push(runs)}

    rule = summary(runs_of("force_direction", "force_direction"))
    oracle = summary(runs_of(ORACLE, ORACLE))
    paper = {m: summary(runs_of(m, f"{m} · {args.profile}")) for m in PAPER_FOUR}
    best_name = max((m for m in paper if paper[m]["runs"]), key=lambda m: paper[m]["exact"][0], default=None)
    best = paper[best_name] if best_name else None

    def line(name: str, what: str, s: dict) -> dict:
        gap = (s["exact"][0] - rule["exact"][0]) / (oracle["exact"][0] - rule["exact"][0]) if s["runs"] else np.nan
        delta, pval = np.nan, np.nan
        if best is not None and s["score"] is not None and best["score"] is not None and s is not best:
            common = s["score"].index.intersection(best["score"].index)
            test = paired_bootstrap(best["score"].loc[common].to_numpy(float), s["score"].loc[common].to_numpy(float),
                                    np.random.default_rng(0))
            delta, pval = 100 * test["delta"], test["p"]
        return {"row": name, "what": what, "runs": s["runs"], "exact": fmt(*s["exact"]), "edit ≤ 1": fmt(*s["edit_1"]),
                "gap closed": "—" if np.isnan(gap) else f"{100 * gap:.0f}%",
                f"Δ exact vs {best_name}": "—" if np.isnan(delta) else f"{delta:+.1f}",
                "p (paired)": "—" if np.isnan(pval) else f"{pval:.4f}"}

    out = []
    for r in rows:
        model, _, what = ROWS[r]
        label = method_of(model, args.profile, config_params(configs[r][0]), "network")[1]
        out.append(line(r, what, summary(runs_of(model, label))))
    for m in PAPER_FOUR:
        out.append(line(m, "the paper's CNN-RNN" + (" (best of the four here)" if m == best_name else ""), paper[m]))
    for m in FLOORS:
        out.append(line(m, "floor (rule)", summary(runs_of(m, m))))
    out.append(line(ORACLE, "ceiling: re-simulation, default noise", oracle))
    table = markdown_table(pd.DataFrame(out))
    print(f"dataset {args.data} (dataset ID {checksum[:12]}), profile {args.profile}, test %, mean ± std over the "
          f"seeds found of {args.seeds}; gap closed = (exact - force_direction) / (physics_oracle - force_direction)")
    print(table)
    if args.out:
        from benchmark.files.atomic import write_text

        write_text(args.out, table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
