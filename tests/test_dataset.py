"""The dataset on disk: format, determinism, splits, resume after a kill, refusing other formats."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import few_outcomes

from benchmark.data.build import BuildConfig, build_dataset
from benchmark.files.atomic import TMP_MARK
from benchmark.data.format import FORMAT_VERSION, LABEL_COLUMNS, PUSH_COLUMNS, load_manifest, load_pushes
from benchmark.errors import DatasetError
from benchmark.labels.directions import DIRECTIONS, STOP, label_sequence
from benchmark.scenes.splits import SPLIT_COUNTS, hash_split
from benchmark.sources import ProceduralSource

SCENES = 3


def _build(out, seed=0, scenes=SCENES, workers=1):
    return build_dataset(ProceduralSource(scenes=scenes), out, BuildConfig(seed=seed, outcomes=few_outcomes()),
                         workers=workers, progress=False)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "a"
    return out, _build(out)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "manifest.json"}


def test_layout_manifest_and_table(built):
    out, manifest = built
    assert manifest["format_version"] == FORMAT_VERSION and load_manifest(out)["checksum"] == manifest["checksum"]
    np.testing.assert_allclose(manifest["labels"]["directions"], DIRECTIONS, atol=1e-12)
    assert manifest["seed"] == 0 and "pybullet" in manifest["package_versions"]
    assert manifest["build"]["physics"]["dt"] == pytest.approx(1 / 60)
    table = load_pushes(out)
    assert list(table.columns) == PUSH_COLUMNS
    assert len(table) == manifest["counts"]["pushes"] > 0
    assert table["push_id"].is_unique
    for sid in table["scene_id"].unique():
        folder = out / "scenes" / sid
        for name in ("scene.json", "rgb.png", "depth.png", "instances.png", "pushes.parquet", "outcomes.parquet",
                     "trajectories.npz", "metadata.json"):
            assert (folder / name).is_file(), name
    # 3 levels: the same direction at 1x, 2x, 3x
    first = table.groupby(["scene_id", "object_id", "point_index"])
    for _, g in first:
        assert sorted(g["level"]) == [1, 2, 3]
        assert g["azimuth_deg"].nunique() == 1
        forces = g[["force_x", "force_y", "force_z"]].to_numpy() / g["level"].to_numpy()[:, None]
        np.testing.assert_allclose(forces, forces[:1].repeat(len(g), 0), atol=1e-9)
        np.testing.assert_allclose(g["force_z"], 0.0)


def test_labels_are_recomputable_from_the_raw_velocities(built):
    out, manifest = built
    table = load_pushes(out)
    stop_speed = manifest["labels"]["stop_speed"]
    for _, row in table.iterrows():
        v = np.asarray(row["velocities"]).reshape(6, 3)
        np.testing.assert_array_equal(label_sequence(v, stop_speed), row[LABEL_COLUMNS].to_numpy(int))


def test_trajectories_are_kept(built):
    out, _ = built
    table = load_pushes(out)
    row = table.iloc[0]
    traj = np.load(out / "scenes" / row["scene_id"] / "trajectories.npz")
    key = row["push_id"].replace("/", ":")
    assert traj[f"{key}:position"].shape == (row["ticks"], 3)
    assert traj[f"{key}:orientation"].shape == (row["ticks"], 4)
    v = traj[f"{key}:linear_velocity"]
    np.testing.assert_allclose(v[0], np.asarray(row["velocities"][:3]), atol=1e-5)  # tick 1 is the first sample


def test_same_seed_byte_identical_other_seed_differs(built, tmp_path):
    out, manifest = built
    again = _build(tmp_path / "b", workers=2)  # parallel build gives the same bytes as the serial one
    assert again["checksum"] == manifest["checksum"]
    assert _files(out) == _files(tmp_path / "b")
    other = _build(tmp_path / "c", seed=1)
    assert other["checksum"] != manifest["checksum"]
    assert (tmp_path / "c/scenes/proc-000000/rgb.png").read_bytes() != (out / "scenes/proc-000000/rgb.png").read_bytes()


def test_extending_a_dataset_keeps_scenes_and_splits(built, tmp_path):
    out, _ = built
    _build(tmp_path / "more", scenes=SCENES + 2)
    small, big = load_pushes(out), load_pushes(tmp_path / "more")
    pd.testing.assert_frame_equal(small, big[big["scene_id"].isin(small["scene_id"])].reset_index(drop=True))


def test_split_is_a_pure_function_in_the_paper_proportions():
    ids = [f"proc-{i:06d}" for i in range(20000)]
    splits = [hash_split(s, 0) for s in ids]
    assert splits == [hash_split(s, 0) for s in ids]
    total = sum(SPLIT_COUNTS.values())
    for name, count in SPLIT_COUNTS.items():
        assert splits.count(name) / len(ids) == pytest.approx(count / total, abs=0.015)
    assert splits != [hash_split(s, 1) for s in ids]


def test_resume_after_a_kill_equals_an_uninterrupted_build(built, tmp_path):
    out, manifest = built
    target = tmp_path / "killed"
    code = ("import sys; from benchmark.data.build import BuildConfig, OutcomeConfig, build_dataset; "
            "from benchmark.sources import ProceduralSource;"
            f"build_dataset(ProceduralSource(scenes={SCENES}), sys.argv[1], "
            f"BuildConfig(seed=0, outcomes=OutcomeConfig(samples={few_outcomes().samples})), progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(target)], cwd=Path(__file__).parents[1])
    deadline = time.time() + 120
    while time.time() < deadline and not list((target / "scenes").glob("proc-*")):
        time.sleep(0.005)  # kill as soon as the first shard is complete: the others are mid-way or not begun
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (target / "manifest.json").exists(), "the kill came too late to test resuming"
    resumed = _build(target)
    assert resumed["checksum"] == manifest["checksum"]
    assert _files(target) == _files(out)
    assert not list((target / "scenes").glob(f"*{TMP_MARK}*"))


def test_a_crash_mid_shard_leaves_nothing_that_reads_as_valid(built, tmp_path, monkeypatch):
    import benchmark.data.build as ds

    out, manifest = built
    target = tmp_path / "crash"
    real = ds.write_json
    calls = {"n": 0}

    def failing(path, obj, **kw):  # fail while writing the second shard's metadata (its last file)
        if Path(path).name == "metadata.json":
            calls["n"] += 1
            if calls["n"] == 2:
                raise OSError("disk full")
        return real(path, obj, **kw)

    monkeypatch.setattr(ds, "write_json", failing)
    with pytest.raises(OSError):
        _build(target)
    monkeypatch.setattr(ds, "write_json", real)
    complete = [p.name for p in (target / "scenes").iterdir() if not p.name.startswith(".")]
    assert complete == ["proc-000000"]
    with pytest.raises(DatasetError, match="manifest.json"):
        load_manifest(target)
    assert _build(target)["checksum"] == manifest["checksum"]


def test_refuses_a_folder_of_another_format_version(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "manifest.json").write_text(json.dumps({"format_version": "forscene-dataset/0"}))
    with pytest.raises(DatasetError, match="format_version"):
        _build(tmp_path / "old")
    assert sorted(p.name for p in (tmp_path / "old").iterdir()) == ["manifest.json"]
    with pytest.raises(DatasetError, match="format_version"):
        load_manifest(tmp_path / "old")


def test_label_distribution_is_sane(built):
    out, _ = built
    table = load_pushes(out)
    no_motion = (table["label_0"] == STOP).mean()
    assert no_motion < 0.5
    assert table["seq_len"].max() >= 4


def test_progress_on_a_log_is_a_line_every_few_percent(capsys):
    from benchmark.data.build import progress_bar

    bar = progress_bar(200, 0, "scenes", enabled=True)  # pytest's stderr is not a terminal
    for _ in range(200):
        bar.update()
    bar.close()
    lines = capsys.readouterr().err.splitlines()
    assert "\r" not in "".join(lines) and len(lines) == 20  # 5 %, 10 %, ..., 100 %
    assert lines[0].startswith("scenes: 10/200 (5%)") and lines[-1].startswith("scenes: 200/200 (100%)")
