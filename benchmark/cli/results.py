"""Sub-commands ``sweep``, ``leaderboard`` and ``submit`` (wired by ``benchmark.cli.app``): the results pipeline,
sweeps -> MLflow -> leaderboard tables and plots.

    forscene-bench sweep --models A,B --seeds 0,1,2 [--set KEY=V ...]          # a grid (also: sweep grid ...)
    forscene-bench sweep held-out --model NAME [--categories chair,table] [--seeds 0,1,2]
    forscene-bench leaderboard [--out DIR] [--check EXPECTED.csv]
    forscene-bench submit --data DIR --predictions FILE --name NAME [--meta meta.yaml]

Import-light: MLflow, torch and matplotlib are imported inside the commands.
"""

from __future__ import annotations

import argparse

from benchmark.cli.args import add_quiet
from benchmark.errors import UserError
from benchmark.files.atomic import check_output_folder
from benchmark.liveness import reap_dead_runs
from benchmark.registry import model_entry

EXIT_FAILED = 1  # a sweep run failed, or --check found a regression


def _common(p, models: bool, inherit: bool = False) -> None:
    """The sweep options. ``inherit``: a sub-command's copy (``sweep grid`` / ``sweep held-out``), whose defaults
    are left out so that an option given before the sub-command (``sweep --data D held-out ...``) is kept."""
    def d(value):
        return argparse.SUPPRESS if inherit else value

    if models:
        p.add_argument("--models", default=d(None), help="comma-separated registered models, e.g. force_direction,alexnet")
    p.add_argument("--seeds", default=d("0,1,2"), help="comma-separated seeds (default: 0,1,2)")
    p.add_argument("--data", default=d(None), help="dataset folder (default: data/forscene-procedural, built if missing)")
    p.add_argument("--profile", default=d("quick"), help="quick | paper | a YAML file (default: quick)")
    p.add_argument("--set", action="append", default=d([]), metavar="KEY=VALUE",
                   help="a config override for every run of the sweep (as `run --set`)")
    p.add_argument("--tracking-uri", default=d(None), help="MLflow store (default: $MLFLOW_TRACKING_URI or sqlite:///runs/mlflow.db)")
    p.add_argument("--runs-dir", default=d("runs"), help="folder of run files and the default MLflow store (default: runs)")
    add_quiet(p, was_no_progress=True, default=d(False))
    p.add_argument("--engine", choices=("local", "ray"), default=d("local"),
                   help="local: one run after another here (default); ray: each run a Ray task (pip install -e '.[ray]')")
    p.add_argument("--ray-address", default=d(None), metavar="ADDR|auto",
                   help="with --engine ray: the cluster to join (default: start a local Ray instance)")
    p.add_argument("--cpus-per-run", type=float, default=d(1.0), help="with --engine ray: CPUs each run's task requests")
    p.add_argument("--gpus-per-run", type=float, default=d(0.0), help="with --engine ray: GPUs each run's task requests")


def _runner(args):
    """The sweep's runner: ``sweep.run_one`` here, or the Ray engine's (a UserError, exit 2, without Ray)."""
    from benchmark.sweep import run_one

    if args.engine != "ray":
        return run_one
    if args.cpus_per_run < 0 or args.gpus_per_run < 0:
        raise UserError("--cpus-per-run and --gpus-per-run must be >= 0")
    from benchmark.engines.ray_engine import SweepRunner, require_ray

    require_ray()
    return lambda: SweepRunner(address=args.ray_address, cpus_per_run=args.cpus_per_run,
                               gpus_per_run=args.gpus_per_run)


