"""Sweeps: many configurations of ``forscene-bench run``, one after another, each run a child of one sweep.

Run one configuration is a plain function, :func:`run_one` (a config in, a run id out), so a local loop (this
module's :func:`run_sweep`), a process pool or a Ray task all call the same thing. It first looks in the
MLflow store for a run of the same configuration on the same dataset:

* a FINISHED one: nothing is run, its id is returned ("skipped");
* an unfinished one (RUNNING, FAILED or KILLED: a killed sweep), newest first: a network continues from its
  ``last.ckpt`` (``run_experiment(resume=run_id)``, which ends with the weights of an uninterrupted run); a
  rule, or a network killed before its first checkpoint, starts again ("resumed" / "ran");
* none: a new run ("ran").

"The same configuration" is the run's MLflow params (the flat run config, ``train.config.flat_params``) equal
to the config's, except the dataset path and ``verify`` (for a rule: only its model, seed, ``model_kwargs``,
``train_splits`` and ``held_out``, :func:`identity`), and the run's ``dataset.checksum`` tag equal to the
dataset's: the dataset is matched by content, not by folder. A param a run lacks (a config key added after it
was made, such as ``held_out``) counts as that key's default. The config is first resolved as a new run resolves
it before it exists (:func:`resolved_config`): a run records what it read, not what it was given, so a nearest
neighbour's ``features_from`` (unset, a run id or a path) is compared as the feature checkpoint it names (and its
run id, ``features_run``), and a ``_depth`` network's ``depth=predicted`` as the depth run it reads
(``depth_model``): a finished run is skipped when it read the same, and run again when those would now differ
(another ``features_from``, a newer depth run).

A sweep is a parent MLflow run (tag ``forscene.sweep_parent``) whose id is a hash of what the sweep is (kind,
models, seeds, categories, profile, overrides, dataset checksum), so running the same command again reopens
the same parent. Each child gets the tags ``forscene.sweep_id`` and ``mlflow.parentRunId`` (the MLflow UI nests
it under the parent); a child found finished from another sweep keeps its own. The parent's artifact
``sweep.json`` lists every child with its model, seed, held-out category and what happened to it.

Held-out sweeps (the paper's Table 2, :func:`held_out_configs`): for each category c, a run whose training and
validation pushes leave out every push of category exactly c (run-config key ``held_out``,
``inputs.config.seen_pushes``), tested on the whole test split and on c's test pushes (``test_held_out/*``),
plus one run with every category seen. A category with no test pushes, or none in training, is named and
skipped.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

from benchmark import console
from benchmark.data.format import dataset_key, load_manifest, load_pushes
from benchmark.errors import CheckpointError
from benchmark.registry import model_entry
from benchmark.signals import Interrupted
from benchmark.train.config import RunConfig, flat_params, resolve_config

PAPER_HELD_OUT = ("chair", "table", "desk", "pillow", "sofa_chair", "sofa", "bed", "box", "garbage_bin", "shelf")
IGNORED_PARAMS = ("data", "verify")  # params that do not make a configuration different
COUNT_PARAMS = ("n_train", "n_val", "n_test", "n_test_held_out")  # params a run logs beside its config
RULE_KEYS = ("model", "seed", "train_splits", "held_out")  # with model_kwargs.*: all that a rule's run depends on
UNFINISHED = ("RUNNING", "FAILED", "KILLED")
SWEEP_PARENT_TAG = "forscene.sweep_parent"
SWEEP_ID_TAG = "forscene.sweep_id"


def log(message: str) -> None:
    console.log(message, prefix="forscene-bench sweep")


# ------------------------------------------------------------------------------------------- matching


def config_params(config: RunConfig) -> dict[str, str]:
    """The params that identify a configuration: the flat MLflow params without ``IGNORED_PARAMS``."""
    return {k: v for k, v in flat_params(config).items() if k not in IGNORED_PARAMS}


def run_params(params: dict) -> dict[str, str]:
    """A run's params comparable with :func:`config_params`: counts and ignored keys dropped, keys the run
    lacks (added to the config after it was made) at their dataclass defaults."""
    out = {k: v for k, v in params.items() if k not in IGNORED_PARAMS and k not in COUNT_PARAMS}
    for key, value in config_params(RunConfig()).items():
        if not key.startswith("model_kwargs"):
            out.setdefault(key, value)
    return out


def identity(params: dict[str, str], kind: str) -> dict[str, str]:
    """What makes two runs the same configuration: every comparable param for a network; for a rule, which reads
    only the push table, its model, seed, ``model_kwargs``, ``train_splits`` and ``held_out`` (not the profile or
    the network's optimisation keys)."""
    if kind != "rule":
        return params
    return {k: v for k, v in params.items() if k in RULE_KEYS or k.startswith("model_kwargs")}


def resolved_config(config: RunConfig, tracker, manifest: dict) -> RunConfig:
    """A copy of ``config`` as ``train.run.run_experiment`` records it in a new run's params: a rule's ``prepare``
    hook applied (the nearest neighbour: ``features_from`` -> the feature checkpoint's absolute path,
    ``features_run`` -> its run id), and for a network that reads depth with ``depth=predicted``, ``depth_model``
    -> the id of the depth run it reads. What the run would refuse (no feature run, no depth run) is raised here."""
    import copy

    from benchmark.train.recipe import needs_depth

    entry, out = model_entry(config.model), copy.deepcopy(config)
    if entry.kind == "rule":
        if hasattr(entry.factory, "prepare"):
            out.model_kwargs = entry.factory.prepare(out, tracker, manifest)
    elif out.depth == "predicted" and needs_depth(out.model):
        from benchmark.depth.predicted import resolve_depth_run

        out.depth_model = resolve_depth_run(tracker.uri, manifest["checksum"], out.depth_model).run_id
    return out


def matching_runs(client, experiment_id: str, config: RunConfig, checksum: str) -> list:
    """Runs of ``config`` (resolved: :func:`resolved_config`) on the dataset ``checksum``, newest first (any
    status)."""

    kind = model_entry(config.model).kind
    query = f"tags.`forscene.model` = '{config.model}' and tags.`dataset.id` = '{checksum}'"
    want = identity(config_params(config), kind)
    runs, token = [], None
    while True:
        page = client.search_runs([experiment_id], filter_string=query, order_by=["attributes.start_time DESC"],
                                  max_results=1000, page_token=token)
        runs += [r for r in page if r.data.tags.get("forscene.submission") != "true"
                 and identity(run_params(r.data.params), kind) == want]
        token = page.token
        if not token:
            return runs


# ---------------------------------------------------------------------------------------- one config


@dataclass
class Outcome:
    run_id: str
    status: str  # "skipped" (found finished) | "resumed" | "ran" | "failed"
    config: RunConfig
    error: str = ""


def run_one(config: RunConfig, *, tracking_uri: str, runs_dir="runs", sweep_id: str | None = None,
            parent_run_id: str | None = None, progress: bool = False) -> Outcome:
    """Run one configuration unless the store holds it finished; resume it when it holds it unfinished.

    ``config.data`` must name the dataset folder (``train.prepare.ensure_dataset``). Returns an :class:`Outcome` (the
    run id and what happened); an exception of the run propagates after its run is tagged as the sweep's child."""
    from benchmark.tracking import Tracker
    from benchmark.train.run import run_experiment

    tracker = Tracker(tracking_uri)
    manifest = load_manifest(config.data)
    checksum = dataset_key(manifest)
    wanted = resolved_config(config, tracker, manifest)  # what a new run would record (features_from, depth_model)
    found = matching_runs(tracker.client, tracker.experiment_id, wanted, checksum)
    done = [r for r in found if r.info.status == "FINISHED"]
    if done:
        return Outcome(done[0].info.run_id, "skipped", config)
    unfinished = [r for r in found if r.info.status in UNFINISHED]
    status, resume = "ran", None
    if unfinished and model_entry(config.model).kind == "network":
        resume = unfinished[0].info.run_id
    try:
        try:
            result = run_experiment(config, tracking_uri=tracking_uri, runs_dir=runs_dir, resume=resume,
                                    progress=progress)
            status = "resumed" if resume else "ran"
        except CheckpointError as e:
            if resume is None:
                raise
            log(f"cannot resume run {resume} ({e}); starting {config.model} seed {config.seed} again")
            result = run_experiment(config, tracking_uri=tracking_uri, runs_dir=runs_dir, progress=progress)
        run_id = result.run_id
    except BaseException as e:
        failed = [r for r in matching_runs(tracker.client, tracker.experiment_id, wanted, checksum)
                  if r.info.status in UNFINISHED]
        if failed and sweep_id:
            _tag_child(tracker.client, failed[0].info.run_id, sweep_id, parent_run_id)
        if failed and isinstance(e, Interrupted):
            e.run_id = failed[0].info.run_id  # the run it stopped (KILLED), for the sweep's record
        raise
    if sweep_id:
        _tag_child(tracker.client, run_id, sweep_id, parent_run_id)
    return Outcome(run_id, status, config)


def _tag_child(client, run_id: str, sweep_id: str, parent_run_id: str | None) -> None:
    client.set_tag(run_id, SWEEP_ID_TAG, sweep_id)
    if parent_run_id:
        client.set_tag(run_id, "mlflow.parentRunId", parent_run_id)


# --------------------------------------------------------------------------------------- the configs


def grid_configs(models, seeds, *, profile: str, data: str, sets=(), overrides: dict | None = None) -> list[RunConfig]:
    """One resolved config per (model, seed), models outer."""

    return [resolve_config(m, profile, {**(overrides or {}), "seed": s, "data": data}, sets)
            for m in models for s in seeds]


def held_out_plan(table, categories, train_splits=("train",)) -> tuple[list[str], dict[str, str]]:
    """(categories to hold out, {category: why it is skipped}) for a push table, in the order given."""
    keep, skipped = [], {}
    train = table[table["split"].isin(list(train_splits))]
    test = table[table["split"] == "test"]
    for c in categories:
        n_train, n_test = int((train["category"] == c).sum()), int((test["category"] == c).sum())
        if not (table["category"] == c).any():
            skipped[c] = "no push of this category in the dataset"
        elif n_test == 0:
            skipped[c] = "no test push of this category (its held-out accuracy cannot be measured)"
        elif n_train == 0:
            skipped[c] = "no training push of this category (holding it out changes nothing)"
        else:
            keep.append(c)
    return keep, skipped


def held_out_configs(model: str, categories, seeds, *, profile: str, data: str, sets=(),
                     overrides: dict | None = None) -> tuple[list[RunConfig], dict[str, str]]:
    """(configs: per seed, every kept category held out then the all-seen run; skipped categories with why)."""

    base = resolve_config(model, profile, {**(overrides or {}), "data": data}, sets)
    keep, skipped = held_out_plan(load_pushes(data), categories, base.train_splits)
    configs = [resolve_config(model, profile, {**(overrides or {}), "seed": s, "data": data, "held_out": c}, sets)
               for s in seeds for c in [*keep, None]]
    return configs, skipped


# ---------------------------------------------------------------------------------------- the sweep


@dataclass
class SweepResult:
    sweep_id: str
    parent_run_id: str
    outcomes: list[Outcome] = field(default_factory=list)
    skipped_categories: dict[str, str] = field(default_factory=dict)

    @property
    def failed(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.status == "failed"]


def sweep_id_of(spec: dict) -> str:
    """A sweep's id: the first 12 hex digits of the SHA-256 of its spec (JSON, sorted keys)."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _open_parent(tracker, sweep_id: str, spec: dict) -> str:
    """The parent run of the sweep ``sweep_id``: reopened if the store has it, else created."""
    runs = tracker.client.search_runs([tracker.experiment_id], max_results=1,
                                      filter_string=f"tags.`{SWEEP_PARENT_TAG}` = 'true' and "
                                                    f"tags.`{SWEEP_ID_TAG}` = '{sweep_id}'")
    if runs:
        return tracker.reopen(runs[0].info.run_id)
    run_id = tracker.start(run_name=f"sweep-{spec['kind']}-{sweep_id}",
                           tags={SWEEP_PARENT_TAG: "true", SWEEP_ID_TAG: sweep_id, "forscene.sweep_kind": spec["kind"],
                                 "sweep.dataset_checksum": spec["dataset_checksum"]})
    tracker.log_params({k: (",".join(map(str, v)) if isinstance(v, (list, tuple)) else v) for k, v in spec.items()})
    return run_id


def run_sweep(kind: str, configs: list[RunConfig], spec: dict, *, tracking_uri: str, runs_dir="runs",
              progress: bool = False, skipped_categories: dict | None = None, runner=run_one) -> SweepResult:
    """Every config through ``runner`` (default :func:`run_one`), one after another, under one parent run.
    A runner with a ``submit(configs, ...)`` method (the Ray engine) gets every config first and may run them at
    once; the outcomes are still gathered and reported in order.

    ``spec``: what the sweep is (its id is its hash); ``dataset_checksum`` is added. A failing config is
    reported and the others still run; SIGINT / SIGTERM (``benchmark.signals``) stop the sweep: the run going on
    ends KILLED, a runner with a ``stop()`` method (the Ray engine) stops its runs (the outcomes it returns are
    recorded in ``sweep.json``), and the parent is marked KILLED."""
    from benchmark.tracking import Tracker

    spec = {"kind": kind, **spec, "dataset_checksum": dataset_key(load_manifest(configs[0].data)) if configs else ""}
    sweep_id = sweep_id_of(spec)
    tracker = Tracker(tracking_uri)
    parent = _open_parent(tracker, sweep_id, spec)
    result = SweepResult(sweep_id, parent, skipped_categories=dict(skipped_categories or {}))
    log(f"sweep {sweep_id} ({kind}, {len(configs)} runs), parent run {parent} in {tracking_uri}")
    for c, why in result.skipped_categories.items():
        log(f"category {c!r} not swept: {why}")
    status, config = "FAILED", None
    try:
        if hasattr(runner, "submit"):  # an engine that runs configs at once (engines.ray_engine.SweepRunner)
            runner.submit(configs, tracking_uri=tracking_uri, runs_dir=runs_dir, sweep_id=sweep_id, parent_run_id=parent)
        for i, config in enumerate(configs, 1):
            what = f"{config.model} seed {config.seed}" + (f" held_out={config.held_out}" if kind == "held-out" else "")
            try:
                outcome = runner(config, tracking_uri=tracking_uri, runs_dir=runs_dir, sweep_id=sweep_id,
                                 parent_run_id=parent, progress=progress)
            except Exception as e:  # noqa: BLE001  (reported; the other configs still run)
                outcome = Outcome("", "failed", config, f"{type(e).__name__}: {e}")
            result.outcomes.append(outcome)
            log(f"[{i}/{len(configs)}] {what}: {outcome.status} {outcome.run_id}{' ' + outcome.error if outcome.error else ''}")
        status = "FAILED" if result.failed else "FINISHED"
    except (KeyboardInterrupt, Interrupted) as e:
        status = "KILLED"
        if config is not None and getattr(e, "run_id", None):  # the local run it stopped
            result.outcomes.append(Outcome(e.run_id, "killed", config, str(e)))
        if hasattr(runner, "stop"):
            result.outcomes += runner.stop()
        raise
    finally:
        tracker.log_text(json.dumps({"sweep_id": sweep_id, "spec": spec, "skipped_categories": result.skipped_categories,
                                     "children": [{"run_id": o.run_id, "model": o.config.model, "seed": o.config.seed,
                                                   "held_out": o.config.held_out, "status": o.status, "error": o.error}
                                                  for o in result.outcomes]}, indent=1), "sweep.json")
        tracker.end(status)
    return result
