"""``forscene-bench run``: train one registered model, test it, and record everything in one MLflow run.

Order of work: resolve the dataset (the default one is built on first use) -> start (or reopen, with
``--resume``) the MLflow run and its folder ``runs/<run_id>/`` -> seed everything -> build the input cache,
the model and the recipe -> fit to ``max_steps`` (``last.ckpt`` every ``checkpoint_every_n_steps``,
``best.ckpt`` by validation exact accuracy) -> predict the test split with the best checkpoint (the last one if no validation ran; ``trainer.predict``)
-> evaluate beside the floor rules (``benchmark.eval.rules.FLOORS``) -> log metrics, predictions and figures.
A rule (``registry.register_rule``) skips the network: it is fitted on the training split(s) in seconds and
predicts the test split; the rest is the same. A rule may have hooks: ``prepare`` (a classmethod resolving its
kwargs before the run exists: the nearest neighbour's ``features_from``), ``save(folder)`` (files kept in the
run's ``model/``) and ``alternatives(test)`` (other predictions, logged as ``test_<name>/*``).

While it works on a run the process holds the run folder's lock file ``run.lock`` (``benchmark.liveness``:
an ``fcntl.flock`` the operating system drops when the process dies, even on SIGKILL).

A killed run (its MLflow status stays RUNNING, or FAILED / KILLED after an exception or Ctrl-C) is continued
by the same command with ``--resume``: the newest unfinished run of the same model, profile, seed, dataset and
``held_out`` is reopened (a run whose lock a live process holds is refused, exit 2; one whose process died is
reopened), its saved config is used (the command line's is ignored), and Lightning restores the
optimiser, scheduler and loop state from ``last.ckpt``, the data module its training position (epoch and
batches done, so a mid-epoch kill continues with the same batches and mirror flips) and the recipe the global
random states: it ends with the same weights, metrics and predictions as an uninterrupted run.
"""

from __future__ import annotations

import time
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from benchmark import __version__, liveness
from benchmark.console import log, quiet_backends
from benchmark.data.format import dataset_key, labels_of
from benchmark.errors import CheckpointError, ConfigError
from benchmark.eval.figures import Sample, noise_curve_figure, pick_samples, relaxed_curves, sample_grid
from benchmark.eval.metrics import evaluate
from benchmark.eval.predictions import subset_table, summary_table, write_predictions
from benchmark.eval.rules import fit_predict
from benchmark.files.atomic import write_json, write_text
from benchmark.files.images import read_rgb
from benchmark.inputs.datamodule import ForSceneDataModule
from benchmark.registry import model_entry
from benchmark.signals import Interrupted, stop_on_signal
from benchmark.tracking import MlflowCallback, Tracker, check_tracking_uri, git_commit, hardware, resolve_tracking_uri
from benchmark.train import ddp
from benchmark.train.config import RunConfig, config_yaml, flat_params
from benchmark.train.force_warmup import cached_warm_up, default_cache_dir, effective_steps
from benchmark.train.prepare import PreparedRun, prepare_run
from benchmark.train.progress import HeartbeatCallback
from benchmark.train.protocol import protocol_tags
from benchmark.train.recipe import (build_trainer, gather_predictions, make_recipe, needs_depth, read_weights_only,
                                    set_determinism)

FIG6_SAMPLES = 12  # test samples in the Figure 6 grid


@dataclass
class RunResult:
    run_id: str
    run_dir: Path
    tracking_uri: str
    config: RunConfig
    metrics: dict  # test metrics of the model (evaluator keys)
    floors: dict  # {rule name: test metrics} of the floor rules (benchmark.eval.rules.FLOORS), same pushes
    global_step: int
    wall_s: float
    artifacts: list[str] = field(default_factory=list)
    alternatives: dict = field(default_factory=dict)  # {name: test metrics} of a rule's other predictions (NN search)

    def table(self):
        """Test metrics (%) of the model (and its alternatives) beside the floor rules, a pandas DataFrame."""
        return summary_table({self.config.model: self.metrics,
                              **{f"{self.config.model} ({k})": v for k, v in self.alternatives.items()},
                              **{k: v for k, v in self.floors.items() if k != self.config.model}})

    def subset_table(self):
        """Test exact (%) of the model and the floors on every test push, the scene-decided ones, the free ones
        and each outcome event (wall, object, fall, topple, still), with each subset's push count."""
        return subset_table({self.config.model: self.metrics,
                             **{k: v for k, v in self.floors.items() if k != self.config.model}})

    def below_floor(self) -> list[str]:
        """The floor rules whose test exact accuracy is higher than the model's."""
        return [k for k, m in self.floors.items() if k != self.config.model and m["exact"] > self.metrics["exact"]]


