"""Shared fixtures (Lightning-style hygiene): tests write only under tmp paths, never download, and share one
tiny procedural dataset and one real SQLite MLflow store per session."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY_SCENES = 5  # with TINY_SEED the first five procedural scenes fall in val, train, train, test, test
TINY_SEED = 17
TINY_SIZE = 64  # px: the smallest input AlexNet's pooling stack accepts is 63
MIN_TRAIN_PUSHES = 32  # the overfitting test needs this many training pushes


@pytest.fixture(scope="session", autouse=True)
def user_cache(tmp_path_factory) -> Path:
    """The user cache (warmed force towers, ``benchmark.train.force_warmup.default_cache_dir``) in a tmp folder:
    tests never write to the home directory (subprocess CLI tests inherit the variable)."""
    import os

    folder = tmp_path_factory.mktemp("user-cache")
    os.environ["FORSCENE_CACHE"] = str(folder)
    return folder


def few_outcomes():
    """An outcome config of 2 re-simulations: for the builds whose tests do not look at the distributions (the
    default 16 makes a val / test scene about 5 s dearer)."""
    from benchmark.data.build import OutcomeConfig

    return OutcomeConfig(samples=2)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A 5-scene procedural dataset built once per session with ``build_dataset`` (read-only for tests:
    copy it before corrupting anything; its ``cache/`` folder may be written)."""
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.sources import ProceduralSource

    out = tmp_path_factory.mktemp("data") / "forscene-tiny"
    manifest = build_dataset(ProceduralSource(scenes=TINY_SCENES), out, BuildConfig(seed=TINY_SEED), workers=1, progress=False)
    by_split = manifest["counts"]["pushes_by_split"]
    assert all(by_split.get(s, 0) > 0 for s in ("train", "val", "test")), f"tiny dataset lacks a split: {by_split}"
    assert by_split["train"] >= MIN_TRAIN_PUSHES, f"tiny dataset has too few training pushes: {by_split}"
    return out


@pytest.fixture(scope="session")
def mlflow_store(tmp_path_factory) -> str:
    """A real SQLite MLflow store in a temporary folder (its tracking URI); artifacts beside it."""
    folder = tmp_path_factory.mktemp("mlflow")
    return "sqlite:///" + str(folder / "mlflow.db")


@pytest.fixture
def offline(monkeypatch, tmp_path):
    """Every weight download fails as it does without a network; TORCH_HOME is an empty tmp folder."""
    from urllib.error import URLError

    import torch
    import torchvision

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))

    def refuse(url, *args, **kwargs):
        raise URLError(f"offline test: refusing to fetch {url}")

    monkeypatch.setattr(torchvision.models._api, "load_state_dict_from_url", refuse)
    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", refuse)


@pytest.fixture
def in_tmp(monkeypatch, tmp_path) -> Path:
    """Run the test in an empty tmp folder (so `runs/` and `data/` defaults land there), no MLflow env."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return tmp_path


def tiny_sets(**extra) -> list[str]:
    """``--set`` overrides for a seconds-long CLI run on the tiny dataset with the tiny model variants."""
    values = {"input_size": TINY_SIZE, "batch_size": 16, "eval_batch_size": 128, "val_every_n_epochs": 1,
              "checkpoint_every_n_steps": 2, "model_kwargs.hidden": 32, "model_kwargs.fc_width": 64,
              "threads": 2, "force_warmup_steps": 0, "model_selection": True, "val_every_n_steps": 0,  # warm-up:
              # tests/test_force_warmup.py; validation by epochs (every 400 steps is the profile's: tests/test_protocol.py);
              **extra}  # model selection: the quick profile's four test their last weights, these runs validate too
    return [f"{k}={v}" for k, v in values.items()]


@pytest.fixture(scope="session")
def tiny_run(tiny_dataset, mlflow_store, tmp_path_factory) -> dict:
    """One `forscene-bench run` of the tiny resnet_depth on the tiny dataset, into the session's MLflow store:
    rc, stdout, run id, runs folder, tracking URI (shared by the tracking, predict and evaluate tests)."""
    import contextlib
    import io
    import re

    from benchmark import cli

    runs = tmp_path_factory.mktemp("runs")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(["run", "--model", "resnet_depth", "--data", str(tiny_dataset), "--tracking-uri", mlflow_store,
                       "--runs-dir", str(runs), "--max-steps", "6", "--seed", "3", "--no-progress",
                       *sum((["--set", s] for s in tiny_sets()), [])])
    text = out.getvalue()
    match = re.search(r"MLflow run id: (\w+)", text)
    return {"rc": rc, "stdout": text, "run_id": match.group(1) if match else None, "runs_dir": runs,
            "uri": mlflow_store}

def refused(proc: subprocess.CompletedProcess, *names: str) -> str:
    """Assert a clean refusal: exit 2, one error line holding every one of ``names``, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("forscene-bench: error:")]
    assert len(errors) == 1, proc.stderr
    for name in names:
        assert name in errors[0], (name, errors[0])
    return errors[0]


def load_script(relative: str):
    """A repository script that is not a package module (``speed/bench_training.py``), imported from its file."""
    import importlib.util

    path = ROOT / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
