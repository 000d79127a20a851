"""The rule floors and the physics oracle: hand-worked tables, the noise-free oracle reproducing a real build,
and a rule run through `forscene-bench run` (floors printed, split sizes logged)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from baselines.physics_oracle import PhysicsOracle, perturb_scene
from baselines.rules import (
    Chance,
    ForceDirection,
    ForceLookup,
    MostFrequent,
    azimuth_class,
    repeat_direction,
)
from benchmark.labels.directions import STOP

S = STOP


def table(rows):
    """A push table from (azimuth_deg, level, |J| along the azimuth, labels) rows."""
    out = []
    for az, level, j, labels in rows:
        labels = list(labels) + [S] * (6 - len(labels))
        rad = np.deg2rad(az)
        out.append({"azimuth_deg": az, "level": level, "force_x": j * np.cos(rad), "force_y": j * np.sin(rad),
                    "force_z": 0.0, **{f"label_{t}": v for t, v in enumerate(labels)}})
    return pd.DataFrame(out)


def test_azimuth_class_rounds_to_the_nearest_45_degrees():
    np.testing.assert_array_equal(azimuth_class([0, 22.4, 22.6, 90, 337.6, 359, -44, 180]), [0, 0, 1, 2, 0, 0, 7, 4])
    np.testing.assert_array_equal(repeat_direction(np.array([3, 5]), np.array([2, 0])),
                                  [[3, 3, S, S, S, S], [S] * 6])


def test_force_direction_picks_n_per_level_on_the_training_pushes():
    # level 1: two pushes move once along the force, one not at all -> n = 1 (2 of 3 right)
    # level 2: moves twice along the force (2 of 3), one three times -> n = 2
    train = table([(0, 1, 0.1, [0]), (90, 1, 0.1, [2]), (180, 1, 0.1, []),
                   (45, 2, 0.2, [1, 1]), (270, 2, 0.2, [6, 6]), (0, 2, 0.2, [0, 0, 0])])
    rule = ForceDirection().fit(train)
    assert rule.n_by_level == {1: 1, 2: 2}
    test = table([(135, 1, 0.1, [3]), (315, 2, 0.2, [7, 7]), (10, 3, 0.3, [0])])  # level 3 unseen: n of all
    assert rule.n_all == 1  # over all six: n=1 right twice, n=2 twice -> ties go to the smaller n
    np.testing.assert_array_equal(rule.predict(test), [[3, S, S, S, S, S], [7, 7, S, S, S, S], [0, S, S, S, S, S]])


def test_most_frequent_and_its_tie_rule():
    train = table([(0, 1, 0.1, [0]), (0, 1, 0.1, [0]), (0, 1, 0.1, [2, 2]), (0, 1, 0.1, [2, 2])])
    pred = MostFrequent().fit(train).predict(table([(0, 1, 0.1, [])] * 3))
    np.testing.assert_array_equal(pred, [[0, S, S, S, S, S]] * 3)  # tie: [0, S...] < [2, 2, ...]


def test_chance_draws_lengths_from_training_and_is_seeded():
    train = table([(0, 1, 0.1, [])] * 3 + [(0, 1, 0.1, [5, 5])])  # P(0 moves) = 3/4, P(2 moves) = 1/4
    rule = Chance(seed=7).fit(train)
    np.testing.assert_allclose(rule.length_p, [0.75, 0, 0.25, 0, 0, 0, 0])
    test = table([(0, 1, 0.1, [])] * 4000)
    pred = rule.predict(test)
    moves = (pred != S).sum(axis=1)
    assert set(np.unique(moves)) == {0, 2} and abs((moves == 0).mean() - 0.75) < 0.03
    assert set(np.unique(pred[pred != S])) == set(range(17))  # each step uniform over the 17 directions
    np.testing.assert_array_equal(pred, Chance(seed=7).fit(train).predict(test))
    assert not np.array_equal(pred, Chance(seed=8).fit(train).predict(test))


def test_force_lookup_uses_azimuth_and_impulse_cells():
    weak, strong = [(0, 1, 0.1, [0])] * 5, [(0, 1, 1.0, [0, 0, 0])] * 5
    rule = ForceLookup(bins=2, min_count=5).fit(table(weak + strong))
    pred = rule.predict(table([(0, 2, 0.1, []), (0, 2, 1.0, []), (180, 2, 1.0, [])]))
    np.testing.assert_array_equal(pred[0], [0, S, S, S, S, S])
    np.testing.assert_array_equal(pred[1], [0, 0, 0, S, S, S])
    np.testing.assert_array_equal(pred[2][0], 4)  # an empty cell falls back to force_direction's azimuth class


@pytest.fixture(scope="module")
def oracle_inputs(tiny_dataset):
    from benchmark.data.format import load_pushes

    pushes = load_pushes(tiny_dataset)
    return tiny_dataset, pushes[pushes["split"] == "test"].reset_index(drop=True)


def test_noise_free_oracle_reproduces_every_stored_label(oracle_inputs):
    data, test = oracle_inputs
    preds = PhysicsOracle(seed=0, data_dir=str(data), noise=0.0, workers=1).predict(test)
    truth = test[[f"label_{t}" for t in range(6)]].to_numpy()
    assert len(test) > 20
    np.testing.assert_array_equal(preds, truth)  # 100.0 % exact: the dataset is reproducible


def test_noisy_oracle_is_seeded_and_moves_the_boxes(oracle_inputs):
    from benchmark.scenes.model import load_scene

    data, test = oracle_inputs
    scene = load_scene(data / "scenes" / test["scene_id"].iloc[0] / "scene.json")
    a, moved = perturb_scene(scene, np.random.default_rng(1), 0.02, 3.0, 0.05)
    b, _ = perturb_scene(scene, np.random.default_rng(1), 0.02, 3.0, 0.05)
    shifts = [np.linalg.norm(o.box.center[:2] - s.box.center[:2]) for o, s in zip(a.objects, scene.objects)]
    assert 0 < np.mean(shifts) < 0.1 and all(o.box.bottom == pytest.approx(s.box.bottom) for o, s in zip(a.objects, scene.objects))
    assert all(np.array_equal(x.box.center, y.box.center) for x, y in zip(a.objects, b.objects))
    assert len(moved) == len(scene.objects)
    first = PhysicsOracle(seed=0, data_dir=str(data), workers=1).predict(test)
    np.testing.assert_array_equal(first, PhysicsOracle(seed=0, data_dir=str(data), workers=2).predict(test))


def test_a_rule_runs_like_any_model(capsys, tiny_dataset, mlflow_store, tmp_path):
    import mlflow

    from benchmark import cli

    rc = cli.main(["run", "--model", "force_direction", "--data", str(tiny_dataset), "--tracking-uri", mlflow_store,
                   "--runs-dir", str(tmp_path / "runs")])
    out = capsys.readouterr().out
    assert rc == 0
    header = out.splitlines()[0]
    assert "force_direction" in header and "most_frequent" in header
    run_id = out.split("MLflow run id: ")[1].split()[0]
    run = mlflow.tracking.MlflowClient(mlflow_store).get_run(run_id)
    from benchmark.data.format import load_pushes

    counts = load_pushes(tiny_dataset)["split"].value_counts()
    assert run.data.params["n_train"] == str(counts["train"]) and run.data.params["n_test"] == str(counts["test"])
    assert "floor/most_frequent/exact" in run.data.metrics and run.info.status == "FINISHED"


def test_a_rule_refuses_unknown_kwargs_before_anything_is_created(capsys, tiny_dataset, tmp_path):
    from benchmark import cli

    rc = cli.main(["run", "--model", "force_direction", "--data", str(tiny_dataset), "--set", "model_kwargs.bins=3",
                   "--tracking-uri", "sqlite:///" + str(tmp_path / "m.db"), "--runs-dir", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert rc == 2 and "model 'force_direction': bad model_kwargs" in err and "bins" in err
    assert not (tmp_path / "m.db").exists() and not (tmp_path / "runs").exists()


def test_force_lookup_per_step_decoding_differs_from_the_sequence_mode():
    """One cell: (0, 0) x3, (0, 1, 1) x2, (2, 1, 1) x2. The most frequent sequence is (0, 0); the per-step modes
    are 0 (5 of 7), 1 (4 of 7), 1 (4 of 7), stop: (0, 1, 1), a sequence that only 2 of the 7 pushes made."""
    rows = [(0, 1, 0.5, [0, 0])] * 3 + [(0, 1, 0.5, [0, 1, 1])] * 2 + [(0, 1, 0.5, [2, 1, 1])] * 2
    query = table([(0, 1, 0.5, [])])
    joint = ForceLookup(bins=1, min_count=5).fit(table(rows))
    per_step = ForceLookup(bins=1, min_count=5, decode="per_step").fit(table(rows))
    np.testing.assert_array_equal(joint.predict(query)[0], [0, 0, S, S, S, S])
    np.testing.assert_array_equal(per_step.predict(query)[0], [0, 1, 1, S, S, S])
    assert per_step.state()["decode"] == "per_step"
    with pytest.raises(ValueError, match="decode"):
        ForceLookup(decode="beam")
