"""The evaluation protocol: every run names it, the leaderboard never ranks two network protocols in one table,
ablations and probes go to their own table, each row's difference to the strongest floor on hand-computed
pushes, the validation record a protocol is chosen from, and the mirror average of a regression."""

from __future__ import annotations

import contextlib
import io
import re

import numpy as np
import pandas as pd
import pytest
import torch

from benchmark import cli
from benchmark.data.format import labels_of, load_pushes
from benchmark.errors import ConfigError
from benchmark.leaderboard import Record, build, method_of
from conftest import load_script, tiny_sets

STOP = 17


def run_cli(args) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main([str(a) for a in args])
    return rc, out.getvalue()


# ----------------------------------------------------------------------------- the run records its protocol


@pytest.fixture(scope="module")
def runs(tiny_dataset, tmp_path_factory) -> dict:
    """A tiny alexnet run at the quick profile's protocol that validates every 2 steps, and one selecting its
    best checkpoint without the mirror average."""
    root = tmp_path_factory.mktemp("protocol")
    uri = "sqlite:///" + str(root / "mlflow.db")
    out = {"uri": uri, "root": root}
    for name, extra in (("last_mirror", dict(model_selection=False, val_every_n_steps=2)),
                        ("best_plain", dict(model_selection=True, eval_mirror=False))):
        rc, text = run_cli(["run", "--model", "alexnet", "--data", tiny_dataset, "--tracking-uri", uri,
                            "--runs-dir", root / "runs", "--max-steps", 4, "--no-progress",
                            *sum((["--set", s] for s in tiny_sets(**extra)), [])])
        assert rc == 0, text
        out[name] = re.search(r"MLflow run id: (\w+)", text).group(1)
    return out


def test_every_run_names_its_protocol(runs):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=runs["uri"])
    tags = client.get_run(runs["last_mirror"]).data.tags
    assert (tags["forscene.protocol"], tags["forscene.selection"], tags["forscene.test_time_augmentation"]) == \
        ("last+mirror", "last", "mirror")
    tags = client.get_run(runs["best_plain"]).data.tags
    assert tags["forscene.protocol"] == "best_val+none"


def test_validations_on_a_fixed_schedule_keep_per_push_predictions(runs, tiny_dataset):
    from mlflow.tracking import MlflowClient

    from benchmark.train.protocol import load_validations

    client = MlflowClient(tracking_uri=runs["uri"])
    run = client.get_run(runs["last_mirror"])
    history = load_validations(runs["root"] / "runs" / runs["last_mirror"] / "validation")
    assert sorted(history) == [2, 4]  # every 2 steps up to max_steps 4, the last one on the tested weights
    table = load_pushes(tiny_dataset)
    val = table[table["split"] == "val"].reset_index(drop=True)
    for step in (2, 4):
        h = history[step]
        np.testing.assert_array_equal(h["labels"], labels_of(val))  # validation-table order
        assert h["pred"].shape == h["pred_no_tta"].shape == (len(val), 6)
    # the logged val metrics are those of the kept arrays: exact by hand from the step-4 file
    right = (history[4]["pred"] == history[4]["labels"]).all(axis=1).mean()
    plain = (history[4]["pred_no_tta"] == history[4]["labels"]).all(axis=1).mean()
    assert run.data.metrics["val/exact"] == pytest.approx(right)
    assert run.data.metrics["val/no_tta/exact"] == pytest.approx(plain)


def test_val_every_n_steps_is_checked():
    from benchmark.train.config import resolve_config

    with pytest.raises(ConfigError, match="val_every_n_steps must be >= 0"):
        resolve_config("alexnet", "quick", {"val_every_n_steps": -1})
    from benchmark.train.recipe import build_trainer

    trained_on_val = resolve_config("alexnet", "quick", {"train_splits": ["train", "val"]})
    assert build_trainer(trained_on_val, None, progress=False).limit_val_batches == 0  # nothing left to validate on
    every_400 = build_trainer(resolve_config("alexnet", "quick"), None, progress=False)
    assert every_400.val_check_interval == 400 and every_400.check_val_every_n_epoch is None