def add_parsers(sub) -> None:
    s = sub.add_parser("sweep", help="run many configurations (a grid, or a held-out category sweep) into MLflow",
                       description="Run every (model, seed) of a grid one after another under one parent MLflow run. "
                                   "A run already finished with the same config on the same dataset is skipped; an "
                                   "unfinished one (a killed sweep) is resumed from its last checkpoint.")
    _common(s, models=True)
    s.set_defaults(func=cmd_sweep_grid)
    kinds = s.add_subparsers(dest="sweep_kind", required=False, metavar="{grid,held-out}")
    g = kinds.add_parser("grid", help="every (model, seed): the same as `sweep --models ...`")
    _common(g, models=True, inherit=True)
    g.set_defaults(func=cmd_sweep_grid)
    h = kinds.add_parser("held-out", help="the paper's Table 2: one run per held-out category, plus all seen",
                         description="For each category c: train without the training and validation pushes whose "
                                     "object's category is exactly c, test on the full test split and on c's test "
                                     "pushes; plus one run with every category seen. Per seed.")
    h.add_argument("--model", required=True, help="a registered model")
    from benchmark.sweep import PAPER_HELD_OUT

    h.add_argument("--categories", default=",".join(PAPER_HELD_OUT),
                   help="comma-separated categories, or 'all' (default: the paper's ten)")
    _common(h, models=False, inherit=True)
    h.set_defaults(func=cmd_sweep_held_out)

    lb = sub.add_parser("leaderboard", help="tables and plots of every finished run in MLflow, per dataset",
                        description="Read the finished runs from MLflow, group them by dataset ID and format "
                                    "version, and write leaderboard.md / .csv / .html, held_out.csv, events.md / .csv and plots; "
                                    "logged as an MLflow artifact.")
    lb.add_argument("--tracking-uri", default=None, help="MLflow store (default: $MLFLOW_TRACKING_URI or sqlite:///runs/mlflow.db)")
    lb.add_argument("--runs-dir", default="runs", help="folder of the default MLflow store (default: runs)")
    lb.add_argument("--out", default="runs/leaderboard", help="output folder (default: runs/leaderboard)")
    lb.add_argument("--check", default=None, metavar="EXPECTED.csv",
                    help="compare with an expected-numbers file; exit 1 on a number outside its tolerance")
    lb.add_argument("--data", default=None, help="only the runs of this dataset folder (its dataset ID; default: every dataset)")
    lb.add_argument("--reference", default=None, help="the paper's numbers (default: benchmark/reference.yaml, shipped with the package)")
    lb.add_argument("--no-log", action="store_true", help="do not record the outputs as an MLflow run")
    lb.add_argument("--records", default=None, metavar="DIR",
                    help="read the runs from committed results records (e.g. leaderboards/results) instead of MLflow")
    lb.add_argument("--with-records", default=None, metavar="DIR",
                    help="the store's runs beside the committed records of DIR (leaderboards/results), in the same "
                         "tables: each of your runs a row of its own, marked '(this store)'")
    lb.add_argument("--export-records", default=None, metavar="DIR",
                    help="write a results record and its predictions per run of --data's dataset under DIR")
    lb.add_argument("--rescore", default=None, metavar="DATA",
                    help="re-score every record of DATA's dataset ID with today's evaluator against DATA; exit 1 "
                         "naming each record whose recorded metric differs (or when none is of DATA's ID)")
    lb.add_argument("--rerun-rules", action="store_true",
                    help="with --rescore: also fit every rule row again and require the committed predictions")
    lb.add_argument("--readme", default=None, metavar="FILE",
                    help="also write the headline table (the first dataset's main table, short form) into FILE "
                         "between its marker lines (README.md)")
    lb.set_defaults(func=cmd_leaderboard)

    sm = sub.add_parser("submit", help="score an outside method's predictions file and record it for the leaderboard",
                        description="Score a predictions file (push_id, pred_0..pred_5 per test push) with the "
                                    "evaluator and record it as an MLflow run that the leaderboard lists beside the zoo.")
    sm.add_argument("--data", required=True, help="dataset folder the predictions are for")
    sm.add_argument("--predictions", required=True, help="CSV or Parquet: push_id, pred_0..pred_5")
    sm.add_argument("--name", required=True, help="the method's name on the leaderboard")
    sm.add_argument("--meta", default=None, help="meta.yaml: method, authors, external_data, tuned_on, seeds, ...")
    sm.add_argument("--seed", type=int, default=0, help="the seed these predictions were made with (default 0)")
    sm.add_argument("--tracking-uri", default=None, help="MLflow store (default: $MLFLOW_TRACKING_URI or sqlite:///runs/mlflow.db)")
    sm.add_argument("--runs-dir", default="runs", help="folder of run files and the default MLflow store (default: runs)")
    sm.add_argument("--no-verify", action="store_true", help="skip checking the dataset's files against its checksum")
    sm.set_defaults(func=cmd_submit)


# ------------------------------------------------------------------------------------------------ sweep


def _list(text: str | None, name: str) -> list[str]:
    items = [t.strip() for t in (text or "").split(",") if t.strip()]
    if not items:
        raise UserError(f"{name}: expected a comma-separated list, got {text!r}")
    if len(set(items)) != len(items):
        raise UserError(f"{name}: repeated entries in {text!r}")
    return items


def _seeds(text: str) -> list[int]:
    try:
        return [int(s) for s in _list(text, "--seeds")]
    except ValueError:
        raise UserError(f"--seeds: expected comma-separated integers, got {text!r}") from None


