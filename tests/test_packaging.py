"""What a wheel gets, asked of setuptools' own ``build_py`` on ``pyproject.toml`` (no build, nothing written): every
package folder of the suite, and the data files the code reads through ``importlib.resources`` (the paper's
reference numbers, the run profiles). An editable install finds files that are not declared, so these are the
tests that catch a file a wheel would lack. ``tests/test_wheel.py`` builds and runs the real wheel."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def build_py(monkeypatch):
    """setuptools' build_py command for this project, finalized from pyproject.toml, run from the repository root;
    ``include_package_data`` off so that only what ``package-data`` declares counts."""
    from setuptools.config.pyprojecttoml import apply_configuration
    from setuptools.dist import Distribution

    monkeypatch.chdir(REPO)
    dist = apply_configuration(Distribution(), REPO / "pyproject.toml")
    dist.include_package_data = False
    cmd = dist.get_command_obj("build_py")
    cmd.ensure_finalized()
    return cmd


def shipped_data(build_py) -> set[str]:
    """The data files a wheel gets, as paths inside the installed packages (``benchmark/profiles/quick.yaml``)."""
    return {f"{package.replace('.', '/')}/{name}" for package, _, _, names in build_py.data_files for name in names}


def test_the_reference_numbers_are_package_data_of_the_leaderboard(build_py):
    """benchmark/reference.yaml, what ``benchmark.leaderboard`` reads by default, is declared package data."""
    from importlib.resources import files

    from benchmark.leaderboard import load_reference, reference_file

    assert "benchmark/reference.yaml" in shipped_data(build_py)
    resource = files("benchmark").joinpath("reference.yaml")
    assert resource.is_file() and str(reference_file()) == str(resource)
    reference = load_reference()
    assert reference["table1"]["alexnet"] == 16.5 and set(reference["readings"]) == {"exact", "exact_moving"}


def test_the_run_profiles_are_package_data(build_py):
    assert {"benchmark/profiles/quick.yaml", "benchmark/profiles/paper.yaml"} <= shipped_data(build_py)


def test_the_zoo_table_is_package_data(build_py):
    """benchmark/train/model_table.json, what ``forscene-bench models`` reads, is declared package data."""
    assert "benchmark/train/model_table.json" in shipped_data(build_py)


def test_every_package_folder_is_declared(build_py):
    """Each folder of benchmark/ and baselines/ with an __init__.py is a declared package (a wheel has it)."""
    folders = {".".join(p.parent.relative_to(REPO).parts) for top in ("benchmark", "baselines")
               for p in (REPO / top).rglob("__init__.py") if "__pycache__" not in p.parts}
    assert folders <= set(build_py.packages), sorted(folders - set(build_py.packages))


def test_a_missing_reference_file_is_named(tmp_path):
    from benchmark.errors import UserError
    from benchmark.leaderboard import load_reference

    with pytest.raises(UserError, match="nope.yaml: no such file"):
        load_reference(tmp_path / "nope.yaml")
