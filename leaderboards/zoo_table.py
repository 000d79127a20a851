"""The zoo table of one dataset, printed: a short form of ``forscene-bench sweep`` + ``forscene-bench leaderboard``.

    python leaderboards/zoo_table.py                       # the table of the runs already in the store
    python leaderboards/zoo_table.py --run                 # first sweep every missing (model, seed), then print
    python leaderboards/zoo_table.py --run --models alexnet,force_direction --seeds 0,1,2 --out table.md

``--run`` is a grid sweep (``benchmark.sweep``: a (model, seed) already finished with the same config on the
same dataset is skipped, an unfinished one resumed); the table is the leaderboard's zoo table
(``benchmark.leaderboard``: mean ± std over seeds, paired bootstrap against the best row) restricted to the
dataset given by ``--data`` (its dataset ID) and the models asked for. The full leaderboard (every dataset,
held-out tables, plots, HTML) is ``forscene-bench leaderboard``.
"""

from __future__ import annotations

import argparse
import sys

NETWORKS = ("resnet_depth", "resnet", "alexnet_depth", "alexnet")
RULES = ("chance", "most_frequent", "force_direction", "force_lookup", "physics_oracle")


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
    p.add_argument("--floor", default="force_direction",
                   help="rule whose mean test exact each network must beat by more than its seed spread ('' : no check)")
    args = p.parse_args(argv)

    from benchmark.data.format import dataset_key, load_manifest
    from benchmark.leaderboard import (build, collect, floor_margins, floor_margins_display, load_reference,
                                       markdown_table, zoo_display)
    from benchmark.sweep import grid_configs, run_sweep
    from benchmark.tracking import resolve_tracking_uri

    models = [m for m in args.models.split(",") if m]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    uri = resolve_tracking_uri(args.tracking_uri, args.runs_dir)
    checksum = dataset_key(load_manifest(args.data))
    if args.run:
        configs = grid_configs(models, seeds, profile=args.profile, data=args.data, sets=args.set)
        run_sweep("grid", configs, {"models": models, "seeds": seeds, "profile": args.profile, "sets": list(args.set)},
                  tracking_uri=uri, runs_dir=args.runs_dir)
    records = [r for r in collect(uri) if r.dataset_id == checksum and r.model in models and r.seed in map(str, seeds)]
    groups = build(records, load_reference())
    print(f"dataset {args.data} (dataset ID {checksum[:12]}), test %, mean ± std over seeds {args.seeds}")
    text = markdown_table(zoo_display(groups[0].zoo)) if groups else "no finished runs of these models on this dataset"
    if args.floor and groups:
        margins = floor_margins(records, args.floor)
        if len(margins):
            text += (f"\n\nEach network against `{args.floor}` (mean test exact over its runs): does it beat it by "
                     f"more than its seed spread (std)?\n\n" + markdown_table(floor_margins_display(margins)))
    print(text)
    if args.out:
        from benchmark.files.atomic import write_text

        write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