def _dataset(args, model: str) -> str:
    """The dataset folder of the sweep (the default one is built on first use), resolved once for every run."""
    from benchmark.data.format import check_push_columns
    from benchmark.data.verify import verify_dataset
    from benchmark.train.config import resolve_config
    from benchmark.train.prepare import ensure_dataset, split_dataset

    config = resolve_config(model, args.profile, {"data": args.data}, args.set)
    data = ensure_dataset(config, progress=not args.quiet)
    split_dataset(config, model_entry(model).kind, data)  # an empty split: one line, before any run
    check_push_columns(data)
    if config.verify:  # an edited file: one line naming it, before the parent run (each run verifies it again)
        verify_dataset(data)
    return str(data)


def _report(result) -> int:
    for o in result.outcomes:
        held = f" held_out={o.config.held_out}" if o.config.held_out is not None else ""
        print(f"{o.status:8s} {o.config.model} seed {o.config.seed}{held}  {o.run_id}{'  ' + o.error if o.error else ''}")
    for c, why in result.skipped_categories.items():
        print(f"not swept: category {c}: {why}")
    counts = {s: sum(o.status == s for o in result.outcomes) for s in ("ran", "resumed", "skipped", "failed")}
    print(f"sweep {result.sweep_id}: " + ", ".join(f"{v} {k}" for k, v in counts.items())
          + f"; parent MLflow run {result.parent_run_id}")
    return EXIT_FAILED if result.failed else 0


def _uri(args) -> str:
    """The tracking URI of the command, checked (scheme, driver, a live server) before it is used."""
    from benchmark.tracking import check_tracking_uri, resolve_tracking_uri

    uri = resolve_tracking_uri(args.tracking_uri, args.runs_dir)
    check_tracking_uri(uri, args.runs_dir)
    return uri


def _check_weights(configs) -> None:
    """Every ``pretrained`` file of the sweep's networks read once (weights only) before the parent run exists: a
    file that is no state dict, or ImageNet weights offline, is one line here, not a failed run per config."""
    seen = set()
    for config in configs:
        key = (config.model, str(config.pretrained))
        if key in seen or model_entry(config.model).kind == "rule" or str(config.pretrained).lower() == "none":
            continue
        seen.add(key)
        from benchmark.train.recipe import build_model

        build_model(config)  # PretrainedWeightsError, as prepare_run gives it


def _reap(args) -> None:
    """RUNNING runs whose process died (their lock file is not held, ``benchmark.liveness``) marked FAILED before
    the store is read: a sweep then resumes them, the leaderboard does not wait for them."""

    reap_dead_runs(_uri(args), args.runs_dir, found_by=f"forscene-bench {args.command}")


def _made(make_runner):
    """``run_one`` as it is; the Ray runner made (Ray started) only once the configs are resolved."""
    from benchmark.sweep import run_one

    return make_runner if make_runner is run_one else make_runner()


def cmd_sweep_grid(args) -> int:
    from benchmark.sweep import grid_configs, run_sweep

    if args.models is None:
        raise UserError("sweep: give --models A,B (a grid) or use `sweep held-out --model NAME`")
    models, seeds = _list(args.models, "--models"), _seeds(args.seeds)
    make_runner = _runner(args)
    data = _dataset(args, models[0])
    configs = grid_configs(models, seeds, profile=args.profile, data=data, sets=args.set)
    spec = {"models": models, "seeds": seeds, "profile": args.profile, "sets": list(args.set)}
    _check_weights(configs)
    _reap(args)
    return _report(run_sweep("grid", configs, spec, tracking_uri=_uri(args), runs_dir=args.runs_dir,
                             progress=not args.quiet, runner=_made(make_runner)))


def cmd_sweep_held_out(args) -> int:
    from benchmark.data.format import load_pushes
    from benchmark.sweep import held_out_configs, run_sweep

    if any(s.split("=", 1)[0].strip() == "held_out" for s in args.set):
        raise UserError("sweep held-out: the sweep sets held_out itself; drop --set held_out=...")
    seeds = _seeds(args.seeds)
    make_runner = _runner(args)
    data = _dataset(args, args.model)
    if args.categories.strip() == "all":
        categories = sorted(set(load_pushes(data)["category"]))
    else:
        categories = _list(args.categories, "--categories")
    configs, skipped = held_out_configs(args.model, categories, seeds, profile=args.profile, data=data, sets=args.set)
    spec = {"model": args.model, "categories": categories, "seeds": seeds, "profile": args.profile,
            "sets": list(args.set)}
    _check_weights(configs)
    _reap(args)
    return _report(run_sweep("held-out", configs, spec, tracking_uri=_uri(args), runs_dir=args.runs_dir,
                             progress=not args.quiet, skipped_categories=skipped, runner=_made(make_runner)))