def _run_tags(config: RunConfig, manifest: dict) -> dict:
    """The tags that identify "the same run" for --resume."""
    return {"forscene.model": config.model, "forscene.profile": config.profile, "seed": config.seed,
            "dataset.id": dataset_key(manifest)}


def _check_checkpoint_archive(path: Path) -> None:
    """CheckpointError naming ``path`` unless it is a whole torch.save archive (a zip: a truncated file has lost its
    central directory, a damaged one fails a member's CRC); checked before the run is reopened."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as e:
        bad = f"{type(e).__name__}: {e}"
    if bad is not None:
        raise CheckpointError(f"--resume: {path} is truncated or corrupt ({bad}); delete it and start the run again "
                              "without --resume")

    ckpt = read_weights_only(path, "--resume: ", "; delete it and start the run again without --resume")
    missing = [k for k in ("pytorch-lightning_version", "state_dict", "loops", "hyper_parameters")
               if not isinstance(ckpt, dict) or k not in ckpt]
    if missing:
        raise CheckpointError(f"--resume: {path} is not a checkpoint of `forscene-bench run` (no {', '.join(missing)});"
                              " delete it and start the run again without --resume")


def _resume_candidates(tracker, config: RunConfig, key: dict, runs_dir: Path) -> list:
    """Unfinished runs of the same model, profile, seed, dataset and ``held_out`` with a ``last.ckpt``, newest
    first (a run made before ``held_out`` was logged counts as every category seen)."""
    held_out = str(config.held_out)
    return [r for r in tracker.find_resumable(key)
            if r.data.params.get("held_out", "None") == held_out
            and (liveness.run_folder(r, runs_dir) / "checkpoints" / "last.ckpt").is_file()]


def _open_run(tracker, config: RunConfig, manifest: dict, runs_dir: Path, resume):
    """(run id, config to use, checkpoint to resume from or None, run folder, the run's held lock).
    The lock (``benchmark.liveness``) is taken before a resumed run is reopened: a run whose lock a live process
    holds is refused (RunInUseError, exit 2)."""
    key = {k: str(v) for k, v in _run_tags(config, manifest).items()}
    if not resume:
        run_id = tracker.start(run_name=f"{config.model}-{config.profile}-s{config.seed}", tags=key)
        run_dir = runs_dir / run_id
        tracker.set_tags({"forscene.run_dir": str(run_dir.resolve())})  # where its lock is, from the start
        try:
            lock = liveness.acquire(run_dir, run_id)
        except BaseException:
            tracker.end("FAILED")
            raise
        return run_id, config, None, run_dir, lock
    if resume == "latest":
        candidates = _resume_candidates(tracker, config, key, runs_dir)
        if not candidates:
            raise CheckpointError(
                f"--resume: no unfinished run with a checkpoint of model {config.model!r}, profile "
                f"{config.profile!r}, seed {config.seed}, held_out {config.held_out} on dataset "
                f"{dataset_key(manifest)[:12]} in {tracker.uri}")
        run = candidates[0]
    else:
        try:
            run = tracker.get_run(resume)
        except Exception as e:
            raise CheckpointError(f"--resume {resume}: no such run in {tracker.uri} ({e})") from None
    run_id = run.info.run_id
    run_dir = liveness.run_folder(run, runs_dir)
    holder = liveness.held_by_live_process(run_dir)
    if holder is not None:  # before anything is read or reopened
        raise liveness.in_use(run_id, liveness.lock_path(run_dir), holder, "--resume: ")
    ckpt = run_dir / "checkpoints" / "last.ckpt"
    saved = run_dir / "config.yaml"
    if not ckpt.is_file() or not saved.is_file():
        raise CheckpointError(f"--resume: run {run_id} has no {ckpt.name} / config.yaml in {run_dir} "
                              "(killed before its first checkpoint? start it again without --resume)")
    _check_checkpoint_archive(ckpt)

    resumed = RunConfig.from_dict(yaml.safe_load(saved.read_text()), str(saved))
    if resumed.to_dict() != {**config.to_dict(), "data": resumed.data}:
        log(f"--resume: using the run's saved config {saved} (command-line settings ignored)")
    lock = liveness.acquire(run_dir, run_id, prefix="--resume: ")  # RunInUseError: taken since we looked
    try:
        tracker.reopen(run_id)
        for tag in (liveness.ENDED_TAG, liveness.ENDED_DETAIL_TAG):  # "process died": untrue once it runs again
            if tag in run.data.tags:
                tracker.client.delete_tag(run_id, tag)
    except BaseException:
        lock.release()
        raise
    return run_id, resumed, ckpt, run_dir, lock


def _provenance_tags(config: RunConfig, manifest: dict, data: Path, run_dir: Path) -> dict:
    return {**protocol_tags(config, model_entry(config.model).kind),
        "dataset.id": dataset_key(manifest), "dataset.checksum": manifest["checksum"],
        "dataset.format_version": manifest["format_version"], "dataset.path": str(data.resolve()), "dataset.source": manifest.get("source", ""),
        "package.version": __version__, "git.commit": str(git_commit()), "seed": config.seed,
        "forscene.run_dir": str(run_dir.resolve()), **hardware(),
    }


def run_experiment(config: RunConfig, *, tracking_uri: str | None = None, runs_dir="runs", resume=None,
                   progress: bool = True, callbacks=(), trainer_overrides: dict | None = None) -> RunResult:
    """Run one configuration: config in, run record out (see the module docstring). Everything settled before
    the MLflow run exists (dataset, splits, resolved inputs, floors) is :func:`benchmark.train.prepare.prepare_run`'s;
    a refusal there leaves no run behind. ``resume``: None, "latest" or a run id.

    ``callbacks`` / ``trainer_overrides`` go to the Lightning Trainer (tests use them to stop a run early).
    """
    t0 = time.perf_counter()
    quiet_backends()
    runs_dir = Path(runs_dir)
    model_entry(config.model)  # UnknownModelError before the store is touched
    uri = resolve_tracking_uri(tracking_uri, runs_dir)
    check_tracking_uri(uri, runs_dir)  # scheme, writable folders, a live server: before any dataset or run
    def open_tracker() -> Tracker:  # creates a new store: only once the dataset has passed (prepare_run)
        if uri.startswith("sqlite:///"):
            Path(uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
        return Tracker(uri)

    prepared, tracker = prepare_run(config, uri, open_tracker, resume=resume, progress=progress)
    run_id, config, resume_ckpt, run_dir, lock = _open_run(tracker, prepared.config, prepared.manifest, runs_dir,
                                                           resume)
    prepared = prepared.for_config(config)  # a resumed run: its saved config
    log(f"MLflow run {run_id} ({uri}); run folder {run_dir}")
    status = "FAILED"
    try:
        if prepared.kind == "rule":
            if resume_ckpt is not None:
                raise CheckpointError(f"--resume: {config.model!r} is a rule (fitted in seconds): run it again")
            result = _fit_and_test(prepared, tracker, run_id, run_dir, t0)
        else:
            stop = stop_on_signal(run_dir / "checkpoints" / "last.ckpt")  # a signal: save last.ckpt, stop, KILLED
            result = train_and_test(config, tracker, run_id, run_dir, prepared.data, prepared.manifest, resume_ckpt,
                                    progress, [MlflowCallback(tracker), stop, HeartbeatCallback(run_dir), *callbacks],
                                    trainer_overrides or {},
                                    t0, depth_run=prepared.depth_run, prepared=prepared)
        status = "FINISHED"
        return result
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C, SIGTERM (benchmark.signals)
        status = "KILLED"
        raise
    except BaseException as e:  # the run ends FAILED with its reason on it (the MLflow UI shows the tag)
        _record_failure(tracker, e)
        raise
    finally:
        try:
            tracker.end(status)
        finally:
            lock.release()  # after the status: a run seen unlocked has ended or died (benchmark.liveness)


ERROR_TAG = "forscene.error"


def _record_failure(tracker, error: BaseException) -> None:
    """Tag the failing run with its error, ``forscene.error`` = "Type: message" (cut at 4,000 characters)."""
    text = f"{type(error).__name__}: {str(error).strip()}"[:4000]
    try:
        tracker.set_tags({ERROR_TAG: text})
    except Exception:  # noqa: BLE001  (the store itself failing: the error still reaches the user)
        pass


def _start_outputs(config, tracker, run_dir, data, manifest, resume_ckpt, counts: dict) -> None:
    """The run folder, its config.yaml, and (for a new run) the params, the split sizes and the provenance tags."""
    run_dir.mkdir(parents=True, exist_ok=True)
    write_text(run_dir / "config.yaml", config_yaml(config))
    if resume_ckpt is None:
        tracker.log_params({**flat_params(config), **{k: str(v) for k, v in counts.items()}})
        tracker.set_tags(_provenance_tags(config, manifest, data, run_dir))
        tracker.log_dataset(manifest, data, {s: counts[f"n_{s}"] for s in ("train", "val", "test") if f"n_{s}" in counts})
        tracker.log_artifact(run_dir / "config.yaml")


def _finish(prepared: PreparedRun, tracker, run_id, run_dir, test, preds, step: int, t0, extra=(),
            alternatives=None) -> RunResult:
    """Evaluate ``preds`` (``test``'s order, which is the prepared test table's) beside the prepared floors; write
    and log metrics, predictions, figures. With the dataset's outcome distributions and subsets (format 3) their
    metrics come too (``test/expected_exact``, ``test/scene_decided/exact``, ...; ``benchmark.eval.outcomes``)."""
    config, data, inputs, floors = prepared.config, prepared.data, prepared.eval_inputs, prepared.floors
    if not test["push_id"].equals(prepared.tables["test"]["push_id"]):  # the one split rule: cannot differ
        raise RuntimeError("the test pushes differ from the prepared test split")
    truth = labels_of(test)
    metrics = evaluate(truth, preds, test["category"].to_numpy(), **inputs)
    artifacts = [*_write_outputs(run_dir, config, data, test, preds, metrics, floors), *extra]
    tracker.log_metrics({f"test/{k}": v for k, v in metrics.items()}, step=step)
    held = test["category"].to_numpy() == config.held_out  # (N,) the held-out category's test pushes
    if config.held_out is not None and held.any():
        outcomes = None if inputs["outcomes"] is None else inputs["outcomes"].select(held)
        tracker.log_metrics({f"test_held_out/{k}": v for k, v in evaluate(truth[held], preds[held],
                                                                          outcomes=outcomes).items()}, step=step)
    for name, m in floors.items():
        tracker.log_metrics({f"floor/{name}/{k}": v for k, v in m.items()}, step=step)
    tracker.log_metrics({"global_step": step}, step=step)
    for path, folder in artifacts:
        tracker.log_artifact(path, folder)
    wall = time.perf_counter() - t0
    tracker.log_metrics({"wall_s": wall}, step=step)
    result = RunResult(run_id, run_dir, tracker.uri, config, metrics, floors, step, wall,
                       [f"{folder}/{Path(p).name}" for p, folder in artifacts], dict(alternatives or {}))
    below = result.below_floor()
    tracker.set_tags({"forscene.below_floor": ",".join(below) or "none"})
    return result


def _fit_and_test(prepared: PreparedRun, tracker, run_id, run_dir, t0) -> RunResult:
    """A rule: fit on the training split(s) in seconds, predict the test split, evaluate and log as any run."""
    config, data, manifest = prepared.config, prepared.data, prepared.manifest
    train, val, test = (prepared.tables[s] for s in ("train", "val", "test"))
    _start_outputs(config, tracker, run_dir, data, manifest, None,
                   {"n_train": len(train), "n_val": len(val), "n_test": len(test),
                    "n_test_held_out": int((test["category"] == config.held_out).sum())})
    log(f"fitting rule {config.model} on {len(train)} pushes ({', '.join(config.train_splits)}), "
        f"predicting {len(test)} test pushes")
    rule, preds = fit_predict(config.model, train, test, config.seed, data, config.model_kwargs)
    extra = [(write_json(run_dir / "model" / "rule_state.json", {"model": config.model, **rule.state()}), "model")]
    if hasattr(rule, "curve"):  # the physics oracle: exact accuracy against the geometric noise

        curve = rule.curve(test, labels_of(test), known={rule.noise: preds})  # the default noise: predicted above
        for noise, exact in curve.items():
            tracker.log_metrics({f"oracle/exact_at_noise_cm/{100 * noise:g}": exact}, step=0)
        extra.append((write_json(run_dir / "metrics" / "noise_curve.json",
                                 {f"{100 * n:g}": v for n, v in curve.items()}), "metrics"))
        extra.append((noise_curve_figure(curve, run_dir / "figures" / "oracle_noise_curve.png"), "figures"))
    if hasattr(rule, "save"):  # the nearest neighbour: its fitted index, reloaded by `forscene-bench predict`
        extra += [(path, "model") for path in rule.save(run_dir / "model")]
    alternatives = {}
    if hasattr(rule, "alternatives"):  # the same rule's other predictions (nearest neighbour: exact, cosine search)

        for name, other in rule.alternatives(test).items():
            alternatives[name] = evaluate(labels_of(test), other, test["category"].to_numpy())
            tracker.log_metrics({f"test_{name}/{k}": v for k, v in alternatives[name].items()}, step=0)
        extra.append((write_json(run_dir / "metrics" / "test_alternatives.json", alternatives), "metrics"))
    return _finish(prepared, tracker, run_id, run_dir, test, preds, 0, t0, extra, alternatives)


def train_and_test(config, tracker, run_id, run_dir, data, manifest, resume_ckpt, progress, callbacks,
                   trainer_overrides, t0, *, depth_run=None, prepared: PreparedRun | None = None) -> RunResult | None:
    """Train a network on an opened run and test it. Rank zero (``prepared`` given: its floors and evaluator
    inputs) evaluates and logs; a DDP worker (``benchmark.train.ddp_worker``, ``prepared`` None, a tracker that
    records nothing) returns None after the predictions. ``depth_run``: what ``depth=predicted`` reads
    (``prepare.resolve_depth_run``)."""
    set_determinism(config.seed, config.threads)
    dm = ForSceneDataModule(data, replace(config.input, depth=needs_depth(config.model)),  # depth: the model's contract
                            depth_run=depth_run)  # depth=predicted: whose prediction
    dm.prepare_data()
    dm.setup("fit")
    _start_outputs(config, tracker, run_dir, data, manifest, resume_ckpt,
                   {**{f"n_{s}": len(dm.splits[s]) for s in ("train", "val", "test")},
                    "n_test_held_out": int((dm.splits["test"].table["category"] == config.held_out).sum())})
    weights = dm.class_weights(config.class_weight_power)
    recipe = make_recipe(config, weights, pretrained="none" if resume_ckpt is not None else None)
    if config.force_warmup_steps and resume_ckpt is None:  # a resumed run's weights come from its checkpoint
        _warm_up_force_tower(recipe.model, config, dm.splits["train"].src_hw, tracker,
                             heart=liveness.Heartbeat(run_dir, every_s=0.0))
    worker = {"run_id": run_id, "run_dir": str(run_dir), "data": str(data), "tracking_uri": tracker.uri,  # devices > 1
              "resume": str(resume_ckpt) if resume_ckpt else None, "trainer_overrides": trainer_overrides}
    trainer = build_trainer(config, run_dir, callbacks=callbacks, progress=progress, ddp_worker=worker,
                            **trainer_overrides)
    n_parameters = sum(p.numel() for p in recipe.model.parameters() if p.requires_grad)
    tracker.log_metrics({"model/n_parameters": n_parameters})
    log(f"training {config.model} ({n_parameters:,} parameters) for "
        f"{config.max_steps} steps on {len(dm.splits['train'])} pushes at {config.size[0]}x{config.size[1]}"
        + (f", resuming from {resume_ckpt}" if resume_ckpt else ""))
    trainer.fit(recipe, datamodule=dm, ckpt_path=str(resume_ckpt) if resume_ckpt else None,
                weights_only=True if resume_ckpt else None)  # a resumed checkpoint is read weights-only, whatever the env
    global_step = int(trainer.global_step)

    ckpt_dir = run_dir / "checkpoints"
    best = ckpt_dir / "best.ckpt"
    if not trainer.strategy.broadcast(best.is_file()):  # no validation ran (max_steps under one validation
        trainer.save_checkpoint(best, weights_only=True)  # period): the last weights; rank zero's view for all
    batches = trainer.predict(recipe, datamodule=dm, ckpt_path=str(best))  # [{"row", "pred"}] per batch, this process's
    preds = gather_predictions(trainer, batches, len(dm.splits["test"])).numpy()  # (N, 6) test-table order, all processes
    ddp.finish(trainer)  # several devices: the workers leave here; rank zero alone evaluates and logs
    if not trainer.is_global_zero or prepared is None:
        return None
    return _finish(prepared, tracker, run_id, run_dir, dm.splits["test"].table, preds, global_step, t0,
                   [(best, "checkpoints")])


def _warm_up_force_tower(model, config: RunConfig, src_hw, tracker, cache_dir: Path | None = None,
                         heart: liveness.Heartbeat | None = None) -> None:
    """``force_warmup_steps`` > 0: the force tower learns to read synthetic force images first
    (:mod:`benchmark.train.force_warmup`; at most half of ``max_steps``), or its cached result from ``cache_dir``
    (default: the user cache, ``force_warmup.default_cache_dir``, shared by every runs folder); what it reached is
    logged as metrics of the run, its steps as ``warmup/steps``, its cache key as the tag ``forscene.force_warmup``."""
    tower = getattr(model, "force_tower", None)
    if tower is None:
        raise ConfigError(f"force_warmup_steps={config.force_warmup_steps}: model {config.model!r} has no force "
                          "tower (a force_tower attribute reading the force image); set force_warmup_steps=0")
    resolved = getattr(getattr(model, "config", None), "resolved_force_pretrained", None)
    if resolved is not None and str(resolved()).lower() != "none":
        raise ConfigError(f"force_warmup_steps={config.force_warmup_steps} starts the force tower from scratch, but "
                          f"it is initialised from {resolved()!r}: set force_warmup_steps=0 (pretrained towers) "
                          "or the force tower's init to none (model_kwargs.force_pretrained=none)")
    steps = effective_steps(config.force_warmup_steps, config.max_steps)
    if heart is not None:
        heart.beat()  # then at every report, every 10 % of the steps
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    log(f"force tower: warming up {steps} steps on synthetic force images (or loading them from {cache_dir})")
    stats, key, cached = cached_warm_up(tower, cache_dir, np.unique(np.asarray(src_hw), axis=0), config.size,
                                        config.force_sigma_min_px, steps, config.seed, report=_beating(log, heart))
    stats = {**stats, "steps": steps}
    log(f"force tower warmed up: {steps} steps on synthetic force images "
        + (f"(cached {cache_dir / key}.pt, computed" if cached else "(computed")
        + f" in {stats['force_warmup_seconds']:.0f} s), azimuth error median "
        f"{stats['force_warmup_azimuth_error_median_deg']:.1f} deg (p90 {stats['force_warmup_azimuth_error_p90_deg']:.1f})")
    tracker.log_metrics({f"warmup/{k}": v for k, v in stats.items()})
    tracker.set_tags({"forscene.force_warmup": f"{key} ({'cached' if cached else 'computed'})"})


def _beating(report, heart: liveness.Heartbeat | None):
    """``report`` that also beats ``heart`` (the warm-up reports every 10 % of its steps)."""
    if heart is None:
        return report

    def both(text: str) -> None:
        heart.beat()
        report(text)

    return both


def _write_outputs(run_dir: Path, config, data: Path, test, preds, metrics, floors) -> list[tuple[Path, str]]:
    """Predictions table, metrics JSON and figures in the run folder; (path, artifact folder) pairs."""
    truth = labels_of(test)
    pred_path = write_predictions(run_dir / "predictions" / "test_predictions.parquet", test, preds)
    metrics_path = write_json(run_dir / "metrics" / "test_metrics.json", {"model": metrics, "floors": floors})
    out = [(pred_path, "predictions"), (metrics_path, "metrics")]

    fig_dir = run_dir / "figures"
    fig5a, fig5b = relaxed_curves({config.model: metrics, **{k: v for k, v in floors.items() if k != config.model}},
                                  fig_dir)
    rows = pick_samples(truth, preds, FIG6_SAMPLES, np.random.default_rng(config.seed))
    samples = []
    for i in rows:
        r = test.iloc[int(i)]
        samples.append(Sample(read_rgb(data / r.rgb_path), (r.box_x0, r.box_y0, r.box_x1, r.box_y1),
                              (float(r.impact_u) + 0.5, float(r.impact_v) + 0.5), float(r.azimuth_deg),
                              float(np.hypot(r.force_x, r.force_y)), preds[i], truth[i],
                              f"{r.category} (|J| {np.hypot(r.force_x, r.force_y):.2f} N s) {r.push_id}"))
    fig6 = sample_grid(samples, fig_dir / "fig6_samples.png")
    out += [(fig5a, "figures"), (fig5b, "figures"), (fig6, "figures")]
    return out
