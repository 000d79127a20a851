"""Sub-commands ``run``, ``evaluate``, ``predict`` and ``models`` (wired by ``benchmark.cli``): parse, call the
library, print.

Import-light: torch, Lightning and MLflow are imported inside the commands, so ``forscene-bench --help``
stays fast.

Predictions file (``forscene-bench evaluate --data DIR --predictions FILE``), for methods written outside
this framework: CSV or Parquet, one row per *test* push, columns ``push_id`` and ``pred_0`` .. ``pred_5``
(class indices 0-17, 17 = stop). The format and its scoring are ``benchmark.eval.predictions``.
"""

from __future__ import annotations

from pathlib import Path

from benchmark.cli.args import add_quiet, parse_vector
from benchmark.cli.data import check_png_out
from benchmark.errors import CheckpointError, QueryError


def add_parsers(sub) -> None:
    r = sub.add_parser("run", help="train a model, test it, log everything to MLflow",
                       description="Train a registered model on a dataset (the default one is built on first use), "
                                   "test it under the paper's criteria and record the run in MLflow.")
    r.add_argument("--model", default="resnet_depth", help="a registered model (see `forscene-bench models`)")
    r.add_argument("--data", default=None, help="dataset folder (default: data/forscene-procedural, built if missing)")
    r.add_argument("--profile", default="quick", help="quick (CPU minutes, the default) | paper (GPU) | a YAML file")
    r.add_argument("--seed", type=int, default=None, help="seed of everything (default: the profile's, 0)")
    r.add_argument("--max-steps", type=int, default=None, help="optimiser steps (default: the profile's)")
    r.add_argument("--pretrained", default=None, help="none | imagenet | PATH to a torchvision state dict")
    r.add_argument("--tracking-uri", default=None, help="MLflow store (default: $MLFLOW_TRACKING_URI or sqlite:///runs/mlflow.db)")
    r.add_argument("--runs-dir", default="runs", help="folder of run files and the default MLflow store (default: runs)")
    r.add_argument("--resume", nargs="?", const="latest", default=None, metavar="RUN_ID",
                   help="continue a killed run from its last checkpoint (default: the newest unfinished run of "
                        "this model, profile, seed and dataset)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (YAML value), e.g. --set batch_size=32 --set model_kwargs.hidden=256; "
                        "nearest_neighbour_*: --set features_from=RUN_ID|CHECKPOINT (the trained CNN-RNN)")
    add_quiet(r, was_no_progress=True)
    r.add_argument("--no-verify", action="store_true",
                   help="skip checking the dataset's files against its checksum (faster; the default verifies)")
    r.set_defaults(func=cmd_run)

    e = sub.add_parser("evaluate", help="score a predictions file (any method) on a dataset's test split",
                       description=__doc__.split("\n\n")[2])
    e.add_argument("--data", required=True, help="dataset folder")
    e.add_argument("--predictions", required=True, help="CSV or Parquet: push_id, pred_0..pred_5")
    e.add_argument("--json", action="store_true", help="print all metrics as one JSON line too")
    e.add_argument("--no-verify", action="store_true", help="skip checking the dataset's files against its checksum")
    e.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("predict", help="what happens if...: predict the motion of one pushed object in an image")
    p.add_argument("--checkpoint", required=True, help="a checkpoint of `forscene-bench run` (runs/<id>/checkpoints/best.ckpt), "
                                                       "or a nearest-neighbour run's folder (runs/<id>/model)")
    p.add_argument("--image", required=True, help="RGB image (PNG / JPEG)")
    p.add_argument("--box", required=True, help="X0,Y0,X1,Y1 the object's 2D box, pixels")
    p.add_argument("--point", required=True, help="U,V the impact pixel (column, row)")
    p.add_argument("--azimuth", required=True, type=float, help="force azimuth, degrees (0 = +x right, 90 = away)")
    p.add_argument("--impulse", type=float, default=None,
                   help="force magnitude |J|, N s (the force image's saturation; the generator's range is 0.04-3.6)")
    p.add_argument("--level", type=int, default=None,
                   help="force level 1..n-levels, used when --impulse is not given: |J| = level x 0.22 N s "
                        "(the geometric mean of the generator's unit impulses)")
    p.add_argument("--n-levels", type=int, default=3, help="number of magnitude levels (the dataset's: 3)")
    p.add_argument("--depth", default=None,
                   help="depth PNG, uint16 millimetres (needed by the _depth models trained on sensor depth; a model "
                        "trained with depth=predicted runs its depth run's network on --image instead)")
    p.add_argument("--depth-checkpoint", default=None, metavar="PATH",
                   help="depth=predicted models: the depth run's depth.ckpt (default: <runs>/<depth_model>/checkpoints/"
                        "depth.ckpt beside the checkpoint's run folder, or the run's own in the tracking store)")
    p.add_argument("--tracking-uri", default=None,
                   help="depth=predicted models: the store to find the depth run in (default: $MLFLOW_TRACKING_URI or "
                        "sqlite:///runs/mlflow.db; never created)")
    p.add_argument("--out", default=None, help="output drawing PNG (default: <image stem>_prediction.png)")
    p.set_defaults(func=cmd_predict)

    m = sub.add_parser("models", help="list the registered models with their input contract and size",
                       description="List every registered network and rule: what it reads, its input channels and "
                                   "its parameters as the profile builds it. Example: forscene-bench models "
                                   "--profile paper")
    m.add_argument("--profile", default="quick",
                   help="count the parameters of the networks this profile builds (default: quick)")
    m.set_defaults(func=cmd_models)


