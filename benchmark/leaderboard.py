"""``forscene-bench leaderboard``: the MLflow store read back as tables and plots, one dataset at a time.

The store is the tree (PHYRE's compare script, run over MLflow): every FINISHED run of the experiment
``forscene-bench`` that has test metrics (``forscene-bench run``, sweeps, ``forscene-bench submit``) is read;
sweep parents are not runs of a method. Then:

* **Groups.** Runs are grouped by (``dataset.id``, ``dataset.format_version``): numbers of two datasets are
  never averaged or compared. Groups of a superseded format version go to a "deprecated" section (OGB).
* **Methods.** One row per method: a network is (model, profile, every param that changes what is trained:
  not the seed, the dataset path, threads, workers, evaluation batch or checkpoint period); a rule is
  (model, its ``model_kwargs`` but the feature run a nearest neighbour read, which is per seed, ``train_splits``)
  whatever the profile; a submission is its name. The label
  names what differs from the profile's defaults (``resnet_depth · quick · max_steps=1500``,
  ``physics_oracle · noise=0``). Per (method, seed) the newest run counts.
* **Numbers.** Test %, mean ± std (``ddof=1``) over the runs (seeds), and their count, of ``exact``,
  ``exact_moving``, ``edit_1`` (edit distance <= 1) and ``knear_1``.
* **Significance.** The best row is the highest mean ``exact`` that is not a ceiling (``physics_oracle``,
  ``scene_features``: a rule registered as ``"ceiling: ..."``); each other row is compared with it on the same
  test pushes by a paired bootstrap
  (:func:`benchmark.eval.significance.paired_bootstrap`, 10,000 resamples, seed 0) of per-push exact
  correctness, averaged over a method's runs, read from each run's ``predictions/test_predictions.parquet``.
* **Paper numbers** (``benchmark/reference.yaml``, package data): beside the model of the same name, marked as
  another dataset, and shown beside both ``exact`` and ``exact_moving`` (the two readings of the paper's
  number, neither claimed).
* **Held-out table** (the paper's Table 2) per method with runs of ``held_out`` set: per category its test
  pushes, the full-test numbers of the runs that held it out, its own test pushes when held out and when seen
  (the method's all-seen runs, ``test/exact_cat/<c>``), the drop, and the paper's number; then the average
  and the all-seen row.
* **Events table** per dataset group: the main table's rows (floors and ceilings too) and their order, exact
  (mean ± std over seeds) on each push subset the evaluator reports (``EVENT_SUBSETS``: scene-decided, free,
  touched a wall, touched an object, fell, toppled, still; ``test/<subset>/exact``), the subset's test pushes in
  the heading (``<subset>/n``).

Writes ``leaderboard.md``, ``leaderboard.csv``, ``held_out.csv``, ``events.md``, ``events.csv`` (the events
tables alone; they are also a section of ``leaderboard.md`` and the page), ``leaderboard.html`` and ``plots/*.png``
(bars with error bars; the relaxed-criteria curves of every method overlaid; the held-out bars), and logs them
as artifacts of a run in the experiment ``forscene-bench-leaderboard``. ``check`` compares the tables with an
expected-numbers file (columns ``dataset, method, held_out, metric, expected, tolerance``; percent and
percentage points; ``dataset`` a dataset ID prefix, ``held_out`` empty for the zoo table): a number that moved
more than its tolerance either way, or a row that is missing, is a failure.
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmark.data.format import FORMAT_VERSION, LABEL_COLUMNS
from benchmark.errors import ForSceneError, UnknownModelError, UserError
from benchmark.eval.figures import _plt, _save
from benchmark.eval.metrics import EDIT_KS, KNEAR_KS
from benchmark.eval.predictions import PRED_COLUMNS
from benchmark.eval.significance import N_BOOT, paired_bootstrap
from benchmark.files.atomic import write_text
from benchmark.labels.directions import terminate
from benchmark.registry import model_entry
from benchmark.sweep import PAPER_HELD_OUT, SWEEP_PARENT_TAG, config_params, run_params
from benchmark.train.config import resolve_config
from benchmark.train.protocol import JOINS_ANY, REFERENCE_PROTOCOL, protocol_of_run

EXPERIMENT = "forscene-bench"
LEADERBOARD_EXPERIMENT = "forscene-bench-leaderboard"
COLUMNS = ("exact", "exact_moving", "edit_1", "knear_1", "expected_exact", "normalised_exact", "scene_decided/exact")
TITLES = {"exact": "exact", "exact_moving": "exact_moving", "edit_1": "edit ≤ 1", "knear_1": "k-nearest 1"}
ALPHA = 0.05  # a row whose p against the best is below this is marked significantly worse
REFERENCE = "reference.yaml"  # the paper's numbers: package data of benchmark (pyproject.toml), beside this file
# params that do not make a network a different method (execution, bookkeeping, the held-out category)
NOT_METHOD = {"seed", "data", "verify", "threads", "num_workers", "default_scenes", "checkpoint_every_n_steps",
              "eval_batch_size", "held_out", "profile", "model", "accelerator"}
# a nearest neighbour's feature network is trained per seed (the run pairs its seed with the same seed's CNN-RNN),
# so which feature run / checkpoint it read is part of the seed, not of the method
PER_SEED_INPUTS = {"model_kwargs.features_from", "model_kwargs.features_run", "model_kwargs.features_depth_from"}
HELD_OUT_METRICS = ("full_exact", "full_exact_moving", "held_out_exact", "seen_exact", "drop")
# the events table: exact on each push subset the evaluator reports (benchmark.eval.outcomes.push_subsets)
EVENT_SUBSETS = ("scene_decided", "free", "event/touched_wall", "event/touched_object", "event/fell",
                 "event/toppled", "event/still")
EVENT_TITLES = {"scene_decided": "scene-decided", "free": "free", "event/touched_wall": "touched a wall",
                "event/touched_object": "touched an object", "event/fell": "fell", "event/toppled": "toppled",
                "event/still": "still"}
EVENTS_NOTE = ("Exact (%, mean ± std over runs) on the test pushes of each subset (docs/dataset.md, \"Events\"): "
               "scene-decided (the label differs from the same push on an empty floor) and free (the rest); touched "
               "a wall, touched an object, fell, toppled (a push may be in several); still (the object did not "
               "move). n: the subset's test pushes.")


# ------------------------------------------------------------------------------------------- the runs


@dataclass
class Record:
    """One finished run as the leaderboard sees it."""

    run_id: str
    model: str
    seed: str
    dataset_id: str  # the dataset's content ID (format 3; the file checksum of older formats)
    format_version: str
    source: str
    kind: str  # "network" | "floor" | "ceiling" | "baseline" (another rule) | "submission"
    key: tuple  # the method's identity within a dataset
    label: str  # the method's name in the tables
    held_out: str | None
    metrics: dict  # test/* without the prefix
    held_metrics: dict  # test_held_out/* without the prefix
    params: dict
    start_time: int
    artifact_uri: str
    run_dir: str | None = None
    tags: dict = field(default_factory=dict)  # the run's MLflow tags (code version, hardware, profile, ...)
    wall_s: float | None = None  # the run's wall time, seconds
    predictions: str | None = None  # a committed record's predictions file (benchmark.results)
    record_path: str | None = None  # a committed record's own file
    config: dict | None = None  # a committed record's run config
    protocol: str = ""  # benchmark.train.protocol: "last+mirror", "rule", "submitted", ...
    n_parameters: float | None = None  # a network's trainable parameters as run

    @property
    def variant(self) -> bool:
        """Whether the run departs from its method's registered setting (an ablation or a probe: a network's
        param that differs from its profile, a rule's model_kwargs): such rows go to the variants table."""
        if self.kind == "submission":
            return False
        label = self.label.removesuffix(f" ({LOCAL})")  # a store's run beside committed records (local_records)
        if self.kind != "network":
            return label != self.model
        return label != f"{self.model} · {self.tags.get('forscene.profile') or self.params.get('profile', '')}"


