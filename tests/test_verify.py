"""The dataset checksum is verified: an edit after the build is refused, naming the changed file."""

from __future__ import annotations

import hashlib
import json
import os
import shutil

import pytest

from benchmark.cli.app import main
from benchmark.data.build import BuildConfig, build_dataset
from benchmark.data.verify import CACHE_NAME, verify_dataset
from benchmark.errors import DatasetError
from benchmark.sources import ProceduralSource


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify") / "ds"
    build_dataset(ProceduralSource(scenes=2), out, BuildConfig(seed=0), workers=1, progress=False)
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


def test_the_fast_path_trusts_size_and_time_the_full_check_does_not(dataset):
    verify_dataset(dataset)
    _flip_a_byte(dataset / "scenes" / "proc-000000" / "instances.png", keep_mtime=True)
    verify_dataset(dataset)  # same size and time: trusted (documented)
    with pytest.raises(DatasetError, match="instances.png"):
        verify_dataset(dataset, full=True)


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
