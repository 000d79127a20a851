"""Dataset format 3: the content identity, the block split, push events, free-space labels and outcome
distributions, on small data the tests make themselves (hand-written scenes and 3-scene builds)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmark.data.build import BuildConfig, OutcomeConfig, WriterSettings, build_dataset, outcome_distribution
from benchmark.data.format import FORMAT_VERSION, LABEL_COLUMNS, OUTCOME_COLUMNS, check_simulator, load_manifest
from benchmark.data.verify import verify_dataset
from benchmark.errors import DatasetError
from benchmark.labels.directions import STOP, label_sequence
from benchmark.scenes.model import load_scene
from benchmark.scenes.splits import block_pattern, block_split
from benchmark.sim.noise import Noise
from benchmark.sim.physics import PhysicsConfig, Simulator, free_space_scene
from benchmark.sources import ProceduralSource

FIGURE2 = Path(__file__).parent / "scenes" / "figure2.json"
FEW = OutcomeConfig(samples=3)  # enough re-simulations to test the format, cheap enough for the suite


def _build(out, writer=WriterSettings(), scenes=3, seed=0, outcomes=FEW):
    config = BuildConfig(seed=seed, outcomes=outcomes, writer=writer)
    return build_dataset(ProceduralSource(scenes=scenes), out, config, workers=1, progress=False)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The same 3-scene dataset written twice with different writer settings."""
    root = tmp_path_factory.mktemp("ds3")
    a = _build(root / "a")
    b = _build(root / "b", WriterSettings(parquet_compression="zstd", parquet_row_group_size=7, png_compression=9))
    return root / "a", a, root / "b", b


# ---- identity ------------------------------------------------------------------------------------------------
def test_other_writer_settings_give_other_bytes_but_the_same_dataset_id(pair):
    a_dir, a, b_dir, b = pair
    assert a["format_version"] == b["format_version"] == FORMAT_VERSION == "forscene-dataset/3"
    assert a["dataset_id"] == b["dataset_id"]
    assert a["checksum"] != b["checksum"]  # the bytes differ ...
    sid = a["scene_ids"][0]
    for name in ("rgb.png", "depth.png", "pushes.parquet"):
        assert (a_dir / "scenes" / sid / name).read_bytes() != (b_dir / "scenes" / sid / name).read_bytes(), name
    assert (a_dir / "pushes.parquet").read_bytes() != (b_dir / "pushes.parquet").read_bytes()
    # ... and both verify, content included
    assert verify_dataset(a_dir, full=True)["dataset_id"] == verify_dataset(b_dir, full=True)["dataset_id"]


def test_the_dataset_id_changes_with_the_content(pair, tmp_path):
    _, a, _, _ = pair
    other_seed = _build(tmp_path / "s1", seed=1)
    assert other_seed["dataset_id"] != a["dataset_id"]


def test_full_verify_recomputes_the_id_from_the_content(pair, tmp_path):
    a_dir, a, _, _ = pair
    copy = tmp_path / "copy"
    shutil.copytree(a_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["dataset_id"] = "0" * 64
    (copy / "manifest.json").write_text(json.dumps(manifest))
    verify_dataset(copy)  # the fast path checks the bytes only
    with pytest.raises(DatasetError, match="field 'dataset_id' is 000000000000, the files' content gives "
                                           + a["dataset_id"][:12]):
        verify_dataset(copy, full=True)


def test_an_edited_outcome_table_is_named(pair, tmp_path):
    a_dir, _, _, _ = pair
    copy = tmp_path / "copy"
    shutil.copytree(a_dir, copy)
    table = pd.read_parquet(copy / "outcomes.parquet")
    table.loc[0, "count"] += 1
    table.to_parquet(copy / "outcomes.parquet", index=False)
    with pytest.raises(DatasetError, match=r"outcomes\.parquet: edited after the build"):
        verify_dataset(copy, full=True)


def test_a_format_2_dataset_is_refused_with_how_to_rebuild(pair, tmp_path):
    a_dir, _, _, _ = pair
    copy = tmp_path / "old"
    shutil.copytree(a_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["format_version"] = "forscene-dataset/2"
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"'forscene-dataset/2'.*rebuild it"):
        load_manifest(copy)


def test_a_resumed_build_refuses_shards_of_another_pybullet(pair, tmp_path):
    a_dir, _, _, _ = pair
    copy = tmp_path / "resume"
    shutil.copytree(a_dir, copy)
    for name in ("manifest.json", "pushes.parquet", "outcomes.parquet", ".verified.json"):  # killed before the gather
        (copy / name).unlink(missing_ok=True)
    meta_path = copy / "scenes" / "proc-000000" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["pybullet"] = "0.0.1"
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"field 'pybullet' is '0\.0\.1', this environment has pybullet"):
        _build(copy)


