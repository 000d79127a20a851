"""Sub-command ``depth`` (wired by ``benchmark.cli.app``): the monocular depth network of ``benchmark.depth``.

    forscene-bench depth train --data DIR [--profile quick|paper] [--tracking-uri URI] [--pretrained PATH]
                               [--seed S] [--max-steps N] [--set KEY=VALUE ...]

Its runs are what ``run --set depth=predicted`` reads (the paper profile's default for the ``_depth`` models).
Import-light: torch, Lightning and MLflow are imported inside the command.
"""

from __future__ import annotations

from benchmark.cli.args import add_quiet


def add_parsers(sub) -> None:
    d = sub.add_parser("depth", help="the monocular depth network the _depth models read with depth=predicted",
                       description="Depth estimated from the single RGB image, as the paper's '+ Depth' rows use it.")
    kinds = d.add_subparsers(dest="depth_command", required=True, metavar="{train}")
    t = kinds.add_parser("train", help="train the depth network on a dataset's training images, test it, log to MLflow",
                         description="Train a ResNet-18 encoder + light decoder on the distinct images of the dataset's "
                                     "training pushes against their metric depth (Eigen et al.'s scale-invariant "
                                     "loss), score the test images (abs rel, sq rel, RMSE, RMSE log, delta < 1.25^k) "
                                     "and record the run in MLflow (experiment forscene-bench-depth).")
    t.add_argument("--data", default=None, help="dataset folder (default: data/forscene-procedural)")
    t.add_argument("--profile", default="quick", help="quick (CPU minutes, 64 px, the default) | paper (GPU, 224 px)")
    t.add_argument("--seed", type=int, default=None, help="seed of everything (default: 0)")
    t.add_argument("--max-steps", type=int, default=None, help="optimiser steps (default: the profile's)")
    t.add_argument("--pretrained", default=None,
                   help="encoder init: none | imagenet | PATH to a torchvision resnet18 state dict (offline)")
    t.add_argument("--tracking-uri", default=None,
                   help="MLflow store (default: $MLFLOW_TRACKING_URI or sqlite:///runs/mlflow.db)")
    t.add_argument("--runs-dir", default="runs", help="folder of run files and the default MLflow store (default: runs)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a depth config key (YAML value), e.g. --set si_lambda=1.0 --set batch_size=8")
    add_quiet(t, was_no_progress=True)
    t.add_argument("--no-verify", action="store_true", help="skip checking the dataset's files against its checksum")
    t.set_defaults(func=cmd_depth_train)


def cmd_depth_train(args) -> int:
    from benchmark.depth.config import resolve_depth_config
    from benchmark.depth.train import train_depth

    config = resolve_depth_config(args.profile, {"seed": args.seed, "max_steps": args.max_steps,
                                                 "pretrained": args.pretrained, "data": args.data,
                                                 "verify": False if args.no_verify else None}, args.set)
    if str(config.pretrained).lower() != "none":
        from benchmark.depth.model import DepthNet

        # read (weights only) before the run exists: a file that is no state dict, or ImageNet weights offline, is
        # one line and leaves no FAILED run (train_depth loads them once the run has started)
        DepthNet(config.pretrained, config.decoder_width)
    result = train_depth(config, tracking_uri=args.tracking_uri, runs_dir=args.runs_dir, progress=not args.quiet)
    keys = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta_1", "delta_2", "delta_3")
    print(f"{'':16s}" + "".join(f"{k:>10s}" for k in keys))
    for name, m in (("depth network", result.metrics), ("median floor", result.floor)):
        print(f"{name:16s}" + "".join(f"{m[k]:10.3f}" for k in keys))
    print(f"test pixels {result.metrics['n_pixels']:,}; steps {result.global_step}, wall time {result.wall_s:.0f} s")
    print(f"MLflow run id: {result.run_id}")
    print(f"checkpoint: {result.checkpoint}   (tracking URI {result.tracking_uri})")
    return 0