# --------------------------------------------------------------------------------------------------- run


def cmd_run(args) -> int:
    from benchmark.train.config import resolve_config
    from benchmark.train.run import run_experiment

    sets = [f"model_kwargs.{s.strip()}" if s.split("=", 1)[0].strip() == "features_from" else s  # the NN's kwarg
            for s in args.set]
    config = resolve_config(args.model, args.profile,
                            {"seed": args.seed, "max_steps": args.max_steps, "pretrained": args.pretrained,
                             "data": args.data, "verify": False if args.no_verify else None}, sets)
    result = run_experiment(config, tracking_uri=args.tracking_uri, runs_dir=args.runs_dir, resume=args.resume,
                            progress=not args.quiet)
    import pandas as pd

    with pd.option_context("display.width", 120, "display.max_columns", 10):
        print(result.table().to_string())
        by_subset = result.subset_table()
        if len(by_subset):  # format 3: where the model wins and loses (wall, object, fall, topple, still)
            print()
            print(by_subset.to_string())
    for floor in result.below_floor():
        print(f"WARNING: {config.model} scores below the rule {floor!r} on test exact "
              f"({100 * result.metrics['exact']:.2f} < {100 * result.floors[floor]['exact']:.2f}): "
              "this run does not beat a trivial rule")
    print(f"steps {result.global_step}, wall time {result.wall_s:.0f} s")
    print(f"MLflow run id: {result.run_id}")
    print(f"run folder: {result.run_dir}   (tracking URI {result.tracking_uri})")
    return 0


# ---------------------------------------------------------------------------------------------- evaluate


def cmd_evaluate(args) -> int:
    import json
    import math

    from benchmark.eval.predictions import score_predictions, summary_table

    scores = score_predictions(args.data, args.predictions, verify=not args.no_verify)
    print(summary_table(scores).to_string())
    if args.json:
        metrics = scores["predictions"]
        print(json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()}))
    return 0


# ----------------------------------------------------------------------------------------------- predict


def _parse_box(text: str) -> list[float]:
    x0, y0, x1, y1 = parse_vector(text, 4, "--box")
    if not (x1 > x0 and y1 > y0):
        raise QueryError(f"--box: need X0 < X1 and Y0 < Y1, got {text!r}")
    return [x0, y0, x1, y1]