def test_a_dataset_of_another_pybullet_is_warned_about():
    manifest = {"package_versions": {"pybullet": "0.0.1"}}
    warning = check_simulator(manifest, "ds")
    assert warning.startswith("ds: simulated with pybullet 0.0.1, this environment has pybullet ")
    with pytest.raises(DatasetError, match="simulated with pybullet 0.0.1"):
        check_simulator(manifest, "ds", strict=True)
    import pybullet  # noqa: F401  (installed: the versions agree)
    from benchmark.data.format import pybullet_version

    assert check_simulator({"package_versions": {"pybullet": pybullet_version()}}, "ds") is None


# ---- the split -----------------------------------------------------------------------------------------------
def test_every_block_of_ten_holds_5_1_4_and_starts_with_one_of_each():
    for seed in (0, 1, 17):
        for block in range(20):
            pattern = block_pattern(block, seed)
            assert sorted(pattern[:3]) == ["test", "train", "val"]
            assert [pattern.count(s) for s in ("train", "val", "test")] == [5, 1, 4]


def test_three_scenes_have_every_split_and_extending_moves_none(pair):
    _, a, _, _ = pair
    assert a["counts"]["scenes_by_split"] == {"test": 1, "train": 1, "val": 1}
    assert [block_split(i, 0) for i in range(25)][:13] == [block_split(i, 0) for i in range(13)]


# ---- table, events, outcomes in a build ----------------------------------------------------------------------
def test_val_and_test_pushes_carry_distributions_that_sum_to_k(pair):
    a_dir, a, _, _ = pair
    table = pd.read_parquet(a_dir / "pushes.parquet")
    outcomes = pd.read_parquet(a_dir / "outcomes.parquet")
    assert list(outcomes.columns) == OUTCOME_COLUMNS
    k = table.set_index("push_id")["n_outcomes"]
    assert (k[table.set_index("push_id")["split"] == "train"] == 0).all()
    assert (k[table.set_index("push_id")["split"] != "train"] == FEW.samples).all()
    sums = outcomes.groupby("push_id")["count"].sum()
    assert set(sums.index) == set(table.loc[table["split"] != "train", "push_id"])
    assert (sums == FEW.samples).all()
    assert a["counts"]["outcome_rows"] == len(outcomes)
    assert a["build"]["outcomes"] == {"samples": 3, "noise": {"centre_m": 0.01, "yaw_deg": 1.5, "size": 0.025},
                                      "splits": ["val", "test"]}
    assert not outcomes.duplicated(["push_id", *LABEL_COLUMNS]).any()  # each distinct sequence once


def test_scene_decided_is_label_against_free_label(pair):
    a_dir, _, _, _ = pair
    table = pd.read_parquet(a_dir / "pushes.parquet")
    free = table[[f"free_label_{t}" for t in range(6)]].to_numpy()
    label = table[LABEL_COLUMNS].to_numpy()
    np.testing.assert_array_equal(table["scene_decided"].to_numpy(), (free != label).any(axis=1))
    assert table["touched_object"].tolist() == [s != "" for s in table["touched_objects"]]


# ---- events on a hand-written scene ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def figure2():
    scene = load_scene(FIGURE2)
    with Simulator(scene, PhysicsConfig()) as sim:
        yield scene, sim


def test_a_free_box_moves_and_touches_nothing(figure2):
    scene, sim = figure2
    box = scene.object(4).box
    ev = sim.push(4, [box.center[0] - 0.2, box.center[1], 0.2], [0.8, 0.0, 0.0], events=True).events
    assert ev.moved and not ev.touched_wall and ev.touched_objects == () and not ev.fell and not ev.toppled
    assert ev.displacement_m > 0.05


def test_a_box_pushed_into_the_wall_touches_it_and_its_free_label_moves(figure2):
    scene, sim = figure2
    box = scene.object(1).box  # flush against the back wall
    point, impulse = [box.center[0], box.center[1] - 0.2, 0.2], [0.0, 1.2, 0.0]
    traj = sim.push(1, point, impulse, events=True)
    assert traj.events.touched_wall and not traj.events.moved
    assert label_sequence(traj.sampled_velocities()).tolist() == [STOP] * 6
    free, offset = free_space_scene(scene, 1)
    assert [o.id for o in free.objects] == [1] and free.layout is None and offset.tolist() == [0.0, 0.0, 0.0]
    with Simulator(free, PhysicsConfig()) as alone:
        free_label = label_sequence(alone.push(1, np.asarray(point) + offset, impulse).sampled_velocities())
    assert free_label[0] == 2  # away: in free space the same push moves it


