"""The built wheel (not the editable install) works from a folder outside the checkout: `forscene-bench models`
and a tiny `run` (a few steps on the tiny dataset); it ships the profiles and only the suite's packages."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import tiny_sets

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "benchmark", "baselines", "configs")


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    """The wheel built from a copy of the sources (nothing written into the checkout), installed with
    ``pip install --no-deps --target``: paths of the wheel, the target folder and its console script."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(ROOT / name, src / name)
    dist = tmp / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(dist),
                    "-q"], check=True, capture_output=True, text=True)
    (wheel,) = dist.glob("forscene_bench-*.whl")
    target = tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(target), str(wheel), "-q"],
                   check=True, capture_output=True, text=True)
    return {"wheel": wheel, "target": target, "script": target / "bin" / "forscene-bench"}


def outside(installed, tmp_path, *argv, timeout=600):
    """Run a command in an empty folder outside the checkout with the wheel's copy first on the path."""
    env = {**os.environ, "PYTHONPATH": str(installed["target"])}
    env.pop("MLFLOW_TRACKING_URI", None)
    cwd = tmp_path / "elsewhere"
    cwd.mkdir(exist_ok=True)
    return subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_wheel_holds_the_suite_and_its_profiles_only(installed):
    names = zipfile.ZipFile(installed["wheel"]).namelist()
    top = {n.split("/", 1)[0] for n in names if not n.split("/", 1)[0].endswith(".dist-info")}
    assert top == {"benchmark", "baselines"}, top  # no speed / tests / benchmarks package
    assert {"benchmark/profiles/quick.yaml", "benchmark/profiles/paper.yaml"} <= set(names)
    assert "benchmark/files/atomic.py" in names and "benchmark/inputs/datamodule.py" in names


def test_installed_wheel_is_what_runs_outside_the_checkout(installed, tmp_path):
    code = "import benchmark, baselines, benchmark.train.config as c; print(benchmark.__file__); " \
           "print(baselines.__file__); print(c.profiles_dir())"
    r = outside(installed, tmp_path, sys.executable, "-c", code)
    assert r.returncode == 0, r.stderr
    for line in r.stdout.split():
        assert Path(line).resolve().is_relative_to(installed["target"].resolve()), line
    r = outside(installed, tmp_path, installed["script"], "models")
    assert r.returncode == 0, r.stderr
    assert "resnet_depth" in r.stdout and "alexnet" in r.stdout
    code = "import sys; from benchmark.cli import main; main(['models']); print('torch' in sys.modules)"
    r = outside(installed, tmp_path, sys.executable, "-c", code)  # the wheel's zoo table answers, as a checkout's
    assert r.returncode == 0 and r.stdout.split()[-1] == "False", r.stderr


def test_installed_wheel_runs_a_tiny_training(installed, tmp_path, tiny_dataset):
    sets = sum((["--set", s] for s in tiny_sets()), [])
    r = outside(installed, tmp_path, installed["script"], "run", "--model", "resnet_depth", "--data", tiny_dataset,
                "--max-steps", "3", "--no-progress", "--seed", "1", *sets)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "MLflow run id:" in r.stdout and "exact" in r.stdout
    assert (tmp_path / "elsewhere" / "runs" / "mlflow.db").is_file()  # the runs folder of the current directory