UNIT_IMPULSE_NS = 0.22  # |J| per --level when --impulse is not given: ~ sqrt(0.04 * 1.2), the unit range's middle


def _query_impulse(args) -> float:
    """|J| of a predict query (N s) from --impulse, else from --level; QueryError names the bad option."""
    import math

    if args.impulse is not None:
        if not (math.isfinite(args.impulse) and args.impulse > 0):
            raise QueryError(f"--impulse: must be a positive number of N s, got {args.impulse}")
        return float(args.impulse)
    if args.level is None:
        raise QueryError("give the force's magnitude: --impulse N_S (or --level L)")
    if not 1 <= args.level <= args.n_levels:
        raise QueryError(f"--level: must be in 1..{args.n_levels} (--n-levels), got {args.level}")
    return args.level * UNIT_IMPULSE_NS


def _runs_folder_of(path: Path) -> Path | None:
    """The runs folder holding the run of a ``predict --checkpoint`` path (``<runs>/<id>/checkpoints/X.ckpt``,
    ``<runs>/<id>/model`` or ``<runs>/<id>``), where ``depth train`` also writes its runs by default; None if
    the path is not laid out so."""
    path = path.resolve()
    if path.is_file():
        return path.parents[2] if path.parent.name == "checkpoints" and len(path.parents) > 2 else None
    return (path.parent if path.name == "model" else path).parent


def _query_depth_model(args, model, config):
    """The depth network a ``depth=predicted`` model read (``benchmark.depth.predicted.network_depth_model``):
    ``--depth-checkpoint``, else the checkpoint a nearest-neighbour run recorded for its feature network, else the
    depth run's folder beside the checkpoint's run, else the run's own in the tracking store. CheckpointError
    naming the file when it is missing."""
    from benchmark.depth.predicted import network_depth_model
    from benchmark.tracking import resolve_tracking_uri

    checkpoint = args.depth_checkpoint or getattr(model, "depth_checkpoint", None)
    runs = _runs_folder_of(Path(args.checkpoint))
    try:
        return network_depth_model(config, checkpoint=checkpoint, runs_dirs=[runs] if runs is not None else [],
                                   tracking_uri=resolve_tracking_uri(args.tracking_uri))
    except CheckpointError as e:
        hint = "" if checkpoint is not None else (" (pass --depth-checkpoint PATH: the depth run's "
                                                  "checkpoints/depth.ckpt, written by `forscene-bench depth train`)")
        raise CheckpointError(f"{e}{hint}") from None