def test_a_cup_pushed_off_the_desk_falls_and_its_free_copy_stands_at_z0(figure2):
    scene, sim = figure2
    cup = scene.object(3).box  # 1 cm from the desk's edge
    ev = sim.push(3, [cup.center[0] - 0.04, cup.center[1], cup.center[2]], [0.6, 0.0, 0.0], events=True).events
    assert ev.fell and ev.moved
    free, offset = free_space_scene(scene, 3)
    assert offset[2] == pytest.approx(-(0.8 - 0.05))  # the cup's bottom (on the desk top) goes to the floor
    assert free.objects[0].box.bottom == pytest.approx(0.0)


def test_a_box_pushed_into_another_names_it(figure2):
    scene, sim = figure2
    box = scene.object(6).box  # 5 cm in front of the counter (object 7)
    ev = sim.push(6, [box.center[0], box.center[1] + 0.2, 0.2], [0.0, -2.0, 0.0], events=True).events
    assert ev.touched_objects == (7,) and not ev.touched_wall


def test_a_tall_box_pushed_high_topples():
    from benchmark.scenes.model import Box, Camera, Scene, SceneObject

    camera = Camera.look(640, 480, 520.0, [0.0, -2.0, 1.2], 20.0)
    pole = SceneObject(1, "box", Box(np.array([0.0, 1.0, 0.5]), np.array([0.05, 0.05, 0.5]), 0.0))
    with Simulator(Scene("pole", camera, [pole], None), PhysicsConfig()) as sim:
        ev = sim.push(1, [-0.05, 1.0, 0.95], [1.0, 0.0, 0.0], events=True).events
    assert ev.toppled and ev.max_tilt_deg > 45.0 and not ev.fell


# ---- outcome distributions -------------------------------------------------------------------------------------
def test_zero_noise_reproduces_the_label_k_times_and_the_cap_changes_nothing(figure2):
    scene, sim = figure2
    box = scene.object(4).box
    pushes = [(4, np.array([box.center[0] - 0.2, box.center[1], 0.2]), np.array([0.8, 0.0, 0.0])),
              (1, np.array([-1.2, 2.2, 0.2]), np.array([0.0, 1.2, 0.0]))]
    labels = [tuple(label_sequence(sim.push(o, p, j).sampled_velocities()).tolist()) for o, p, j in pushes]
    config = replace(BuildConfig(), outcomes=OutcomeConfig(samples=4, noise=Noise(0.0, 0.0, 0.0)))
    dists = outcome_distribution(scene, pushes, np.random.default_rng(0), config)
    assert dists == [{labels[0]: 4}, {labels[1]: 4}]


def test_distributions_are_seeded_and_noise_spreads_them(figure2):
    scene, _ = figure2
    cup = scene.object(3).box
    pushes = [(3, np.array([cup.center[0] - 0.04, cup.center[1], cup.center[2]]), np.array([0.3, 0.0, 0.0]))]
    config = replace(BuildConfig(), outcomes=OutcomeConfig(samples=8, noise=Noise(0.03, 5.0, 0.05)))
    one = outcome_distribution(scene, pushes, np.random.default_rng(5), config)
    two = outcome_distribution(scene, pushes, np.random.default_rng(5), config)
    assert one == two and sum(one[0].values()) == 8


def test_simulate_prints_events_free_label_and_the_distribution(capsys):
    from benchmark.cli import main

    rc = main(["simulate", "--scene", str(FIGURE2), "--object", "1", "--point=-1.2,2.2,0.2", "--force=0,1.2,0",
               "--samples", "3", "--seed", "4"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["events"]["touched_wall"] is True and out["events"]["moved"] is False
    assert out["scene_decided"] is True and out["free_space_labels"][0] == 2
    assert out["outcomes"]["samples"] == 3 and sum(s["share"] for s in out["outcomes"]["sequences"]) == pytest.approx(1)


def test_data_info_prints_the_id_events_and_outcomes(pair, capsys):
    from benchmark.cli import main

    a_dir, a, _, _ = pair
    assert main(["data", "info", str(a_dir)]) == 0
    out = capsys.readouterr().out
    assert f"ID {a['dataset_id'][:12]}" in out
    assert "scene_decided" in out and "touched_wall" in out
    assert "3 re-simulations each" in out
