"""A dataset folder that cannot be written in is read, never written: its input cache goes to the user cache."""

from __future__ import annotations

import os
import shutil

import pytest

from benchmark.data.format import load_manifest
from benchmark.inputs import cache as cache_module
from benchmark.inputs.cache import InputCache
from benchmark.inputs.config import InputConfig
from benchmark.inputs.datamodule import ForSceneDataModule


def _tree(folder):
    return sorted((str(p.relative_to(folder)), p.stat().st_size) for p in folder.rglob("*"))


@pytest.fixture()
def read_only_copy(tiny_dataset, tmp_path, monkeypatch):
    """A copy of the tiny dataset (no cache) that the input cache sees as unwritable."""
    copy = tmp_path / "ro"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    real = cache_module._writable
    monkeypatch.setattr(cache_module, "_writable", lambda folder: False if copy in (folder, *folder.parents)
                        else real(folder))
    return copy


def test_the_cache_of_a_read_only_dataset_is_in_the_user_cache(read_only_copy, tmp_path, monkeypatch):
    monkeypatch.setenv("FORSCENE_CACHE", str(tmp_path / "user"))
    before = _tree(read_only_copy)
    dm = ForSceneDataModule(read_only_copy, InputConfig(size=(16, 16)))
    dm.prepare_data()
    dm.setup("fit")
    checksum = load_manifest(read_only_copy)["checksum"]
    assert (tmp_path / "user" / "inputs" / checksum[:16] / "16x16" / "index.json").is_file()
    assert dm.cache.rgb.shape[1:3] == (16, 16) and len(dm.splits["train"]) > 0
    assert _tree(read_only_copy) == before  # nothing written in the dataset


def test_a_writable_dataset_keeps_its_cache_inside(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("FORSCENE_CACHE", str(tmp_path / "user"))
    copy = tmp_path / "rw"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    InputCache(copy, (16, 16)).ensure()
    assert (copy / "cache" / "16x16" / "index.json").is_file()
    assert not (tmp_path / "user" / "inputs").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through permission bits; the probe is tested above")
def test_a_chmod_read_only_dataset_really_is_not_written(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("FORSCENE_CACHE", str(tmp_path / "user"))
    copy = tmp_path / "chmod"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    copy.chmod(0o555)
    try:
        InputCache(copy, (16, 16)).ensure()
        assert not (copy / "cache").exists()
    finally:
        copy.chmod(0o755)