def _paged(client, experiment_ids, query: str):
    token = None
    while True:
        page = client.search_runs(experiment_ids, filter_string=query, max_results=1000, page_token=token,
                                  order_by=["attributes.start_time DESC"])
        yield from page
        token = page.token
        if not token:
            return


@functools.cache
def _model_kind(model: str) -> str:
    try:
        entry = model_entry(model)
    except UnknownModelError:
        return "network"
    if entry.kind != "rule":
        return "network"
    role = entry.description.split(":", 1)[0].strip()  # the registered descriptions start "floor:", "ceiling:"
    return {"ceiling": "ceiling", "floor": "floor", "chance": "floor"}.get(role, "baseline")


@functools.cache
def _profile_defaults(model: str, profile: str) -> dict | None:
    """The comparable params of ``model`` under ``profile`` with no overrides, or None if it cannot be resolved."""

    try:
        return config_params(resolve_config(model, profile))
    except ForSceneError:
        return None


def method_of(model: str, profile: str, params: dict, kind: str) -> tuple[tuple, str]:
    """(the method's key, its label) of a run (see the module docstring)."""

    if kind == "submission":
        return ("submission", model), f"{model} (submission)"
    params = run_params(params)
    if kind in ("floor", "ceiling", "baseline"):  # a rule
        sig = {k: v for k, v in params.items()
               if (k.startswith("model_kwargs.") or k == "train_splits") and k not in PER_SEED_INPUTS}
        defaults = {"train_splits": str(["train"])}
        key: tuple = ("rule", model)
        head = model
    else:
        sig = {k: v for k, v in params.items() if k not in NOT_METHOD}
        defaults = {k: v for k, v in (_profile_defaults(model, profile) or {}).items() if k not in NOT_METHOD}
        key = ("network", model, profile)
        head = f"{model} · {profile}"
        if _profile_defaults(model, profile) is None:
            digest = hashlib.sha256(repr(sorted(sig.items())).encode()).hexdigest()[:6]
            return (*key, tuple(sorted(sig.items()))), f"{head} · config {digest}"
    diffs = [f"{k.removeprefix('model_kwargs.')}={_short(v)}" for k, v in sorted(sig.items()) if defaults.get(k) != v]
    return (*key, tuple(sorted(sig.items()))), head + "".join(f" · {d}" for d in diffs)


def _short(value: str) -> str:
    """A param value as a label shows it: a path by its file name, anything long cut to 12 characters."""
    if "/" in value:
        value = Path(value).name
    return value if len(value) <= 16 else value[:12] + "…"


