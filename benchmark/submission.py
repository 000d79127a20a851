"""``forscene-bench submit``: an outside method's test predictions scored and recorded beside the zoo.

A submission is a predictions file in the format of ``forscene-bench evaluate`` (``benchmark.eval.predictions``:
one row per test push, ``push_id, pred_0 .. pred_5``) for one dataset, under a name, with an optional
``meta.yaml`` saying what the method is (OGB-style; ``RECOMMENDED_META``). It is scored with the evaluator and
recorded as a FINISHED MLflow run of the experiment ``forscene-bench``, which the leaderboard lists as the
method ``NAME (submission)``, one run per seed:

* tags ``forscene.submission=true``, ``forscene.model=NAME``, ``forscene.profile=submission``, ``seed``,
  ``dataset.id`` / ``dataset.checksum`` / ``dataset.format_version`` / ``dataset.source`` / ``dataset.path``,
  ``submission.file`` and ``submission.file_sha256``, the protocol tags (``forscene.protocol=submitted``:
  a submission sits beside every network protocol; ``benchmark.train.protocol``), and every meta key as ``meta.<key>`` (nested keys
  joined by dots);
* params ``n_train`` / ``n_val`` / ``n_test``; metrics ``test/*`` (every evaluator key) and ``floor/*`` (the
  floor rules fitted on the training split, as in every run);
* artifacts ``predictions/test_predictions.parquet`` (the run format, with the true labels: what the
  leaderboard's paired test reads), and under ``submission/`` the predictions file and the meta file as given.

Submitting the same file for the same name, seed and dataset again records nothing and returns the first run.
A name may not be a registered model's (a submission cannot stand in a zoo row).
"""

from __future__ import annotations

import re
from pathlib import Path

from benchmark import __version__
from benchmark.console import quiet_backends
from benchmark.data.format import dataset_key, load_manifest, load_pushes, sha256_file
from benchmark.errors import UserError
from benchmark.eval.predictions import match_predictions, read_predictions, score_predictions, write_predictions
from benchmark.registry import list_models
from benchmark.train.protocol import SUBMITTED, Protocol

RECOMMENDED_META = ("method", "authors", "contact", "package_version", "external_data", "tuned_on", "seeds",
                    "parameters", "hardware", "command", "url")
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")  # whole name (fullmatch: no trailing newline)
META_VALUE_MAX = 500  # characters of one meta tag value (MLflow allows 8,000; a meta file is a description)
META_TOTAL_MAX = 16_000  # characters of all meta values together


def _flat(meta: dict, prefix: str = "") -> dict[str, str]:
    out = {}
    for k, v in meta.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = ", ".join(map(str, v)) if isinstance(v, list) else str(v)
    return out


def read_meta(path) -> dict:
    """A meta.yaml as a mapping; UserError when it is not one."""
    import yaml

    path = Path(path)
    try:
        meta = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise UserError(f"--meta {path}: unreadable ({e})") from None
    if meta is None:
        return {}
    if not isinstance(meta, dict):
        raise UserError(f"--meta {path}: must be a YAML mapping of keys such as {', '.join(RECOMMENDED_META[:4])}, "
                        f"got {type(meta).__name__}")
    _check_meta_size(meta, path)
    return meta


def _check_meta_size(meta: dict, path) -> None:
    """UserError naming the key when a meta value is longer than META_VALUE_MAX characters or spans lines,
    or when all values together pass META_TOTAL_MAX (YAML aliases can expand a small file enormously)."""

    total = 0
    stack = [("", meta)]
    while stack:  # walk without building the flattened strings of an alias bomb
        prefix, node = stack.pop()
        for k, v in node.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                stack.append((key + ".", v))
                continue
            items = v if isinstance(v, list) else [v]
            size = sum(len(str(x)) if not isinstance(x, (list, dict)) else META_TOTAL_MAX + 1 for x in items)
            total += size
            if size > META_VALUE_MAX:
                raise UserError(f"--meta {path}: {key!r} is longer than {META_VALUE_MAX} characters (a meta value is "
                                "a short description; link longer text)")
            if any("\n" in str(x) or "\r" in str(x) for x in items):
                raise UserError(f"--meta {path}: {key!r} spans several lines; give one line")
            if total > META_TOTAL_MAX:
                raise UserError(f"--meta {path}: the values pass {META_TOTAL_MAX} characters in all (YAML aliases "
                                "expand); keep the meta file short")


