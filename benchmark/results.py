"""Committed results records: the runs behind a reference table, in files anyone can re-score.

Layout (``leaderboards/results/`` in the repository)::

    <root>/<dataset id, 12 characters>/<method>/<seed>.json      the record (RESULTS_FORMAT)
    <root>/<dataset id, 12 characters>/<method>/<seed>.parquet   its test predictions as the run wrote them
                                                                 (push_id, category, pred_0..5, label_0..5)

``<method>`` is the leaderboard's label of the method with every character outside ``[A-Za-z0-9._-]`` made
``_``; ``<seed>`` is ``seed<N>``, with ``-held-<category>`` for a held-out run. A record holds what the
leaderboard needs and what a reader must know to trust the number: the model, its run config, the dataset ID
and format, the code version (package version and git commit), the protocol tags, the seed, the run time and
the hardware, and the test metrics as logged.

* :func:`export_records` writes the records of leaderboard :class:`~benchmark.leaderboard.Record` s read from an
  MLflow store (``forscene-bench leaderboard --export-records DIR``);
* :func:`load_records` reads them back as the same records, so ``forscene-bench leaderboard --records DIR``
  builds every table and plot through the same code path as from a store;
* :func:`rescore` scores every committed prediction of a dataset again with today's evaluator against the
  dataset's labels and outcome distributions (the predictions file's own label columns are not trusted) and
  names each record whose recorded metric differs; with ``rerun_rules`` it also fits every rule row again and
  requires the very same predictions (``forscene-bench leaderboard --records DIR --rescore DATA``).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from benchmark.data.format import dataset_key, labels_of, load_manifest, load_pushes
from benchmark.data.verify import verify_dataset
from benchmark.errors import ForSceneError, UserError
from benchmark.eval.metrics import evaluate
from benchmark.eval.outcomes import evaluation_inputs
from benchmark.eval.predictions import match_predictions
from benchmark.eval.rules import fit_predict
from benchmark.files.atomic import atomic_path, write_json
from benchmark.leaderboard import Record, method_of, predictions_path
from benchmark.train.config import RunConfig
from benchmark.train.protocol import protocol_of_run

RESULTS_FORMAT = "forscene-result/1"
TOLERANCE = 1e-9  # a re-scored fraction must equal the recorded one to rounding
RECORD_TAGS = ("hardware", "package.version", "git.commit", "forscene.profile", "hardware.accelerator", "hardware.cpu",
               "hardware.threads", "hardware.platform", "forscene.protocol", "forscene.selection",
               "forscene.test_time_augmentation", "forscene.submission")
# Rules re-scored but not re-fitted by --rerun-rules: the nearest neighbours read a trained network's features;
# scene_features and depth_geometry are learned models (gradient-boosted trees) whose bit-identical re-fit on
# another CPU nothing promises (on one machine they are: tests/test_scene_features.py, tests/test_depth_geometry.py;
# scene_features on 1 and 2 threads gave the same 10,626 predictions), and each re-fit costs minutes.
NOT_RERUN = ("nearest_neighbour", "scene_features", "depth_geometry")


def method_folder(label: str) -> str:
    """The file-system name of a method's label."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_") or "method"


def record_stem(record) -> str:
    held = f"-held-{method_folder(record.held_out)}" if record.held_out else ""
    return f"seed{record.seed or 'none'}{held}"


def record_paths(root: Path, record) -> tuple[Path, Path]:
    folder = Path(root) / record.dataset_id[:12] / method_folder(record.label)
    stem = record_stem(record)
    return folder / f"{stem}.json", folder / f"{stem}.parquet"


# ---------------------------------------------------------------------------------------------- export