def test_the_quick_profile_is_one_protocol_for_every_network():
    from benchmark.registry import list_models as model_names
    from benchmark.registry import model_entry
    from benchmark.train.config import resolve_config
    from benchmark.train.protocol import REFERENCE_PROTOCOL, protocol_of

    networks = [m for m in model_names() if model_entry(m).kind == "network"]
    assert len(networks) >= 9
    for m in networks:
        assert protocol_of(resolve_config(m, "quick"), "network").name == REFERENCE_PROTOCOL, m


# --------------------------------------------------------------- the regression's mirror average


def test_a_regression_mirror_average_maps_the_mirror_back():
    from baselines.regression import RegressionNet

    out = torch.tensor([[[0.3, -0.2, 0.05]]])
    np.testing.assert_allclose(RegressionNet.mirror_output(out).numpy(), [[[-0.3, -0.2, 0.05]]])
    assert out[0, 0, 0] == pytest.approx(0.3)  # the input is not changed in place


# ------------------------------------------------------------------------- the tables, hand-made


def _predictions(path, correct: list[bool]) -> str:
    """A predictions file of len(correct) pushes: label (0, stop...), the prediction right where ``correct``."""
    n = len(correct)
    df = pd.DataFrame({"push_id": [f"p{i}" for i in range(n)], "category": "chair"})
    for t in range(6):
        df[f"label_{t}"] = 0 if t == 0 else STOP
        df[f"pred_{t}"] = [(0 if ok else 3) if t == 0 else STOP for ok in correct]
    df.to_parquet(path, index=False)
    return str(path)


def _record(tmp_path, model: str, kind: str, correct: list[bool], seed="0", protocol="", params=None) -> Record:
    params = {"profile": "quick", **(params or {})}
    if kind == "network":  # the profile's own comparable params, so the label is the registered method's
        from benchmark.leaderboard import _profile_defaults

        params = {**_profile_defaults(model, "quick"), **params}
    key, label = method_of(model, "quick", params, kind)
    path = _predictions(tmp_path / f"{label.replace(' ', '_')}-{seed}.parquet", correct)
    exact = float(np.mean(correct))
    return Record(run_id=f"{model}-{seed}-{protocol}", model=model, seed=seed, dataset_id="d" * 64,
                  format_version="forscene-dataset/3", source="procedural", kind=kind, key=key, label=label,
                  held_out=None, metrics={"exact": exact, "n": len(correct)}, held_metrics={}, params=params,
                  start_time=1, artifact_uri="", tags={"forscene.profile": "quick"}, predictions=path,
                  protocol=protocol)


def test_two_network_protocols_never_share_a_table(tmp_path):
    n = 40
    floor = [i < 20 for i in range(n)]  # 50 %
    recs = [_record(tmp_path, "force_lookup", "floor", floor, protocol="rule"),
            _record(tmp_path, "alexnet", "network", [i < 30 for i in range(n)], protocol="last+mirror"),
            _record(tmp_path, "resnet", "network", [i < 25 for i in range(n)], protocol="best_val+none")]
    groups = build(recs, {}, n_boot=200)
    assert [(g.protocol, g.primary) for g in groups] == [("last+mirror", True), ("best_val+none", False)]
    assert sorted(groups[0].zoo["method"]) == ["alexnet · quick", "force_lookup"]
    assert sorted(groups[1].zoo["method"]) == ["force_lookup", "resnet · quick"]  # the rule sits in both
    assert groups[0].name != groups[1].name  # their plots do not overwrite each other


def test_delta_to_the_strongest_floor_on_hand_computed_pushes(tmp_path):
    n = 40
    recs = [_record(tmp_path, "force_lookup", "floor", [i < 20 for i in range(n)], protocol="rule"),  # 50 %
            _record(tmp_path, "most_frequent", "floor", [i < 8 for i in range(n)], protocol="rule"),  # 20 %
            # right on the floor's 20 and on 10 more: +25 points on every resample (the floor never wins a push)
            _record(tmp_path, "alexnet", "network", [i < 30 for i in range(n)], protocol="last+mirror")]
    zoo = build(recs, {}, n_boot=500)[0].zoo.set_index("method")
    assert set(zoo["floor"]) == {"force_lookup"}  # the floor of highest exact, not the first or the last
    row = zoo.loc["alexnet · quick"]
    assert row["delta_to_floor"] == pytest.approx(25.0)
    assert 0 < row["delta_to_floor_low"] <= 25.0 <= row["delta_to_floor_high"]
    assert zoo.loc["most_frequent", "delta_to_floor"] == pytest.approx(-30.0)
    assert np.isnan(zoo.loc["force_lookup", "delta_to_floor"])