def check_name(name: str) -> None:
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise UserError(f"--name {name!r}: 1-64 letters, digits, '_', '.', '+', '-', starting with a letter or digit")
    if name in list_models():
        raise UserError(f"--name {name!r} is a registered model of the zoo: choose another name for a submission")


def submit(data, predictions, name: str, *, meta_path=None, seed: int = 0, tracking_uri: str | None = None,
           runs_dir="runs", verify: bool = True) -> tuple[str, dict, bool]:
    """Score and record a submission: (run id, test metrics, whether a new run was recorded)."""
    from benchmark.tracking import Tracker, check_tracking_uri, git_commit, resolve_tracking_uri

    check_name(name)
    uri = resolve_tracking_uri(tracking_uri, runs_dir)
    check_tracking_uri(uri, runs_dir)  # scheme, driver, a live server: before the dataset is scored
    meta = read_meta(meta_path) if meta_path else {}
    data, predictions = Path(data), Path(predictions)
    scores = score_predictions(data, predictions, verify=verify)  # PredictionsError / DatasetError name the problem

    manifest = load_manifest(data)
    file_sha = sha256_file(predictions)
    quiet_backends()
    if uri.startswith("sqlite:///"):
        Path(uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
    tracker = Tracker(uri)
    same = tracker.client.search_runs(
        [tracker.experiment_id], max_results=1, order_by=["attributes.start_time DESC"],
        filter_string=f"tags.`forscene.submission` = 'true' and tags.`forscene.model` = '{name}' and "
                      f"tags.seed = '{seed}' and tags.`dataset.id` = '{dataset_key(manifest)}' and "
                      f"tags.`submission.file_sha256` = '{file_sha}' and attributes.status = 'FINISHED'")
    if same:
        return same[0].info.run_id, scores["predictions"], False

    table = load_pushes(data)
    test = table[table["split"] == "test"].reset_index(drop=True)
    preds = match_predictions(read_predictions(predictions), test, predictions)
    run_id = tracker.start(run_name=f"submission-{name}-s{seed}", tags={
        "forscene.submission": "true", "forscene.model": name, "forscene.profile": "submission", "seed": seed,
        "dataset.id": dataset_key(manifest), "dataset.checksum": manifest["checksum"],
        "dataset.format_version": manifest["format_version"], "dataset.source": manifest.get("source", ""), "dataset.path": str(data.resolve()),
        "submission.file": predictions.name, "submission.file_sha256": file_sha,
        "package.version": __version__, "git.commit": str(git_commit()),
        **Protocol(SUBMITTED, str(meta.get("test_time_augmentation", "none"))).tags(),  # what the author declares
        **{f"meta.{k}": v for k, v in _flat(meta).items()}})
    status = "FAILED"
    try:
        run_dir = Path(runs_dir) / run_id
        tracker.set_tags({"forscene.run_dir": str(run_dir.resolve())})
        counts = table["split"].value_counts()
        tracker.log_params({f"n_{s}": int(counts.get(s, 0)) for s in ("train", "val", "test")})
        tracker.log_metrics({f"test/{k}": v for k, v in scores["predictions"].items()})
        for rule, m in scores.items():
            if rule != "predictions":
                tracker.log_metrics({f"floor/{rule}/{k}": v for k, v in m.items()})
        tracker.log_artifact(write_predictions(run_dir / "predictions" / "test_predictions.parquet", test, preds),
                             "predictions")
        tracker.log_artifact(predictions, "submission")
        if meta_path:
            tracker.log_artifact(meta_path, "submission")
        status = "FINISHED"
    finally:
        tracker.end(status)
    return run_id, scores["predictions"], True
