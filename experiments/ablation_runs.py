"""The ablation of the beyond-the-paper model (``cropforce_depth``): runs its rows; the table is the leaderboard's.

    python experiments/ablation_runs.py --data data/forscene-procedural --runs-dir runs [--rows full,no_crop] [--seeds 0,1,2]
    forscene-bench leaderboard --runs-dir runs --data data/forscene-procedural   # "Ablations and probes"

Each row is ``cropforce_depth`` (or its no-depth twin ``cropforce``) with one switch of
``baselines.feedback_net.FeedbackConfig`` moved (``ROWS``). The missing (row, seed) pairs are run as a grid sweep
(``benchmark.sweep``: a pair already finished with the same config on the same dataset is skipped). A row that
departs from the registered setting lands in the leaderboard's variants table with its paired difference to
``cropforce_depth · quick`` (or ``cropforce · quick``); the registered rows stand in the main table.
"""

from __future__ import annotations

import argparse
import sys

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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated rows of {', '.join(ROWS)}")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--data", default="data/forscene-procedural")
    p.add_argument("--profile", default="quick")
    p.add_argument("--tracking-uri", default=None)
    p.add_argument("--runs-dir", default="runs")
    args = p.parse_args(argv)
    rows = [r for r in args.rows.split(",") if r]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        p.error(f"unknown rows {unknown}; known: {', '.join(ROWS)}")
    seeds = [int(s) for s in args.seeds.split(",") if s]

    from benchmark.sweep import grid_configs, run_sweep
    from benchmark.tracking import resolve_tracking_uri

    uri = resolve_tracking_uri(args.tracking_uri, args.runs_dir)
    for r in rows:
        model, sets, what = ROWS[r]
        print(f"[ablation] {r}: {what}", flush=True)
        configs = grid_configs([model], seeds, profile=args.profile, data=args.data, sets=sets)
        run_sweep("grid", configs, {"models": [model], "seeds": seeds, "profile": args.profile, "sets": list(sets)},
                  tracking_uri=uri, runs_dir=args.runs_dir)
    print(f"[ablation] the table: forscene-bench leaderboard --tracking-uri {uri} --data {args.data}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