def test_ablations_and_probes_go_to_the_variants_table(tmp_path):
    n = 40
    recs = [_record(tmp_path, "force_lookup", "floor", [i < 20 for i in range(n)], protocol="rule"),
            _record(tmp_path, "alexnet", "network", [i < 30 for i in range(n)], protocol="last+mirror"),
            _record(tmp_path, "alexnet", "network", [i < 26 for i in range(n)], protocol="last+mirror",
                    params={"max_steps": "3000"})]
    g = build(recs, {}, n_boot=200)[0]
    assert "alexnet · quick" in set(g.zoo["method"])
    assert not any("max_steps" in m for m in g.zoo["method"])  # never in the main table
    v = g.variants.set_index("method")
    assert list(v.index) == ["alexnet · quick · max_steps=3000"] and v.iloc[0]["base"] == "alexnet · quick"
    assert v.iloc[0]["delta_to_base"] == pytest.approx(-10.0)  # 26 of 40 right against 30 of 40 on the same pushes


# ------------------------------------------------------------------- choosing on validation


def test_split_half_selection_scores_each_half_with_the_other_halfs_choice():
    protocol = load_script("experiments/protocol_on_val.py")
    labels = np.zeros((4, 6), dtype=np.int64)
    wrong = np.ones((6,), dtype=np.int64)
    # step 1: right on pushes 0, 1 (one per half); step 2: right on push 0 only (the even half); last step 2
    p1, p2 = labels.copy(), labels.copy()
    p1[2:] = wrong
    p2[1:] = wrong
    history = {1: {"pred": p1, "labels": labels}, 2: {"pred": p2, "labels": labels}}
    chosen, last = protocol.selection_gain(history)
    # even half {0, 2}: chosen on the odd half {1, 3}, where step 1 gets 1 of 2 and step 2 0 of 2 -> step 1: push 0
    # right, push 2 wrong; odd half {1, 3}: chosen on the even half, both steps 1 of 2 -> the later step (2): wrong
    np.testing.assert_array_equal(chosen, [1, 0, 0, 0])
    np.testing.assert_array_equal(last, [1, 0, 0, 0])


def test_the_dataset_is_the_runs_input(runs, tiny_dataset):
    """MLflow's Dataset column: the dataset ID as the input's digest, each split's push count a tag."""
    from mlflow.tracking import MlflowClient

    from benchmark.data.format import load_manifest

    run = MlflowClient(tracking_uri=runs["uri"]).get_run(runs["last_mirror"])
    inputs = run.inputs.dataset_inputs
    table = load_pushes(tiny_dataset)
    assert [i.dataset.digest for i in inputs] == [load_manifest(tiny_dataset)["dataset_id"][:12]]
    tags = {t.key: t.value for t in inputs[0].tags}
    assert {s: int(tags[f"pushes.{s}"]) for s in ("train", "val", "test")} == \
        {s: int((table["split"] == s).sum()) for s in ("train", "val", "test")}


def test_a_failed_run_carries_its_error(tiny_dataset, tmp_path):
    import pytorch_lightning as pl
    from mlflow.tracking import MlflowClient

    from benchmark.train.config import resolve_config
    from benchmark.train.run import run_experiment

    class Boom(pl.Callback):
        def on_train_start(self, trainer, pl_module):
            raise ValueError("boom at the first step")

    uri = "sqlite:///" + str(tmp_path / "mlflow.db")
    config = resolve_config("alexnet", "quick", {"data": str(tiny_dataset), "max_steps": 2},
                            tiny_sets(model_selection=False))
    with pytest.raises(ValueError, match="boom"):
        run_experiment(config, tracking_uri=uri, runs_dir=tmp_path / "runs", progress=False, callbacks=[Boom()])
    client = MlflowClient(tracking_uri=uri)
    (run,) = client.search_runs([client.get_experiment_by_name("forscene-bench").experiment_id])
    assert run.info.status == "FAILED"
    assert run.data.tags["forscene.error"] == "ValueError: boom at the first step"
