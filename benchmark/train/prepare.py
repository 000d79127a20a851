"""What is settled before a run's MLflow run exists, in one place: :func:`prepare_run`.

``forscene-bench run``, every sweep child (local or on Ray) and the Python API go through
:func:`benchmark.train.run.run_experiment`, which calls :func:`prepare_run` first and then runs the one
configuration it returns. Preparing checks the model name, the config and the tracking store; resolves the
dataset (:func:`ensure_dataset`: the default procedural dataset is built here, on first use, and nowhere
else); verifies it; splits its push table by the one split rule (:func:`benchmark.inputs.config.split_tables`),
refusing an empty split in one line; resolves what the model reads from other runs (a rule's ``prepare``
hook: the nearest neighbour's feature run; ``depth=predicted``: the depth run); checks a rule's kwargs; and
fits and scores the floor rules (``benchmark.eval.rules.FLOORS``) on the same pushes. Any refusal here leaves
no MLflow run and no run folder behind.

A DDP worker (``benchmark.train.ddp_worker``) does not prepare: it joins rank zero's run with the config rank
zero resolved and calls :func:`resolve_depth_run` for the depth run that config names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from benchmark.console import log
from benchmark.data.format import check_labels, check_push_columns, load_manifest, load_pushes
from benchmark.data.verify import verify_dataset
from benchmark.depth.predicted import resolve_depth_run as resolve
from benchmark.eval.outcomes import evaluation_inputs
from benchmark.eval.rules import build_rule, score_floors
from benchmark.inputs.config import split_tables
from benchmark.registry import model_entry
from benchmark.train.config import RunConfig, check_config
from benchmark.train.recipe import build_model, needs_depth

DEFAULT_DATA = Path("data") / "forscene-procedural"  # relative to the current directory


@dataclass
class PreparedRun:
    """One configuration ready to run: every input resolved, every check passed, the floors scored."""

    config: RunConfig  # ``data`` the dataset folder; a rule's ``model_kwargs`` and ``depth_model`` resolved
    kind: str  # "network" | "rule" (the registry's)
    data: Path
    manifest: dict
    tracking_uri: str
    tables: dict  # {"train", "val", "test": pandas.DataFrame} by the one split rule
    eval_inputs: dict  # the evaluator's outcomes / subsets of the test pushes (benchmark.eval.outcomes)
    floors: dict  # {floor rule: test metrics}, fitted on tables["train"]
    depth_run: object | None = None  # depth=predicted: the benchmark.depth.predicted.DepthRun the model reads

    def for_config(self, config: RunConfig) -> "PreparedRun":
        """This preparation for ``config`` (a resumed run's saved config): the same when it splits and scores
        alike, else the tables and floors made again for it."""
        if _split_key(config) == _split_key(self.config):
            return PreparedRun(config, self.kind, self.data, self.manifest, self.tracking_uri, self.tables,
                               self.eval_inputs, self.floors, self.depth_run)
        tables = split_dataset(config, self.kind, self.data)
        inputs, floors = _inputs_and_floors(config, self.data, tables)
        return PreparedRun(config, self.kind, self.data, self.manifest, self.tracking_uri, tables, inputs, floors,
                           resolve_depth_run(config, self.tracking_uri, self.manifest))


def ensure_dataset(config: RunConfig, progress: bool = True) -> Path:
    """The dataset folder of ``config``; the default procedural dataset (:data:`DEFAULT_DATA`) is built on first
    use. DatasetError: a named folder that is not a dataset of this format."""
    if config.data is not None:
        path = Path(config.data)
        load_manifest(path)  # DatasetError: missing or another format
        return path
    path = DEFAULT_DATA
    if not (path / "manifest.json").exists():
        from benchmark.data.build import BuildConfig, build_dataset
        from benchmark.data.reference import reference_note
        from benchmark.sources import ProceduralSource

        log(f"default dataset {path} not found: building it ({config.default_scenes} procedural scenes, 2 workers; "
            "about 20 minutes on 2 cores, once; `forscene-bench data build --preset tiny --out DIR` and `--data DIR` "
            "for a first try in a minute)")
        manifest = build_dataset(ProceduralSource(scenes=config.default_scenes), path, BuildConfig(seed=0),
                                 workers=2, progress=progress)
        note = reference_note(manifest)
        if note:
            log(note)
    load_manifest(path)
    return path


def prepare_run(config: RunConfig, tracking_uri: str, open_tracker, *, resume=None,
                progress: bool = True) -> tuple[PreparedRun, object]:
    """Resolve and check everything ``config`` needs before its run exists (module docstring): (the prepared run,
    the tracker). ``open_tracker()`` opens the :class:`benchmark.tracking.Tracker` of ``tracking_uri`` (which
    creates a new store): called only once the dataset and its splits have passed, so a refused dataset leaves
    no store behind; a rule's ``prepare`` and the depth run are looked up in it. ``config`` is updated in place
    with what was resolved (``data``, ``model_kwargs``, ``depth_model``)."""
    kind = model_entry(config.model).kind  # UnknownModelError first
    check_config(config)  # a RunConfig built by hand: the same checks as resolve_config's
    data = ensure_dataset(config, progress)
    manifest = verify_dataset(data) if config.verify else load_manifest(data)
    check_push_columns(data)  # the table's schema
    config.data = str(data)
    tables = split_dataset(config, kind, data)  # a label that is no class, an empty split: refused here
    tracker = open_tracker()
    factory = model_entry(config.model).factory
    if kind == "rule" and resume is None and hasattr(factory, "prepare"):  # the nearest neighbour: features_from
        config.model_kwargs = factory.prepare(config, tracker, manifest)
    if kind == "rule":  # bad model_kwargs (a name, a type) refused here
        build_rule(config.model, config.seed, data, config.model_kwargs)
    if kind != "rule" and resume is None and str(config.pretrained).lower() != "none":
        build_model(config)  # PretrainedWeightsError (a file that is no state dict, ImageNet offline) here, not in the run
    depth_run = resolve_depth_run(config, tracking_uri, manifest) if kind != "rule" and resume is None else None
    if depth_run is not None:
        config.depth_model = depth_run.run_id  # recorded in the params: the run it read
    inputs, floors = _inputs_and_floors(config, data, tables)
    return PreparedRun(config, kind, data, manifest, tracking_uri, tables, inputs, floors, depth_run), tracker


def resolve_depth_run(config: RunConfig, tracking_uri: str, manifest: dict):
    """The depth run a ``_depth`` model reads with ``depth=predicted`` (``benchmark.depth.predicted``: ConfigError
    when there is none on this dataset), else None."""
    if config.depth != "predicted" or not needs_depth(config.model):
        return None

    return resolve(tracking_uri, manifest["checksum"], config.depth_model)


def _split_key(config: RunConfig) -> tuple:
    """What the split and the floors depend on."""
    c = config.input
    return tuple(c.train_splits), c.train_limit, c.held_out, config.seed, config.data


def split_dataset(config: RunConfig, kind: str, data: Path) -> dict:
    """The push table of ``data`` split by the one rule (``inputs.config.split_tables``) for a ``kind`` run: a
    rule needs train and test, a network validates too. DatasetError names a label that is no class (an edited
    table read with --no-verify) or an empty split."""
    table = load_pushes(data)
    check_labels(table, data)
    need = ("train", "test") if kind == "rule" else ("train", "val", "test")
    return split_tables(table, config.input, str(data), need)


def _inputs_and_floors(config: RunConfig, data: Path, tables: dict) -> tuple[dict, dict]:
    """(evaluator inputs of the test pushes, floor metrics fitted on the training split)."""
    inputs = evaluation_inputs(data, tables["test"])
    return inputs, score_floors(tables["train"], tables["test"], config.seed, data, **inputs)