# ------------------------------------------------------------------------------------------ leaderboard


def cmd_leaderboard(args) -> int:
    from benchmark.leaderboard import check, make_leaderboard, markdown_table, zoo_display

    check_output_folder(args.out, "--out")  # a file, a path under a file, a read-only folder: before anything
    checksum = None
    if args.data:
        from benchmark.data.format import dataset_key, load_manifest

        checksum = dataset_key(load_manifest(args.data))
    if args.export_records and (args.records or checksum is None):
        raise UserError("--export-records writes the runs of one dataset from an MLflow store: give --data DIR, "
                        "not --records")
    if args.rerun_rules and not args.rescore:
        raise UserError("--rerun-rules goes with --rescore DATA")
    if args.check:
        from benchmark.leaderboard import read_expected

        read_expected(args.check)  # a malformed file is refused before anything is written
    if args.records and args.with_records:
        raise UserError("--records reads committed records instead of a store, --with-records beside one: give one")
    records = None
    if args.records:
        from benchmark.results import load_records

        records = load_records(args.records)
    else:
        _reap(args)
    if args.with_records:
        from benchmark.leaderboard import collect, local_records
        from benchmark.results import load_records

        records = load_records(args.with_records) + local_records(collect(_uri(args)))
    uri = f"committed records {args.records}" if args.records else _uri(args)
    groups, written, run_id = make_leaderboard(uri, args.out, reference_path=args.reference,
                                               log=not (args.no_log or args.records), dataset_id=checksum,
                                               records=records)
    if args.readme:
        from benchmark.leaderboard import headline_text, update_readme

        update_readme(args.readme, headline_text(groups, f"{args.records}" if args.records else _uri(args)))
        print(f"wrote the headline table into {args.readme}")
    for g in groups:
        print(f"dataset {g.name} ({g.format_version}, {g.source}, {g.n_test} test pushes): test %, mean ± std over runs")
        if g.zoo is not None and not g.zoo.empty:
            print(markdown_table(zoo_display(g.zoo)))
        for label in g.held_out:
            print(f"  + held-out table of {label}")
    if not groups:
        print("no finished runs with test metrics in the store")
    print(f"wrote {len(written)} files to {args.out}" + (f" (MLflow run {run_id})" if run_id else ""))
    status = 0
    if args.export_records:
        from benchmark.leaderboard import newest_per_seed
        from benchmark.results import export_records

        paths = export_records(newest_per_seed([r for g in groups for r in g.records]), args.export_records)
        print(f"exported {len(paths) // 2} results records to {args.export_records}")
    if args.rescore:
        from benchmark.leaderboard import newest_per_seed
        from benchmark.results import rescore

        failures, n = rescore(newest_per_seed(records if records is not None else [r for g in groups
                                                                                   for r in g.records]),
                              args.rescore, rerun_rules=args.rerun_rules)
        for f in failures:
            print(f"RESCORE FAILED: {f}")
        print(f"rescore: {n} records of dataset {args.rescore}: "
              + (f"FAILED, {len(failures)} differences" if failures else
                 "all re-scored metrics equal the recorded ones" + (" and every re-fitted rule predicts the same"
                                                                     if args.rerun_rules else "")))
        status = EXIT_FAILED if failures else status
    if args.check:
        failures = check(groups, args.check)
        for f in failures:
            print(f"CHECK FAILED: {f}")
        print(f"check {args.check}: {'FAILED, ' + str(len(failures)) + ' numbers' if failures else 'all numbers within tolerance'}")
        status = EXIT_FAILED if failures else status
    return status


# ----------------------------------------------------------------------------------------------- submit


def cmd_submit(args) -> int:
    from benchmark.eval.predictions import summary_table
    from benchmark.submission import RECOMMENDED_META, read_meta, submit

    run_id, metrics, new = submit(args.data, args.predictions, args.name, meta_path=args.meta, seed=args.seed,
                                  tracking_uri=args.tracking_uri, runs_dir=args.runs_dir, verify=not args.no_verify)
    print(summary_table({args.name: metrics}).to_string())
    missing = [k for k in RECOMMENDED_META if k not in (read_meta(args.meta) if args.meta else {})]
    if missing:
        print(f"note: the meta file lacks {', '.join(missing)} (see README, 'Submitting a method')")
    print(("recorded as MLflow run " if new else "already recorded (same name, seed, dataset and file): MLflow run ")
          + run_id)
    return 0