def collect(uri: str, experiment: str = EXPERIMENT) -> list[Record]:
    """Every finished run with test metrics in the store, newest first."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    out = []
    for r in _paged(client, [exp.experiment_id], "attributes.status = 'FINISHED'"):
        tags, metrics = r.data.tags, r.data.metrics
        if tags.get(SWEEP_PARENT_TAG) == "true" or "test/exact" not in metrics or ("dataset.id" not in tags and "dataset.checksum" not in tags) \
                or "forscene.model" not in tags:
            continue
        model = tags["forscene.model"]
        kind = "submission" if tags.get("forscene.submission") == "true" else _model_kind(model)
        key, label = method_of(model, tags.get("forscene.profile", ""), r.data.params, kind)
        held = r.data.params.get("held_out", "None")
        out.append(Record(
            run_id=r.info.run_id, model=model, seed=tags.get("seed", ""), dataset_id=tags.get("dataset.id") or tags["dataset.checksum"],
            format_version=tags.get("dataset.format_version", "?"), source=tags.get("dataset.source", ""),
            kind=kind, key=key, label=label, held_out=None if held in ("None", "") else held,
            metrics={k[5:]: v for k, v in metrics.items() if k.startswith("test/")},
            held_metrics={k[14:]: v for k, v in metrics.items() if k.startswith("test_held_out/")},
            params=dict(r.data.params), start_time=int(r.info.start_time or 0), artifact_uri=r.info.artifact_uri,
            run_dir=tags.get("forscene.run_dir"), tags=dict(tags), wall_s=metrics.get("wall_s"),
            protocol=protocol_of_run(tags, r.data.params, kind), n_parameters=metrics.get("model/n_parameters")))
    return out


LOCAL = "this store"


def local_records(records: list[Record]) -> list[Record]:
    """A store's runs shown beside committed records: each method a row of its own, ``label (this store)``, so
    that a re-run sits next to the committed row it repeats (with its paired interval) instead of replacing it."""
    from dataclasses import replace

    return [replace(r, key=(*r.key, LOCAL), label=f"{r.label} ({LOCAL})") for r in records]


def newest_per_seed(records: list[Record]) -> list[Record]:
    """The newest run per (dataset, method, held-out category, seed)."""
    best: dict[tuple, Record] = {}
    for r in records:
        k = (r.dataset_id, r.format_version, r.key, r.held_out, r.seed)
        if k not in best or r.start_time > best[k].start_time:
            best[k] = r
    return sorted(best.values(), key=lambda r: (r.dataset_id, r.label, str(r.held_out), r.seed))


# --------------------------------------------------------------------------------------- predictions


def predictions_path(record: Record) -> Path | None:
    """The run's ``predictions/test_predictions.parquet``: in its local artifact store, its run folder, or
    downloaded from a tracking server; None if it has none."""
    from urllib.parse import unquote, urlparse

    if record.predictions:  # a committed record (benchmark.results)
        return Path(record.predictions) if Path(record.predictions).is_file() else None
    rel = Path("predictions") / "test_predictions.parquet"
    candidates = []
    if record.artifact_uri.startswith("file:"):
        candidates.append(Path(unquote(urlparse(record.artifact_uri).path)) / rel)
    elif "://" not in record.artifact_uri:
        candidates.append(Path(record.artifact_uri) / rel)
    if record.run_dir:
        candidates.append(Path(record.run_dir) / rel)
    for c in candidates:
        if c.is_file():
            return c
    try:
        import tempfile

        import mlflow

        return Path(mlflow.artifacts.download_artifacts(artifact_uri=f"{record.artifact_uri}/{rel.as_posix()}",
                                                        dst_path=tempfile.mkdtemp(prefix="forscene-lb-")))
    except Exception:  # noqa: BLE001  (no predictions: the row gets no p-value)
        return None


def exact_by_push(record: Record):
    """Per-push exact correctness of a run, a pandas Series of bool indexed by push_id; None without predictions."""
    import pandas as pd

    path = predictions_path(record)
    if path is None:
        return None
    df = pd.read_parquet(path)
    if not set(LABEL_COLUMNS + PRED_COLUMNS) <= set(df.columns):
        return None
    right = (terminate(df[PRED_COLUMNS].to_numpy(np.int64)) == terminate(df[LABEL_COLUMNS].to_numpy(np.int64))).all(1)
    return pd.Series(right, index=df["push_id"].astype(str).to_numpy())


def seed_share_by_push(records: list[Record]):
    """Each test push scored by the share of ``records`` (a method's seeds) that got it exactly right: a pandas
    Series indexed by push_id (what the paired bootstrap compares); None if a run has no predictions or there is
    no run."""
    import pandas as pd

    per_run = [exact_by_push(r) for r in records]
    if not per_run or any(s is None for s in per_run):
        return None
    return pd.concat(per_run, axis=1).mean(axis=1)


# ------------------------------------------------------------------------------------------- tables


def mean_std(values) -> tuple[float, float]:
    """(mean, std with ddof 1) of the values that are not None / NaN; std NaN for one value, both NaN for none."""
    v = np.asarray([x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))], float)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")


def fmt(mean: float, std: float = float("nan")) -> str:
    """``35.3 ± 0.4`` (percent already), ``35.3`` for one run, ``-`` when missing."""
    if mean is None or math.isnan(mean):
        return "-"
    return f"{mean:.1f}" if std is None or math.isnan(std) else f"{mean:.1f} ± {std:.1f}"


def reference_file():
    """The shipped paper's numbers, ``benchmark/reference.yaml``: package data (``importlib.resources``), so the
    same file in a checkout, an editable install and a wheel."""
    from importlib.resources import files

    return files("benchmark").joinpath(REFERENCE)


def load_reference(path=None) -> dict:
    """The paper's numbers: ``path`` (``--reference``), or the shipped :func:`reference_file`. UserError naming
    the file when it is not there (a wrong ``--reference``, or an install that left out the package data)."""
    import yaml

    source = Path(path) if path else reference_file()
    if not source.is_file():
        why = "no such file" if path else "not installed with the package (package data of benchmark, pyproject.toml)"
        raise UserError(f"the paper's reference numbers {source}: {why}")
    return yaml.safe_load(source.read_text(encoding="utf-8")) or {}


def paper_numbers(reference: dict, model: str, kind: str) -> tuple[float, float]:
    """(the paper's exact accuracy, its edit <= 1) for a model of the same name, NaN where it has none."""
    if kind == "submission":
        return float("nan"), float("nan")
    exact = (reference.get("table1") or {}).get(model, float("nan"))
    edit = (reference.get("table1_relaxed") or {}).get(f"{model}_edit_1", float("nan"))
    return float(exact), float(edit)


@dataclass
class Group:
    """The runs of one dataset: its zoo table and its held-out tables."""

    dataset_id: str  # the dataset's content ID (format 3; the file checksum of older formats)
    format_version: str
    source: str
    records: list[Record]
    zoo: object = None  # pandas DataFrame, one row per method (numbers in percent)
    held_out: dict = field(default_factory=dict)  # method label -> pandas DataFrame (Table 2 layout)
    protocol: str = ""  # the networks' protocol (benchmark.train.protocol); "" when the group has no network
    primary: bool = True  # the dataset's first table (its reference protocol); False: another protocol's
    variants: object = None  # pandas DataFrame: ablations and probes, each against its registered method
    events: object = None  # pandas DataFrame: the main table's rows, exact on each push subset (EVENT_SUBSETS)

    @property
    def name(self) -> str:
        if self.primary:
            return self.dataset_id[:12]
        return f"{self.dataset_id[:12]}-{self.protocol.replace('+', '_')}"

    @property
    def n_test(self) -> int:
        return int(self.records[0].metrics.get("n", 0)) if self.records else 0


def paired_test(base, other, rng_seed: int = 0, n_boot: int | None = None) -> dict | None:
    """The paired bootstrap of ``mean(other) - mean(base)`` over the pushes both per-push Series score
    (:func:`seed_share_by_push`), or None when either is missing or they share no push."""

    if base is None or other is None:
        return None
    common = base.index.intersection(other.index)
    if len(common) == 0:
        return None
    return paired_bootstrap(base.loc[common].to_numpy(float), other.loc[common].to_numpy(float),
                            np.random.default_rng(rng_seed), n_boot or N_BOOT)


def zoo_table(records: list[Record], reference: dict, rng_seed: int = 0, n_boot: int | None = None):
    """One row per method (all-seen runs): mean and std (%) per column, runs, Δ exact to the best and p."""
    import pandas as pd

    by_method: dict[tuple, list[Record]] = {}
    for r in records:
        if r.held_out is None:
            by_method.setdefault(r.key, []).append(r)
    rows, scores = [], {}
    for runs in by_method.values():
        first = runs[0]
        row = {"method": first.label, "model": first.model, "kind": first.kind, "runs": len(runs),
               "seeds": ",".join(sorted({r.seed for r in runs}, key=str)), "run_ids": ",".join(r.run_id for r in runs)}
        for c in COLUMNS:
            row[f"{c}_mean"], row[f"{c}_std"] = mean_std([100.0 * r.metrics.get(c, float("nan")) for r in runs])
        row["paper_exact"], row["paper_edit_1"] = paper_numbers(reference, first.model, first.kind)
        rows.append(row)
        scores[first.label] = seed_share_by_push(runs)
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    df = df.sort_values(["exact_mean", "method"], ascending=[False, True]).reset_index(drop=True)
    candidates = df[(df["kind"] != "ceiling") & df["method"].map(lambda m: scores[m] is not None)]
    df["delta_exact_to_best"], df["p_vs_best"], df["best"] = float("nan"), float("nan"), False
    if len(candidates):
        best = candidates.iloc[0]["method"]
        df.loc[df["method"] == best, "best"] = True
        for i, m in df["method"].items():
            test = None if m == best else paired_test(scores[m], scores[best], rng_seed, n_boot)
            if test is None:
                continue
            df.loc[i, "delta_exact_to_best"] = -100.0 * test["delta"]  # the row minus the best, points
            df.loc[i, "p_vs_best"] = test["p"]
    _delta_to_floor(df, scores, rng_seed, n_boot)
    df["n_parameters"] = [_first([r.n_parameters for r in by_method[k]]) for k in _keys_in_order(df, by_method)]
    df["wall_s_mean"] = [mean_std([r.wall_s for r in by_method[k] if r.wall_s is not None])[0]
                         for k in _keys_in_order(df, by_method)]
    df["hardware"] = [", ".join(sorted({hardware_of(r) for r in by_method[k]})) for k in _keys_in_order(df, by_method)]
    return df


def _keys_in_order(df, by_method: dict) -> list[tuple]:
    label_key = {runs[0].label: k for k, runs in by_method.items()}
    return [label_key[m] for m in df["method"]]


def _first(values):
    values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(values[0]) if values else float("nan")


def hardware_of(record: Record) -> str:
    """The machine of a run in one line: its ``hardware`` tag, or (older records) what its details say."""
    t = record.tags
    if t.get("hardware"):
        return t["hardware"]
    if t.get("hardware.gpu"):
        return f"GPU {t['hardware.gpu']}"
    if t.get("hardware.cpu"):
        return f"CPU {t['hardware.cpu']} x{t.get('hardware.cpu_count', '?')} (torch threads {t.get('hardware.torch_threads', '?')})"
    return "-"


def _delta_to_floor(df, scores: dict, rng_seed: int, n_boot: int | None) -> None:
    """Columns ``floor``, ``delta_to_floor``, ``delta_to_floor_low`` / ``_high``: each row's exact minus the
    strongest floor's (the floor row of highest mean exact), points, with the paired bootstrap's 95% interval over
    the same test pushes (a method's runs averaged per push)."""

    for c in ("delta_to_floor", "delta_to_floor_low", "delta_to_floor_high", "p_vs_floor"):
        df[c] = float("nan")
    df["floor"] = ""
    floors = df[(df["kind"] == "floor") & df["method"].map(lambda m: scores[m] is not None)]
    if floors.empty:
        return
    floor = floors.iloc[0]["method"]  # df is sorted by exact, highest first
    df["floor"] = floor
    for i, m in df["method"].items():
        test = None if m == floor else paired_test(scores[floor], scores[m], rng_seed, n_boot)
        if test is None:
            continue
        df.loc[i, ["delta_to_floor", "delta_to_floor_low", "delta_to_floor_high", "p_vs_floor"]] = (
            100.0 * test["delta"], 100.0 * test["low"], 100.0 * test["high"], test["p"])


def held_out_table(records: list[Record], label: str, reference: dict):
    """The Table 2 layout of one method's held-out runs, or None if it has none (numbers in percent)."""
    import pandas as pd

    runs = [r for r in records if r.label == label]
    held = [r for r in runs if r.held_out is not None]
    if not held:
        return None
    seen = [r for r in runs if r.held_out is None]

    paper = (reference.get("table2_held_out_alexnet") or {}) if runs[0].model == "alexnet" else {}  # AlexNet only
    rows = []
    order = {c: i for i, c in enumerate(PAPER_HELD_OUT)}
    for c in sorted({r.held_out for r in held}, key=lambda c: (order.get(c, len(order)), c)):
        mine = [r for r in held if r.held_out == c]
        row = {"held_out": c, "n_test_held_out": int(mine[0].held_metrics.get("n", mine[0].metrics.get(f"n_cat/{c}", 0))),
               "runs": len(mine), "seen_runs": len(seen)}
        row["full_exact_mean"], row["full_exact_std"] = mean_std([100 * r.metrics["exact"] for r in mine])
        row["full_exact_moving_mean"], row["full_exact_moving_std"] = mean_std(
            [100 * r.metrics.get("exact_moving", float("nan")) for r in mine])
        row["held_out_exact_mean"], row["held_out_exact_std"] = mean_std(
            [100 * r.held_metrics.get("exact", float("nan")) for r in mine])
        row["seen_exact_mean"], row["seen_exact_std"] = mean_std(
            [100 * r.metrics.get(f"exact_cat/{c}", float("nan")) for r in seen])
        row["drop_mean"] = row["seen_exact_mean"] - row["held_out_exact_mean"]
        row["paper_exact"] = float(paper.get(c, float("nan")))
        rows.append(row)
    df = pd.DataFrame(rows)
    avg = {"held_out": "average", "runs": int(df["runs"].sum()), "seen_runs": len(seen),
           "n_test_held_out": int(df["n_test_held_out"].sum()),
           "paper_exact": float(paper.get("average", float("nan")))}
    for m in ("full_exact", "full_exact_moving", "held_out_exact", "seen_exact"):
        avg[f"{m}_mean"], avg[f"{m}_std"] = float(df[f"{m}_mean"].mean()), float("nan")
    avg["drop_mean"] = float(df["drop_mean"].mean())
    all_seen = {"held_out": "all categories seen", "runs": len(seen), "seen_runs": len(seen),
                "paper_exact": float(paper.get("all_categories_seen", float("nan")))}
    all_seen["full_exact_mean"], all_seen["full_exact_std"] = mean_std([100 * r.metrics["exact"] for r in seen])
    all_seen["full_exact_moving_mean"], all_seen["full_exact_moving_std"] = mean_std(
        [100 * r.metrics.get("exact_moving", float("nan")) for r in seen])
    df = pd.concat([df, pd.DataFrame([avg, all_seen])], ignore_index=True)
    df.insert(0, "method", label)
    return df


def build(records: list[Record], reference: dict, n_boot: int | None = None) -> list[Group]:
    """The groups, current format first: one per dataset ID and format version, and within a dataset one per
    networks' protocol (the reference protocol first; rules and submissions sit in each). In each group the
    main table holds the registered methods; ablations and probes (``Record.variant``) go to its variants table."""

    records = newest_per_seed(records)
    datasets: dict[tuple, list[Record]] = {}
    for r in records:
        datasets.setdefault((r.dataset_id, r.format_version), []).append(r)
    out = []
    for (identity, version), recs in sorted(datasets.items(),
                                            key=lambda kv: (kv[0][1] != FORMAT_VERSION, -len(kv[1]), kv[0])):
        own = [r for r in recs if r.kind == "network" and r.protocol not in JOINS_ANY]  # a protocol of its own
        shared = [r for r in recs if r not in own]
        counts = {p: sum(r.protocol == p for r in own) for p in {r.protocol for r in own}}
        protocols = sorted(counts, key=lambda p: (p != REFERENCE_PROTOCOL, -counts[p], p)) or [""]
        for i, protocol in enumerate(protocols):
            members = shared + [r for r in own if r.protocol == protocol]
            main = [r for r in members if not r.variant]
            g = Group(identity, version, recs[0].source, members, protocol=protocol, primary=i == 0)
            g.zoo = zoo_table(main, reference, n_boot=n_boot)
            g.variants = variants_table([r for r in members if r.variant], main, n_boot=n_boot)
            g.events = events_table(main, g.zoo)
            for label in sorted({r.label for r in main if r.held_out is not None}):
                g.held_out[label] = held_out_table(main, label, reference)
            out.append(g)
    return out


def base_label(record: Record) -> str:
    """The label of the registered method a variant departs from."""
    if record.kind == "network":
        return f"{record.model} · {record.tags.get('forscene.profile') or record.params.get('profile', '')}"
    return record.model


def variants_table(variants: list[Record], main: list[Record], rng_seed: int = 0, n_boot: int | None = None):
    """Ablations and probes, one row per variant (all-seen runs): exact, expected and scene-decided exact (mean ±
    std %), and the difference in exact to its registered method on the same pushes with the paired bootstrap's
    95% interval (``-`` where that method has no runs here)."""
    import pandas as pd

    by_label: dict[str, list[Record]] = {}
    for r in variants:
        if r.held_out is None:
            by_label.setdefault(r.label, []).append(r)
    bases: dict[str, list[Record]] = {}
    for r in main:
        if r.held_out is None:
            bases.setdefault(r.label, []).append(r)
    rows = []
    for label, runs in sorted(by_label.items()):
        base = base_label(runs[0])
        row = {"method": label, "base": base, "kind": runs[0].kind, "runs": len(runs),
               "seeds": ",".join(sorted({r.seed for r in runs}, key=str))}
        for c in ("exact", "expected_exact", "scene_decided/exact"):
            row[f"{c}_mean"], row[f"{c}_std"] = mean_std([100.0 * r.metrics.get(c, float("nan")) for r in runs])
        row["delta_to_base"] = row["delta_to_base_low"] = row["delta_to_base_high"] = float("nan")
        t = paired_test(seed_share_by_push(bases.get(base, [])), seed_share_by_push(runs), rng_seed, n_boot)
        if t is not None:
            row["delta_to_base"], row["delta_to_base_low"], row["delta_to_base_high"] = (
                100.0 * t["delta"], 100.0 * t["low"], 100.0 * t["high"])
        rows.append(row)
    return pd.DataFrame(rows)


def events_table(records: list[Record], zoo):
    """Exact accuracy per push subset (``EVENT_SUBSETS``), one row per row of the main table ``zoo`` and in its
    order (all-seen runs): mean and std (%) over the runs of ``<subset>/exact`` and the subset's test pushes
    (``<subset>/n``, the most common value among the runs). Empty when no run has a subset's metrics (a dataset
    before format 3)."""
    import pandas as pd

    if zoo is None or zoo.empty:
        return pd.DataFrame()
    by_label: dict[str, list[Record]] = {}
    for r in records:
        if r.held_out is None:
            by_label.setdefault(r.label, []).append(r)
    present = [s for s in EVENT_SUBSETS if any(f"{s}/exact" in r.metrics for r in records)]
    if not present:
        return pd.DataFrame()
    rows = []
    for _, z in zoo.iterrows():
        runs = by_label.get(z["method"], [])
        row = {"method": z["method"], "kind": z["kind"], "runs": len(runs)}
        for s in present:
            counts = [int(r.metrics[f"{s}/n"]) for r in runs if not math.isnan(r.metrics.get(f"{s}/n", float("nan")))]
            row[f"{s}/n"] = max(set(counts), key=lambda c: (counts.count(c), c)) if counts else float("nan")
            row[f"{s}/exact_mean"], row[f"{s}/exact_std"] = mean_std(
                [100.0 * r.metrics.get(f"{s}/exact", float("nan")) for r in runs])
        rows.append(row)
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------- writing


def _p_text(row) -> str:
    if row.get("best"):
        return "best"
    p = row.get("p_vs_best", float("nan"))
    if p is None or math.isnan(p):
        return "-"
    return f"{p:.4f}" + (" *" if p < ALPHA else "")


def zoo_display(df):
    """The zoo table as printed: strings, one column per number (paper beside both exact readings)."""
    import pandas as pd

    rows = []
    for _, r in df.iterrows():
        rows.append({
            "method": r["method"], "kind": r["kind"], "runs": int(r["runs"]),
            "exact": fmt(r["exact_mean"], r["exact_std"]), "exact_moving": fmt(r["exact_moving_mean"], r["exact_moving_std"]),
            "paper ¹": fmt(r["paper_exact"]),
            "edit ≤ 1": fmt(r["edit_1_mean"], r["edit_1_std"]), "paper edit ≤ 1 ¹": fmt(r["paper_edit_1"]),
            "k-nearest 1": fmt(r["knear_1_mean"], r["knear_1_std"]),
            "expected ³": fmt(r["expected_exact_mean"], r["expected_exact_std"]),
            "normalised ³": fmt(r["normalised_exact_mean"], r["normalised_exact_std"]),
            "exact, scene-decided ³": fmt(r["scene_decided/exact_mean"], r["scene_decided/exact_std"]),
            f"Δ exact to {r.get('floor') or 'floor'} [95%] ²": _delta_text(r, "delta_to_floor",
                                                                          "floor" if r["method"] == r.get("floor") else "-"),
            "parameters": "-" if pd.isna(r.get("n_parameters")) else f"{r['n_parameters'] / 1e6:.2f}M",
            "run time": _duration(r.get("wall_s_mean")),
            "hardware": r.get("hardware") or "-",
        })
    return pd.DataFrame(rows)


def _delta_text(row, key: str, empty: str = "-") -> str:
    d = row.get(key, float("nan"))
    if d is None or (isinstance(d, float) and math.isnan(d)):
        return empty
    lo, hi = row[f"{key}_low"], row[f"{key}_high"]
    return f"{round(d, 1) + 0.0:+.1f} [{round(lo, 1) + 0.0:+.1f}, {round(hi, 1) + 0.0:+.1f}]"


def _duration(seconds) -> str:
    if seconds is None or (isinstance(seconds, float) and math.isnan(seconds)):
        return "-"
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


HEADLINE_START = "<!-- headline table: generated by `forscene-bench leaderboard --readme`; do not edit -->"
HEADLINE_END = "<!-- end of headline table -->"


def headline_display(df):
    """The README's short form of a zoo table: the numbers a reader compares first."""
    import pandas as pd

    return pd.DataFrame([{
        "method": r["method"].removesuffix(" · quick"), "kind": r["kind"], "runs": int(r["runs"]),
        "exact": fmt(r["exact_mean"], r["exact_std"]),
        "expected": fmt(r["expected_exact_mean"], r["expected_exact_std"]),
        "exact, scene-decided": fmt(r["scene_decided/exact_mean"], r["scene_decided/exact_std"]),
        f"Δ exact to {r.get('floor') or 'floor'} [95%]": _delta_text(r, "delta_to_floor",
                                                                     "floor" if r["method"] == r.get("floor") else "-"),
        "paper": fmt(r["paper_exact"])} for _, r in df.iterrows()])


def headline_text(groups: list[Group], source: str) -> str:
    """The README block: the first group's table (the current format's largest dataset, its reference protocol)."""
    if not groups or groups[0].zoo is None or groups[0].zoo.empty:
        return f"{HEADLINE_START}\nNo results yet.\n{HEADLINE_END}"
    g = groups[0]
    protocol = f", networks tested by protocol `{g.protocol}`" if g.protocol else ""
    return "\n".join([
        HEADLINE_START,
        f"Test %, mean ± std over seeds, on dataset `{g.dataset_id[:12]}` ({g.n_test:,} test pushes{protocol}); "
        f"from `{source}`. Every column: `leaderboards/default/leaderboard.md`.", "",
        markdown_table(headline_display(g.zoo)), HEADLINE_END])


def update_readme(path, block: str) -> Path:
    """Replace the headline block of the Markdown file ``path`` (between its two marker lines) with ``block``."""

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise UserError(f"--readme {path}: unreadable ({e.strerror or e})") from None
    start, end = text.find(HEADLINE_START), text.find(HEADLINE_END)
    if start < 0 or end < start:
        raise UserError(f"--readme {path}: no headline block (a line {HEADLINE_START!r} and, after it, "
                        f"{HEADLINE_END!r}) to replace")
    return write_text(path, text[:start] + block + text[end + len(HEADLINE_END):])


def events_display(df):
    """The events table as printed: one column per subset, its test pushes in the heading."""
    import pandas as pd

    subsets = [s for s in EVENT_SUBSETS if f"{s}/exact_mean" in df.columns]
    counts = {s: df[f"{s}/n"].dropna() for s in subsets}
    heads = {s: f"{EVENT_TITLES[s]} (n={int(counts[s].max()):,})" if len(counts[s]) else EVENT_TITLES[s]
             for s in subsets}
    return pd.DataFrame([{"method": r["method"], "kind": r["kind"], "runs": int(r["runs"]),
                          **{heads[s]: fmt(r[f"{s}/exact_mean"], r[f"{s}/exact_std"]) for s in subsets}}
                         for _, r in df.iterrows()])


def variants_display(df):
    """The variants table as printed."""
    import pandas as pd

    return pd.DataFrame([{
        "variant": r["method"], "of": r["base"], "runs": int(r["runs"]),
        "exact": fmt(r["exact_mean"], r["exact_std"]), "expected ³": fmt(r["expected_exact_mean"], r["expected_exact_std"]),
        "exact, scene-decided ³": fmt(r["scene_decided/exact_mean"], r["scene_decided/exact_std"]),
        "Δ exact to its method [95%] ²": _delta_text(r, "delta_to_base")} for _, r in df.iterrows()])


def floor_margins(records: list[Record], floor: str = "force_direction"):
    """Issue 8's bar, per network method: does it beat the rule ``floor`` on test exact by more than its seed spread?

    One row per method of kind ``network`` (all-seen runs, the newest per seed): ``runs``, the per-seed test
    exact (%, in seed order), their mean and std (ddof 1), the floor's mean over its runs, ``margin`` = mean -
    floor and ``clears`` = margin > std (False with one run: no spread to beat). Empty if the floor has no run."""
    import pandas as pd

    current = [r for r in newest_per_seed(records) if r.held_out is None]
    floor_exact = [100.0 * r.metrics["exact"] for r in current if r.model == floor and r.kind != "network"]
    if not floor_exact:
        return pd.DataFrame()
    floor_mean = float(np.mean(floor_exact))
    by_method: dict[tuple, list[Record]] = {}
    for r in current:
        if r.kind == "network":
            by_method.setdefault(r.key, []).append(r)
    rows = []
    for runs in by_method.values():
        runs = sorted(runs, key=lambda r: int(r.seed) if str(r.seed).lstrip("-").isdigit() else 0)
        exact = [100.0 * r.metrics["exact"] for r in runs]
        mean, std = mean_std(exact)
        margin = mean - floor_mean
        rows.append({"method": runs[0].label, "runs": len(runs), "seeds": ",".join(r.seed for r in runs),
                     "exact_by_seed": exact, "exact_mean": mean, "exact_std": std, "floor": floor,
                     "floor_mean": floor_mean, "margin": margin,
                     "clears": bool(len(runs) > 1 and margin > std)})
    return pd.DataFrame(rows).sort_values(["margin", "method"], ascending=[False, True]).reset_index(drop=True)


def floor_margins_display(df):
    """:func:`floor_margins` as printed: strings."""
    import pandas as pd

    return pd.DataFrame([{
        "method": r["method"], "seeds": r["seeds"], "test exact by seed": " / ".join(f"{v:.1f}" for v in r["exact_by_seed"]),
        "mean ± std": fmt(r["exact_mean"], r["exact_std"]), f"Δ to `{r['floor']}` ({r['floor_mean']:.2f})": f"{r['margin']:+.2f}",
        "Δ > std": "yes" if r["clears"] else "**no**"} for _, r in df.iterrows()])


def held_out_display(df):
    import pandas as pd

    rows = []
    for _, r in df.iterrows():
        rows.append({
            "held-out category": r["held_out"], "its test pushes": int(r["n_test_held_out"]) if not pd.isna(r["n_test_held_out"]) else "-",
            "runs": int(r["runs"]),
            "full test: exact": fmt(r["full_exact_mean"], r["full_exact_std"]),
            "full test: exact_moving": fmt(r["full_exact_moving_mean"], r["full_exact_moving_std"]),
            "paper (full test) ¹": fmt(r["paper_exact"]),
            "its pushes: held out": fmt(r.get("held_out_exact_mean", float("nan")), r.get("held_out_exact_std", float("nan"))),
            "its pushes: all seen": fmt(r.get("seen_exact_mean", float("nan")), r.get("seen_exact_std", float("nan"))),
            "drop": "-" if pd.isna(r.get("drop_mean")) else f"{round(r['drop_mean'], 1) + 0.0:+.1f}",  # seen - held out
        })
    return pd.DataFrame(rows)


def markdown_table(df) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(f"`{v}`" if c == "method" and i == 0 else str(v) for i, (c, v) in enumerate(row.items()))
              + " |" for _, row in df.iterrows()]
    return "\n".join(lines)


def _footnotes(reference: dict) -> list[str]:
    """The notes under the tables, one paragraph each."""
    readings = reference.get("readings") or {}
    lines = [(f"¹ The paper's number on its own dataset ({reference.get('dataset', 'the paper’s')}): another "
              "dataset, never averaged or ranked with ours.")]
    if readings:
        lines[0] += " It is printed beside both of our readings, and we claim neither."
        lines += [f"Reading `{k}`: {' '.join(str(v).split())}" for k, v in readings.items()]
    lines.append("² The row's mean exact minus the strongest floor's (the rule of highest exact: what the force alone "
                 "gives), points, and its 95% interval by a paired bootstrap of per-push exact correctness (a "
                 "method's runs averaged per push) on the same test pushes, 10,000 resamples. An interval that "
                 "holds 0 is no difference. In the variants table the same against the registered method the "
                 "variant departs from. `leaderboard.csv` also has each row against the best row (`p_vs_best`).")
    lines.append("³ Format 3 datasets: `expected` is the share of the predicted sequence among each test push's "
                 "re-simulations under the perception-limit noise, `normalised` that over `ceiling_exact` (the best "
                 "any predictor can do), `exact, scene-decided` exact on the pushes whose label differs from their "
                 "free-space label (docs/dataset.md). `-` on older datasets.")
    lines.append("Held-out tables: drop = its test pushes' exact when every category is seen minus when it is held out.")
    return lines


def _group_heading(g: Group) -> str:
    protocol = f", networks' protocol `{g.protocol}`" if g.protocol else ""
    other = "" if g.primary else " — another protocol: not comparable with the table above"
    return (f"Dataset `{g.dataset_id[:12]}` ({g.format_version}, {g.source or 'unknown source'}, {g.n_test:,} test "
            f"pushes, {len(g.records)} runs{protocol}){other}")


def _page_table(df, title: str = "", note: str = "", classes=None, links=None) -> dict:
    """A displayed table for the page template: columns, rows of cells, a CSS class and a link per row."""
    rows = []
    for i, (_, r) in enumerate(df.iterrows()):
        rows.append({"cells": [str(v).replace("`", "") for v in r.tolist()],
                     "cls": (classes or [""] * len(df))[i], "link": (links or [None] * len(df))[i]})
    return {"title": title, "note": note, "columns": list(df.columns), "rows": rows}


def _run_link(uri: str, zoo_row) -> str | None:
    """The MLflow UI page of a row's first run when the store is a tracking server (http / https)."""
    if not uri.startswith(("http://", "https://")) or not zoo_row.get("run_ids"):
        return None
    return f"{uri.rstrip('/')}/#/experiments/0/runs/{str(zoo_row['run_ids']).split(',')[0]}"


def render_page(pages: list[dict], reference: dict, source: str) -> str:
    """leaderboard.html from its Jinja2 template (``benchmark/leaderboard.html.j2``, package data)."""
    from importlib.resources import files

    import jinja2

    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    template = env.from_string((files("benchmark") / "leaderboard.html.j2").read_text(encoding="utf-8"))
    return template.render(groups=pages, notes=_footnotes(reference), source=source)


def write_outputs(groups: list[Group], out_dir, reference: dict, uri: str) -> list[Path]:
    """leaderboard.md / .csv / .html, headline.md, held_out.csv, events.md / .csv and plots/*.png in ``out_dir``;
    the paths written."""
    import pandas as pd

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    md = ["# Leaderboard", "",
          (f"Generated by `forscene-bench leaderboard` from `{_public_uri(uri)}`. Test %, mean ± std over runs "
           "(seeds); one table per dataset (content ID and format version) and protocol: numbers of two datasets "
           "are never mixed."), ""]
    pages = []
    csv_rows, held_rows, event_rows = [], [], []
    events_md = ["# Exact accuracy per event", "", EVENTS_NOTE + " Every other column: `leaderboard.md`.", ""]
    deprecated_started = False
    for g in groups:
        page = {"name": g.name, "heading": _group_heading(g).replace("`", ""), "tables": [], "plots": [],
                "deprecated_start": False}
        if g.format_version != FORMAT_VERSION and not deprecated_started:
            deprecated_started = page["deprecated_start"] = True
            md += ["# Deprecated dataset versions", "",
                   f"Runs on a superseded format (not {FORMAT_VERSION}), kept apart from the current tables.", ""]
        md += [f"## {_group_heading(g)}", ""]
        if g.zoo is not None and not g.zoo.empty:
            shown = zoo_display(g.zoo)
            md += [markdown_table(shown), ""]
            classes = [("best " if r.get("best") else "") + (r["kind"] if r["kind"] in ("floor", "ceiling") else "")
                       for _, r in g.zoo.iterrows()]
            page["tables"].append(_page_table(shown, classes=classes,
                                              links=[_run_link(uri, r) for _, r in g.zoo.iterrows()]))
            z = g.zoo.copy()
            z.insert(0, "dataset_id", g.dataset_id)
            z.insert(1, "format_version", g.format_version)
            z.insert(2, "source", g.source)
            z.insert(3, "protocol", g.protocol)
            csv_rows.append(z)
        if g.events is not None and not g.events.empty:
            shown = events_display(g.events)
            md += ["### Per event", "", EVENTS_NOTE, "", markdown_table(shown), ""]
            events_md += [f"## {_group_heading(g)}", "", markdown_table(shown), ""]
            page["tables"].append(_page_table(shown, "Per event", EVENTS_NOTE, classes=[
                r["kind"] if r["kind"] in ("floor", "ceiling") else "" for _, r in g.events.iterrows()]))
            e = g.events.copy()
            for i, (k, v) in enumerate((("dataset_id", g.dataset_id), ("format_version", g.format_version),
                                        ("source", g.source), ("protocol", g.protocol))):
                e.insert(i, k, v)
            event_rows.append(e)
        if g.variants is not None and not g.variants.empty:
            shown = variants_display(g.variants)
            note = "Runs that depart from a registered method's setting; never ranked with the table above."
            md += ["### Ablations and probes", "", note, "", markdown_table(shown), ""]
            page["tables"].append(_page_table(shown, "Ablations and probes", note))
        plots = write_plots(g, out_dir / "plots")
        for label, df in g.held_out.items():
            md += [f"### Held-out categories (the paper's Table 2): `{label}`", "", markdown_table(held_out_display(df)), ""]
            page["tables"].append(_page_table(held_out_display(df), f"Held-out categories (Table 2): {label}"))
            h = df.copy()
            h.insert(0, "dataset_id", g.dataset_id)
            h.insert(1, "format_version", g.format_version)
            held_rows.append(h)
        md += [f"![{p.stem}](plots/{p.name})" for p in plots] + [""]
        page["plots"] = [p.name for p in plots]
        pages.append(page)
        written += plots
    if not groups:
        md += ["No finished runs with test metrics in this store.", ""]
    md += [line for note in _footnotes(reference) for line in (note, "")]
    written.append(write_text(out_dir / "leaderboard.md", "\n".join(md)))
    written.append(write_text(out_dir / "headline.md", headline_text(groups, _public_uri(uri)) + "\n"))
    written.append(write_text(out_dir / "leaderboard.html", render_page(pages, reference, _public_uri(uri))))
    zoo_csv = pd.concat(csv_rows, ignore_index=True) if csv_rows else pd.DataFrame()
    held_csv = pd.concat(held_rows, ignore_index=True) if held_rows else pd.DataFrame()
    written.append(write_text(out_dir / "leaderboard.csv", zoo_csv.to_csv(index=False, float_format="%.4f")))
    written.append(write_text(out_dir / "held_out.csv", held_csv.to_csv(index=False, float_format="%.4f")))
    if not event_rows:
        events_md += ["No run with per-event metrics (format 3 datasets) in this store.", ""]
    events_csv = pd.concat(event_rows, ignore_index=True) if event_rows else pd.DataFrame()
    written.append(write_text(out_dir / "events.md", "\n".join(events_md)))
    written.append(write_text(out_dir / "events.csv", events_csv.to_csv(index=False, float_format="%.4f")))
    return written


def _public_uri(uri: str) -> str:
    """The store as written in the page: a local SQLite path relative to the current folder when inside it."""
    if uri.startswith("sqlite:///"):
        try:
            return "sqlite:///" + str(Path(uri[len("sqlite:///"):]).resolve().relative_to(Path.cwd().resolve()))
        except ValueError:
            return uri
    return uri


# --------------------------------------------------------------------------------------------- plots


def write_plots(g: Group, folder) -> list[Path]:
    """Bars with error bars (exact, exact_moving per method), the relaxed criteria of every method overlaid
    (k-nearest and edit distance), and per held-out method its per-category bars."""

    if g.zoo is None or g.zoo.empty:
        return []
    plt = _plt()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    z = g.zoo
    paths = []

    fig, ax = plt.subplots(figsize=(9.0, min(0.45 * len(z) + 1.6, 12.0)), dpi=120)  # bounded: at most 1,440 px
    y = np.arange(len(z))
    for j, (c, colour) in enumerate((("exact", "tab:blue"), ("exact_moving", "tab:orange"))):
        ax.barh(y + (j - 0.5) * 0.38, z[f"{c}_mean"], height=0.38, xerr=z[f"{c}_std"].fillna(0), color=colour,
                label=c, capsize=2)
    ax.set_yticks(y, z["method"], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("test sequences correct (%)")
    ax.set_xlim(0, 100)
    ax.set_title(f"dataset {g.name}: mean ± std over runs", fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    paths.append(_save(plt, fig, folder / f"{g.name}_bars.png"))

    curves = _relaxed(g)
    tab20 = plt.get_cmap("tab20").colors
    colours = tab20[0::2] + tab20[1::2]  # the dark ten first: the first ten curves never share a hue
    legend_rows = math.ceil(len(curves) / 3)
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.0 + 0.18 * legend_rows), dpi=120)
    for ax, (key, ks, xlabel) in zip(axes, (("knear", KNEAR_KS, "k (nearest directions counted as right)"),
                                            ("edit", EDIT_KS, "k (edit distance)"))):
        for i, (label, (mean, std)) in enumerate(curves.items()):  # 20 colours, then dashed: no two curves alike
            ax.errorbar(ks, [mean[f"{key}_{k}"] for k in ks], yerr=[std[f"{key}_{k}"] for k in ks], marker="o",
                        markersize=3, capsize=2, label=label, color=colours[i % len(colours)],
                        linestyle="-" if i < len(colours) else "--")
        ax.set_xticks(list(ks))
        ax.set_xlabel(xlabel)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("test sequences correct (%)")
    axes[0].set_title("(a) k-nearest directions", fontsize=9)
    axes[1].set_title("(b) edit distance ≤ k", fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()  # below both panels, never over a curve
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=6, frameon=False)
    fig.tight_layout(rect=(0, 0.18 * legend_rows / (4.0 + 0.18 * legend_rows) + 0.02, 1, 1))
    paths.append(_save(plt, fig, folder / f"{g.name}_relaxed.png"))

    for i, (label, df) in enumerate(g.held_out.items()):
        cats = df[~df["held_out"].isin(["average", "all categories seen"])]
        fig, ax = plt.subplots(figsize=(max(5.0, 0.6 * len(cats) + 2), 3.6), dpi=120)
        x = np.arange(len(cats))
        for j, (col, name) in enumerate((("full_exact", "full test, held out"), ("held_out_exact", "its pushes, held out"),
                                         ("seen_exact", "its pushes, all seen"))):
            ax.bar(x + (j - 1) * 0.27, cats[f"{col}_mean"], width=0.27, yerr=cats[f"{col}_std"].fillna(0), capsize=2,
                   label=name)
        ax.set_xticks(x, cats["held_out"], rotation=30, ha="right", fontsize=7)
        ax.set_ylabel("test exact (%)")
        ax.set_title(f"held-out categories: {label}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        slug = "".join(ch if ch.isalnum() else "_" for ch in label).strip("_")
        paths.append(_save(plt, fig, folder / f"{g.name}_held_out_{slug}.png"))
    return paths


def _relaxed(g: Group) -> dict:
    """label -> ({knear_k / edit_k: mean %}, {...: std %}) of each all-seen method."""

    keys = [f"knear_{k}" for k in KNEAR_KS] + [f"edit_{k}" for k in EDIT_KS]
    out = {}
    for label in g.zoo["method"]:
        runs = [r for r in g.records if r.label == label and r.held_out is None]
        stats = {k: mean_std([100 * r.metrics.get(k, float("nan")) for r in runs]) for k in keys}
        out[label] = ({k: v[0] for k, v in stats.items()}, {k: (0.0 if math.isnan(v[1]) else v[1]) for k, v in stats.items()})
    return out


# --------------------------------------------------------------------------------------------- check


def read_expected(expected_csv):
    """The expected-numbers file as a DataFrame, every row checked (UserError naming the file, line and field):
    read before any output is written."""
    import pandas as pd

    path = Path(expected_csv)
    try:
        exp = pd.read_csv(path, dtype={"dataset": str, "method": str, "held_out": str, "metric": str}, keep_default_na=False)
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: unreadable expected-numbers file ({e})") from None
    need = ["dataset", "method", "held_out", "metric", "expected", "tolerance"]
    missing = [c for c in need if c not in exp.columns]
    if missing:
        raise UserError(f"{path}: missing columns {missing}; expected {', '.join(need)}")
    if exp.empty:
        raise UserError(f"{path}: no expected numbers (a header and no rows): a check of nothing cannot pass")
    for i, row in exp.iterrows():
        where = f"{path.name} line {i + 2}"
        try:
            expected, tol = float(row["expected"]), float(row["tolerance"])
        except ValueError:
            raise UserError(f"{where}: expected and tolerance must be numbers") from None
        if not (math.isfinite(expected) and math.isfinite(tol) and tol >= 0):
            raise UserError(f"{where}: expected must be a finite number and tolerance a finite number >= 0, got "
                            f"{row['expected']!r} and {row['tolerance']!r}")
        if not str(row["dataset"]).strip():
            raise UserError(f"{where}: field 'dataset' is empty (a dataset ID prefix, e.g. 3bf7692f6666)")
        if not str(row["method"]).strip():
            raise UserError(f"{where}: field 'method' is empty (a leaderboard row, e.g. force_lookup)")
        metrics = HELD_OUT_METRICS if str(row["held_out"]).strip() else COLUMNS
        if row["metric"] not in metrics:
            raise UserError(f"{where}: unknown metric {row['metric']!r} for a "
                            f"{'held-out' if metrics is HELD_OUT_METRICS else 'main'} table row; one of "
                            f"{', '.join(metrics)}")
    return exp


def check(groups: list[Group], expected_csv) -> list[str]:
    """Failures of the tables against an expected-numbers file (empty: all within tolerance)."""
    path = Path(expected_csv)
    exp = read_expected(path)
    failures = []
    for i, row in exp.iterrows():
        where = f"{path.name} line {i + 2}: {row['method']}" + (f" held out {row['held_out']}" if row["held_out"] else "") \
                + f" {row['metric']} on dataset {row['dataset']}"
        expected, tol = float(row["expected"]), float(row["tolerance"])
        matches = [g for g in groups if g.primary and g.dataset_id.startswith(str(row["dataset"]))]
        if len(matches) != 1:
            failures.append(f"{where}: {'no' if not matches else 'more than one'} dataset in the store matches")
            continue
        value = _lookup(matches[0], row["method"], row["held_out"] or None, row["metric"])
        if value is None or math.isnan(value):
            failures.append(f"{where}: missing from the leaderboard (expected {expected:.2f})")
        elif value < expected - tol:
            failures.append(f"{where}: {value:.2f} < expected {expected:.2f} - tolerance {tol:g} (regression)")
        elif value > expected + tol:
            failures.append(f"{where}: {value:.2f} > expected {expected:.2f} + tolerance {tol:g} "
                            "(changed: a real improvement updates the expected file; a leak does not)")
    return failures


def _lookup(g: Group, method: str, held_out: str | None, metric: str) -> float | None:
    if held_out is None:
        if g.zoo is None or g.zoo.empty or metric not in COLUMNS:
            return None
        rows = g.zoo[g.zoo["method"] == method]
        return None if rows.empty else float(rows.iloc[0][f"{metric}_mean"])
    df = g.held_out.get(method)
    if df is None or metric not in HELD_OUT_METRICS:
        return None
    rows = df[df["held_out"] == held_out]
    return None if rows.empty else float(rows.iloc[0][f"{metric}_mean"])


# ----------------------------------------------------------------------------------------------- all


def make_leaderboard(uri: str, out_dir, *, reference_path=None, log: bool = True, n_boot: int | None = None,
                     dataset_id: str | None = None, records: list[Record] | None = None):
    """Read the store (or take ``records``: committed results, ``benchmark.results``), build the groups, write the
    outputs and (``log``) record them as an MLflow run. ``dataset_id``: only the runs of that dataset. Returns
    (groups, written paths, leaderboard run id or None)."""
    reference = load_reference(reference_path)
    records = [r for r in (collect(uri) if records is None else records)
               if dataset_id is None or r.dataset_id == dataset_id]
    groups = build(records, reference, n_boot=n_boot)
    written = write_outputs(groups, out_dir, reference, uri)
    run_id = None
    if log:
        from benchmark.tracking import Tracker

        tracker = Tracker(uri, experiment=LEADERBOARD_EXPERIMENT)
        run_id = tracker.start(run_name="leaderboard", tags={
            "leaderboard.datasets": ",".join(g.name for g in groups),
            "leaderboard.runs": sum(len(g.records) for g in groups)})
        for p in written:
            tracker.log_artifact(p, "leaderboard/plots" if p.parent.name == "plots" else "leaderboard")
        tracker.end("FINISHED")
    return groups, written, run_id