def export_records(records: list, root, *, config_of=None) -> list[Path]:
    """Write each record and a copy of its test predictions under ``root``; the written paths.

    ``config_of(record) -> dict | None`` gives the run's config (default: ``config.yaml`` in its run folder).
    UserError naming the run when its predictions cannot be found (a record without them cannot be checked)."""
    import pandas as pd

    config_of = config_of or _run_config
    written = []
    for r in records:
        source = predictions_path(r)
        if source is None:
            raise UserError(f"run {r.run_id} ({r.label}, seed {r.seed}): no predictions/test_predictions.parquet; "
                            "a committed record must carry its predictions")
        preds = pd.read_parquet(source)
        config = config_of(r)
        n_parameters = r.n_parameters
        if n_parameters is None and r.kind == "network" and config:  # a run made before it logged the count
            n_parameters = _count_parameters(config)
        json_path, parquet_path = record_paths(root, r)
        json_path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(parquet_path) as tmp:  # as the run wrote it; rescore reads the labels from the dataset
            preds.to_parquet(tmp, index=False)
        write_json(json_path, {
            "format": RESULTS_FORMAT, "run_id": r.run_id, "model": r.model, "label": r.label, "kind": r.kind,
            "seed": r.seed, "held_out": r.held_out, "dataset_id": r.dataset_id, "format_version": r.format_version,
            "source": r.source, "start_time": r.start_time, "wall_s": r.wall_s, "n_parameters": n_parameters,
            "protocol": r.protocol,
            "tags": {k: v for k, v in sorted(r.tags.items()) if k in RECORD_TAGS or k.startswith("hardware.")},
            "config": config, "params": dict(sorted(r.params.items())),
            "metrics": _json_safe(r.metrics), "held_metrics": _json_safe(r.held_metrics),
            "predictions": parquet_path.name,
        })
        written += [json_path, parquet_path]
    return written


def _count_parameters(config: dict) -> int | None:
    """The trainable parameters of the network ``config`` builds (no weights loaded)."""
    from benchmark.train.recipe import build_model

    try:
        model = build_model(RunConfig.from_dict(config), pretrained="none")
    except ForSceneError:
        return None
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def _run_config(record) -> dict | None:
    import yaml

    if not record.run_dir:
        return None
    path = Path(record.run_dir) / "config.yaml"
    return yaml.safe_load(path.read_text()) if path.is_file() else None


def _json_safe(metrics: dict) -> dict:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in sorted(metrics.items())}


# ------------------------------------------------------------------------------------------------ load


def load_records(root) -> list:
    """Every record under ``root`` as a leaderboard Record (its predictions beside it); UserError naming a file
    that is not a record of this format."""

    root = Path(root)
    if not root.is_dir():
        raise UserError(f"--records {root}: no such folder")
    out = []
    for path in sorted(root.glob("*/*/*.json")):
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"{path}: unreadable results record ({e})") from None
        if d.get("format") != RESULTS_FORMAT:
            raise UserError(f"{path}: field 'format' is {d.get('format')!r}, expected {RESULTS_FORMAT!r}")
        try:
            key, label = method_of(d["model"], d["tags"].get("forscene.profile", ""), d["params"], d["kind"])
            out.append(Record(
                run_id=d["run_id"], model=d["model"], seed=str(d["seed"]), dataset_id=d["dataset_id"],
                format_version=d["format_version"], source=d["source"], kind=d["kind"], key=key, label=label,
                held_out=d["held_out"], metrics=_floats(d["metrics"]), held_metrics=_floats(d["held_metrics"]),
                params=d["params"], start_time=int(d["start_time"]), artifact_uri="", run_dir=None,
                tags=d["tags"], wall_s=d.get("wall_s"), predictions=str(path.with_name(d["predictions"])),
                record_path=str(path), config=d.get("config"), n_parameters=d.get("n_parameters"),
                protocol=protocol_of_run(d["tags"], d["params"], d["kind"])))
        except (KeyError, TypeError, AttributeError) as e:
            raise UserError(f"{path}: results record lacks field {e}") from None
    return out


