"""The dataset checksum is verified: an edit after the build is refused, naming the changed file."""

from __future__ import annotations

import hashlib
import json
import os
import shutil

import pytest

from conftest import few_outcomes

from benchmark.cli.app import main
from benchmark.data.build import BuildConfig, build_dataset
from benchmark.data.verify import CACHE_NAME, verify_dataset
from benchmark.errors import DatasetError
from benchmark.sources import ProceduralSource


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify") / "ds"
    build_dataset(ProceduralSource(scenes=2), out, BuildConfig(seed=0, outcomes=few_outcomes()), workers=1,
                  progress=False)
    return out


@pytest.fixture
def dataset(pristine, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(pristine, out)
    return out


def _flip_a_byte(path, keep_mtime=False):
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    if keep_mtime:
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_an_untouched_dataset_verifies_and_its_checksum_is_the_files(dataset):
    manifest = verify_dataset(dataset, full=True)
    # a second implementation of the checksum, from the files themselves (not from the recorded hashes)
    h = hashlib.sha256()
    for sid in sorted(p.name for p in (dataset / "scenes").iterdir()):
        for f in sorted((dataset / "scenes" / sid).iterdir()):
            if f.name != "metadata.json":
                h.update(f"scenes/{sid}/{f.name}:{hashlib.sha256(f.read_bytes()).hexdigest()}\n".encode())
    h.update(f"pushes.parquet:{hashlib.sha256((dataset / 'pushes.parquet').read_bytes()).hexdigest()}\n".encode())
    h.update(f"outcomes.parquet:{hashlib.sha256((dataset / 'outcomes.parquet').read_bytes()).hexdigest()}\n".encode())
    assert manifest["checksum"] == h.hexdigest()
    assert (dataset / CACHE_NAME).is_file()
    assert verify_dataset(dataset)["checksum"] == manifest["checksum"]  # the fast path agrees


@pytest.mark.parametrize("rel", ["pushes.parquet", "scenes/proc-000001/rgb.png", "scenes/proc-000000/depth.png",
                                 "scenes/proc-000000/scene.json", "scenes/proc-000001/pushes.parquet"])
def test_an_edited_file_is_named(dataset, rel):
    verify_dataset(dataset)  # fills the cache: the edit must still be seen
    _flip_a_byte(dataset / rel)
    with pytest.raises(DatasetError, match=rel.replace("/", ".") + ".*edited after the build"):
        verify_dataset(dataset)


@pytest.fixture
def counted(monkeypatch):
    """The files ``verify_dataset`` hashes (the fast path's misses), in order; cleared with ``.clear()``."""
    from benchmark.data import verify

    hashed = []

    def sha256_file(path):
        hashed.append(path.relative_to(path.parents[2]).as_posix() if "scenes" in path.parts else path.name)
        return real(path)

    real = verify.sha256_file
    monkeypatch.setattr(verify, "sha256_file", sha256_file)
    return hashed


@pytest.fixture
def no_racy_window(monkeypatch):
    """The fast path as it is for stamps taken long before a check (the copy in ``dataset`` is seconds old)."""
    from benchmark.data import verify

    monkeypatch.setattr(verify, "RACY_NS", 0)


def _stamp_of(path):
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


def _forge_cache(dataset, rel, **fields):
    """Rewrite ``.verified.json`` so that ``rel``'s entry holds its current stamp with the old digest (what a file
    system whose clock did not tick, or someone editing the cache, would leave); ``fields`` override the top."""
    path = dataset / CACHE_NAME
    cache = json.loads(path.read_text())
    cache["files"][rel] = [*_stamp_of(dataset / rel), cache["files"][rel][-1]]
    cache.update(fields)
    path.write_text(json.dumps(cache))


def test_the_fast_path_rehashes_only_files_whose_stamp_changed(dataset, counted, no_racy_window):
    verify_dataset(dataset, full=True)
    n_files = len(counted)
    assert n_files == 2 * 7 + 2  # seven files per shard, the push table and the outcome table
    counted.clear()
    verify_dataset(dataset)
    assert counted == []  # nothing changed: nothing hashed
    target = dataset / "scenes" / "proc-000000" / "depth.png"
    os.utime(target, ns=(target.stat().st_atime_ns, target.stat().st_mtime_ns + 10**9))  # touched, same bytes
    verify_dataset(dataset)
    assert counted == ["scenes/proc-000000/depth.png"]
    counted.clear()
    verify_dataset(dataset, full=True)
    assert len(counted) == n_files


def test_the_fast_path_sees_an_edit_that_restores_size_and_modification_time(dataset, no_racy_window):
    verify_dataset(dataset)
    _flip_a_byte(dataset / "scenes" / "proc-000000" / "instances.png", keep_mtime=True)  # the status-change time moved
    with pytest.raises(DatasetError, match="proc-000000/instances.png: edited after the build"):
        verify_dataset(dataset)


def test_the_fast_path_trusts_its_cache_the_full_check_does_not(dataset, no_racy_window):
    import time

    rel = "scenes/proc-000001/rgb.png"
    verify_dataset(dataset)
    _flip_a_byte(dataset / rel, keep_mtime=True)
    with pytest.raises(DatasetError, match="proc-000001/rgb.png"):  # changed after the cached check began
        verify_dataset(dataset)
    _forge_cache(dataset, rel, started_ns=time.time_ns() + 10**10)  # the file's stamp, a check "after" the edit
    verify_dataset(dataset)  # trusted (documented: whoever rewrites the cache can do this)
    with pytest.raises(DatasetError, match="proc-000001/rgb.png: edited after the build"):
        verify_dataset(dataset, full=True)


def test_a_stamp_within_the_racy_window_of_its_check_is_not_trusted(dataset):
    """A file changed in the same clock tick as the check that stamped it may keep its stamp: a cached stamp less
    than RACY_NS older than its check is hashed again."""
    from benchmark.data.verify import RACY_NS

    rel = "scenes/proc-000000/scene.json"
    verify_dataset(dataset)
    _flip_a_byte(dataset / rel, keep_mtime=True)
    changed = (dataset / rel).stat().st_ctime_ns
    _forge_cache(dataset, rel, started_ns=changed + RACY_NS // 2)  # the stamp taken just after the write
    with pytest.raises(DatasetError, match="proc-000000/scene.json: edited after the build"):
        verify_dataset(dataset)
    _forge_cache(dataset, rel, started_ns=changed + 2 * RACY_NS)  # long after it: trusted
    verify_dataset(dataset)


def test_a_cache_of_another_build_or_an_older_format_is_ignored(dataset, counted, no_racy_window):
    rel = "scenes/proc-000001/trajectories.npz"
    verify_dataset(dataset)
    _flip_a_byte(dataset / rel, keep_mtime=True)
    _forge_cache(dataset, rel, checksum="0" * 64)
    with pytest.raises(DatasetError, match="trajectories.npz: edited after the build"):
        verify_dataset(dataset)
    _flip_a_byte(dataset / rel)  # back to the built bytes
    old = {k: [*v[:2], v[-1]] for k, v in json.loads((dataset / CACHE_NAME).read_text())["files"].items()}
    (dataset / CACHE_NAME).write_text(json.dumps({"checksum": "x", "files": old}))  # size, mtime, sha256
    counted.clear()
    verify_dataset(dataset)
    assert len(counted) == 2 * 7 + 2  # every file hashed again


def test_a_deleted_file_is_named(dataset):
    (dataset / "scenes" / "proc-000001" / "trajectories.npz").unlink()
    with pytest.raises(DatasetError, match="trajectories.npz: missing"):
        verify_dataset(dataset)


def test_an_edit_covered_in_the_shard_record_is_still_refused(dataset):
    image = dataset / "scenes" / "proc-000000" / "rgb.png"
    meta_path = dataset / "scenes" / "proc-000000" / "metadata.json"
    _flip_a_byte(image)
    meta = json.loads(meta_path.read_text())
    meta["files"]["rgb.png"] = hashlib.sha256(image.read_bytes()).hexdigest()
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="manifest.json: field 'checksum'"):
        verify_dataset(dataset, full=True)


def test_an_older_manifest_without_scene_order_or_table_hash_still_verifies(dataset):
    path = dataset / "manifest.json"
    manifest = json.loads(path.read_text())
    del manifest["scene_ids"], manifest["table_sha256"]
    path.write_text(json.dumps(manifest))
    assert verify_dataset(dataset, full=True)["checksum"] == manifest["checksum"]
    _flip_a_byte(dataset / "pushes.parquet")
    with pytest.raises(DatasetError, match="pushes.parquet"):
        verify_dataset(dataset)


def test_data_info_refuses_an_edited_dataset_unless_told_not_to_verify(dataset, capsys):
    _flip_a_byte(dataset / "scenes" / "proc-000001" / "rgb.png")
    assert main(["data", "info", str(dataset)]) == 2
    err = capsys.readouterr().err
    assert "proc-000001/rgb.png" in err and "--no-verify" in err
    assert main(["data", "info", str(dataset), "--no-verify"]) == 0
    assert "not verified" in capsys.readouterr().out


def _forscene_bench(*args, cwd):
    import subprocess
    import sys
    from pathlib import Path

    environ = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return subprocess.run([str(Path(sys.executable).with_name("forscene-bench")), *map(str, args)], cwd=cwd,
                          env=environ, capture_output=True, text=True, timeout=300, check=False)


@pytest.mark.parametrize("rel", ["scenes/proc-000000/depth.png", "scenes/proc-000001/rgb.png"])
def test_data_info_in_a_subprocess_names_a_corrupt_file(dataset, tmp_path, rel):
    verify_dataset(dataset)  # a warm cache: the fast path must still see it
    (dataset / rel).write_bytes(b"")  # zero bytes, as a failed copy leaves it
    proc = _forscene_bench("data", "info", dataset, cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("forscene-bench: error:")]
    assert str(dataset / rel) in line and "edited after the build" in line


def test_run_refuses_a_corrupt_depth_image_before_any_run_exists(dataset, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    _flip_a_byte(dataset / "scenes" / "proc-000001" / "depth.png", keep_mtime=True)
    store = tmp_path / "store"
    rc = main(["run", "--model", "most_frequent", "--data", str(dataset), "--tracking-uri",
               f"sqlite:///{store / 'mlflow.db'}", "--runs-dir", str(tmp_path / "runs"), "--no-progress"])
    assert rc == 2
    assert "proc-000001/depth.png: edited after the build" in capsys.readouterr().err
    assert not store.exists() and not (tmp_path / "runs").exists()