def cmd_predict(args) -> int:
    import math

    import torch

    from benchmark.eval.figures import Sample, draw_prediction
    from benchmark.files.images import read_depth, read_rgb
    from benchmark.inputs.batch import make_model_inputs, mirrored_model_inputs, query_batch, raw_batch
    from benchmark.inputs.cache import resize_rgb
    from benchmark.labels.directions import describe
    from benchmark.train.recipe import load_predictor, needs_depth, predict_labels

    box = _parse_box(args.box)
    u, v = parse_vector(args.point, 2, "--point")
    if not math.isfinite(args.azimuth):
        raise QueryError(f"--azimuth: must be a finite number of degrees, got {args.azimuth}")
    impulse = _query_impulse(args)
    out = Path(args.out) if args.out else Path(f"{Path(args.image).stem}_prediction.png")
    check_png_out(out, "--out")  # before the model is loaded
    rgb = read_rgb(args.image, error=QueryError)  # the query is checked before the model is loaded
    depth = read_depth(args.depth, error=QueryError) if args.depth else None
    src_h, src_w = rgb.shape[:2]
    if not (box[0] < src_w and box[1] < src_h and box[2] > 0 and box[3] > 0):
        raise QueryError(f"--box: {args.box!r} lies entirely outside the {src_w}x{src_h} image")
    if not (0 <= u < src_w and 0 <= v < src_h):
        raise QueryError(f"--point: ({u:g}, {v:g}) lies outside the {src_w}x{src_h} image")
    model, config = load_predictor(args.checkpoint)  # config: the network's inputs (the NN's feature network)
    model_name = getattr(model, "name", config.model)
    use_depth = needs_depth(config.model)
    predicted = use_depth and config.depth == "predicted"  # trained on a depth run's predictions: run that network
    if args.depth_checkpoint is not None and not predicted:
        raise QueryError(f"--depth-checkpoint: model {config.model!r} was not trained on predicted depth "
                         f"({'depth=' + config.depth if use_depth else 'it reads no depth'})")
    if predicted and depth is not None:
        raise QueryError(f"--depth: model {config.model!r} was trained on predicted depth (depth run "
                         f"{config.depth_model}): it reads that network's prediction for --image, not a depth file; "
                         "drop --depth")
    if use_depth and not predicted and depth is None:
        raise QueryError(f"model {config.model!r} reads depth: pass --depth PNG (uint16 millimetres)")
    if depth is not None and depth.shape != rgb.shape[:2]:
        raise QueryError(f"--depth: {depth.shape[1]}x{depth.shape[0]} does not match the image's {src_w}x{src_h}")

    if predicted:
        depth_model = _query_depth_model(args, model, config)
        raw = raw_batch(resize_rgb(rgb, config.size)[None], [box], [(int(u), int(v))], [args.azimuth], [impulse],
                        [[src_h, src_w]], depth=depth_model.depth_mm(rgb, config.size)[None])  # as the cache holds it
    else:
        raw = query_batch(rgb, box, (int(u), int(v)), args.azimuth, impulse, config.size,
                          depth=depth if use_depth else None)  # resized as the input cache does
    with torch.no_grad():
        inputs = make_model_inputs(raw, use_depth, config.force_sigma_min_px)
        if config.eval_mirror and isinstance(model, torch.nn.Module):  # a network tested with its mirror average
            mirrored = mirrored_model_inputs(raw, use_depth, config.force_sigma_min_px)
            labels = predict_labels(model(inputs), model(mirrored))[0].numpy()
        else:
            labels = model.predict(inputs)[0].numpy()
    names = describe(labels)
    print(f"model {model_name} ({args.checkpoint}); force azimuth {args.azimuth:g} deg, |J| {impulse:.3g} N s "
          f"at ({int(u)}, {int(v)})")
    if predicted:
        print(f"depth: predicted by depth run {depth_model.run_id} ({depth_model.checkpoint})")
    for t, name in enumerate(names):
        print(f"  step {t}: {name}")
    draw_prediction(Sample(rgb, tuple(box), (int(u) + 0.5, int(v) + 0.5), args.azimuth, impulse,
                           labels, None, f"{Path(args.image).name}: {model_name}"), out)
    print(f"wrote {out}")
    return 0


# ------------------------------------------------------------------------------------------------ models


def cmd_models(args) -> int:
    """The zoo from ``benchmark.train.model_table`` (its committed snapshot while current: no torch, well under
    a second), one row per model."""
    from benchmark.train.model_table import zoo_table

    rows = []
    for name, m in sorted(zoo_table(args.profile)["models"].items()):
        if m["kind"] == "rule":
            rows.append((name, "rule", m["reads"], "-", "-", m["description"]))
        else:
            rows.append((name, "network", " + ".join(m["inputs"]), f"{m['image_channels']}+{m['force_image_channels']}",
                         f"{m['parameters'][args.profile] / 1e6:.1f}M", m["description"]))
    header = ("model", "kind", "inputs", "channels (image+force)", f"parameters ({args.profile})", "description")
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(5)]
    for r in [header, *rows]:
        print("  ".join(str(x).ljust(wd) for x, wd in zip(r[:5], widths)) + "  " + r[5])
    return 0