def _floats(metrics: dict) -> dict:
    return {k: (float("nan") if v is None else v) for k, v in metrics.items()}


# --------------------------------------------------------------------------------------------- rescore


def rescore(records: list, data_dir, *, rerun_rules: bool = False, verify: bool = True) -> tuple[list[str], int]:
    """(failures, records checked): every record of ``data_dir``'s dataset ID re-scored (module docstring).

    A failure names the record file and what differs. No record of the dataset's ID is a failure too: a fresh
    build that does not reproduce the reference dataset ID has nothing to be checked against."""
    import pandas as pd

    data_dir = Path(data_dir)
    manifest = verify_dataset(data_dir) if verify else load_manifest(data_dir)
    identity = dataset_key(manifest)
    mine = [r for r in records if r.dataset_id == identity]
    if not mine:
        known = sorted({r.dataset_id[:12] for r in records})
        return [f"{data_dir}: dataset ID {identity[:12]} has no committed record (records are of "
                f"{', '.join(known) or 'no dataset'}): this build does not reproduce the reference dataset (another "
                "CPU's BLAS kernel can do that to the standard preset: docs/dataset.md, 'The CPU')"], 0
    table = load_pushes(data_dir)
    test = table[table["split"] == "test"].reset_index(drop=True)
    truth, categories = labels_of(test), test["category"].to_numpy()
    inputs = evaluation_inputs(data_dir, test)
    failures = []
    for r in mine:
        where = r.record_path or r.run_id
        path = Path(r.predictions)
        try:
            preds = match_predictions(pd.read_parquet(path), test, path)
        except Exception as e:  # noqa: BLE001  (a damaged or mismatched file: named, the check goes on)
            failures.append(f"{where}: predictions {path.name} unusable ({e})")
            continue
        got = evaluate(truth, preds, categories, **inputs)
        failures += _compare(where, "test", r.metrics, got)
        if r.held_out:
            held = categories == r.held_out
            outcomes = None if inputs["outcomes"] is None else inputs["outcomes"].select(held)
            failures += _compare(where, "test_held_out", r.held_metrics,
                                 evaluate(truth[held], preds[held], outcomes=outcomes))
        if rerun_rules and r.kind != "network" and r.kind != "submission" and not r.model.startswith(NOT_RERUN):
            failures += _rerun(where, r, table, test, preds, data_dir)
    return failures, len(mine)


def _compare(where: str, prefix: str, recorded: dict, got: dict) -> list[str]:
    out = []
    for key, value in sorted(recorded.items()):
        if key not in got:
            out.append(f"{where}: {prefix}/{key} recorded {value} but today's evaluator has no such metric")
            continue
        new = got[key]
        both_nan = (value is None or (isinstance(value, float) and math.isnan(value))) and \
            isinstance(new, float) and math.isnan(new)
        if not both_nan and not (value is not None and abs(float(value) - float(new)) <= TOLERANCE):
            out.append(f"{where}: {prefix}/{key} recorded {_pct(value)}, re-scored {_pct(new)}")
    return out


def _pct(v) -> str:
    return "NaN" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{float(v):.6g}"


def _rerun(where: str, r, table, test, committed: np.ndarray, data_dir: Path) -> list[str]:
    """Fit the rule again as its run did and compare its predictions with the committed ones, push by push."""

    config = r.config or {}
    splits = config.get("train_splits") or ["train"]
    train = table[table["split"].isin(splits)]
    if r.held_out:
        train = train[train["category"] != r.held_out]
    _, preds = fit_predict(r.model, train.reset_index(drop=True), test, int(config.get("seed", r.seed or 0)),
                           data_dir, config.get("model_kwargs") or {})
    differ = np.flatnonzero((preds != committed).any(axis=1))
    if differ.size:
        return [f"{where}: re-fitted {r.model} predicts {differ.size} of {len(test)} test pushes differently "
                f"(first: {test['push_id'].iloc[differ[0]]})"]
    return []
