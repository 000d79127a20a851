"""The Ray engine on a local Ray instance with 2 CPUs: a data build whose checksum equals the local build's
(and that resumes like it), a two-run sweep of rule models with its resume rule, a failed task reported by
name, and ``--engine ray`` without Ray installed (exit 2, how to install it).

Ray is in the ``test`` extra, so ``make test`` and CI run all of these. Without it (a user's install without the
extra) the tests that need a Ray instance skip (``pytest.importorskip`` in ``local_ray``), and the test of
``--engine ray`` without Ray still runs: it hides the module either way."""

from __future__ import annotations

import contextlib
import io
import json
import sys

import pytest
from conftest import TINY_SCENES, TINY_SEED


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray", reason="the Ray extra is not installed: pip install -e '.[ray]'")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def run_cli(args) -> tuple[int, str]:
    from benchmark import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main([str(a) for a in args])
    return rc, out.getvalue() + err.getvalue()


def test_ray_build_has_the_local_checksum_and_resumes(local_ray, tiny_dataset, tmp_path):
    out = tmp_path / "ray-build"
    rc, text = run_cli(["data", "build", "--engine", "ray", "--scenes", TINY_SCENES, "--seed", TINY_SEED,
                        "--out", out, "--quiet"])
    assert rc == 0, text
    local = json.loads((tiny_dataset / "manifest.json").read_text())
    built = json.loads((out / "manifest.json").read_text())
    assert built["checksum"] == local["checksum"]
    assert built["counts"] == local["counts"]

    # resume: one shard removed, the others kept as they are; the rebuilt dataset has the same checksum
    shards = sorted(p for p in (out / "scenes").iterdir() if p.is_dir())
    assert len(shards) == TINY_SCENES
    import shutil

    shutil.rmtree(shards[0])  # as a build killed before that scene finished
    kept = {p.name: (p / "metadata.json").stat().st_mtime_ns for p in shards[1:]}
    rc, text = run_cli(["data", "build", "--engine", "ray", "--scenes", TINY_SCENES, "--seed", TINY_SEED,
                        "--out", out, "--quiet"])
    assert rc == 0, text
    assert json.loads((out / "manifest.json").read_text())["checksum"] == local["checksum"]
    assert {p.name: (p / "metadata.json").stat().st_mtime_ns for p in shards[1:]} == kept
    assert (shards[0] / "metadata.json").is_file()


def test_two_run_sweep_as_ray_tasks(local_ray, tiny_dataset, tmp_path):
    from mlflow.tracking import MlflowClient

    uri = "sqlite:///" + str(tmp_path / "mlflow.db")
    args = ["sweep", "--models", "most_frequent", "--seeds", "0,1", "--data", tiny_dataset, "--tracking-uri", uri,
            "--runs-dir", tmp_path / "runs", "--no-progress", "--engine", "ray", "--cpus-per-run", "1"]
    rc, text = run_cli(args)
    assert rc == 0, text
    assert "2 ran, 0 resumed, 0 skipped, 0 failed" in text
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("forscene-bench")
    children = client.search_runs([exp.experiment_id], filter_string="tags.`forscene.model` = 'most_frequent'")
    assert sorted(r.data.tags["seed"] for r in children) == ["0", "1"]
    assert all(r.info.status == "FINISHED" and "test/exact" in r.data.metrics for r in children)
    parent = {r.data.tags["mlflow.parentRunId"] for r in children}
    assert len(parent) == 1 and client.get_run(parent.pop()).data.tags["forscene.sweep_parent"] == "true"

    rc, text = run_cli(args)  # the resume rule holds: finished children are skipped
    assert rc == 0, text
    assert "0 ran, 0 resumed, 2 skipped, 0 failed" in text


def test_a_failed_task_is_reported_by_name(local_ray, tiny_dataset, tmp_path):
    from benchmark.engines.ray_engine import SweepRunner
    from benchmark.sweep import run_sweep
    from benchmark.train.config import resolve_config

    good = resolve_config("most_frequent", "quick", {"seed": 0, "data": str(tiny_dataset)})
    bad = resolve_config("force_direction", "quick", {"seed": 5, "data": str(tmp_path / "no-such-dataset")})
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        result = run_sweep("grid", [good, bad], {"models": ["most_frequent", "force_direction"], "seeds": [0, 5]},
                           tracking_uri="sqlite:///" + str(tmp_path / "mlflow.db"), runs_dir=tmp_path / "runs",
                           runner=SweepRunner(cpus_per_run=1))
    assert [o.status for o in result.outcomes] == ["ran", "failed"]
    assert "Ray task failed" in result.failed[0].error and "no-such-dataset" in result.failed[0].error
    assert "[2/2] force_direction seed 5: failed" in err.getvalue()


@pytest.mark.parametrize("command", [
    ["data", "build", "--engine", "ray", "--scenes", "2"],
    ["sweep", "--models", "most_frequent", "--seeds", "0", "--engine", "ray"],
])
def test_engine_ray_without_ray_says_how_to_install(command, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as without the extra
    monkeypatch.chdir(tmp_path)
    rc, text = run_cli([*command, *(["--out", tmp_path / "d"] if command[0] == "data" else
                                    ["--data", tmp_path / "d", "--runs-dir", tmp_path / "runs"])])
    assert rc == 2, text
    assert "pip install -e '.[ray]'" in text
    assert not (tmp_path / "d").exists() and not (tmp_path / "runs").exists()  # refused before any work
