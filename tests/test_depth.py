"""Predicted depth (benchmark.depth): the metrics and the scale-invariant loss on hand-computed cases, a tiny depth
network overfitting two images, a tracked `depth train` run, the data module reading its predictions in place of
the sensor depth, and the refusals (no depth run, a run of another dataset)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import TINY_SIZE
from mlflow.tracking import MlflowClient

from benchmark.data.format import load_manifest
from benchmark.depth.config import resolve_depth_config
from benchmark.depth.loss import scale_invariant_loss
from benchmark.depth.metrics import DepthMetricSums, depth_metrics
from benchmark.errors import ConfigError

# ------------------------------------------------------------------------------------------------ metrics


def test_depth_metrics_on_a_hand_made_case():
    # valid pixels (pred, true): (1, 1), (2, 1), (3, 5); the fourth has no true depth (0) and is not evaluated
    pred = np.array([[1.0, 2.0], [3.0, 4.0]])
    true = np.array([[1.0, 1.0], [5.0, 0.0]])
    m = depth_metrics(pred, true)
    assert m["n_pixels"] == 3
    assert m["abs_rel"] == pytest.approx((0 + 1 / 1 + 2 / 5) / 3)  # 0.46667
    assert m["sq_rel"] == pytest.approx((0 + 1 / 1 + 4 / 5) / 3)  # 0.6
    assert m["rmse"] == pytest.approx(math.sqrt((0 + 1 + 4) / 3))  # 1.29099
    assert m["rmse_log"] == pytest.approx(math.sqrt((math.log(2) ** 2 + math.log(3 / 5) ** 2) / 3))  # 0.49712
    # max(y / y*, y* / y) = 1, 2, 5/3: below 1.25 one pixel, below 1.5625 one, below 1.953 two
    assert (m["delta_1"], m["delta_2"], m["delta_3"]) == pytest.approx((1 / 3, 1 / 3, 2 / 3))


def test_depth_metrics_pool_pixels_over_batches_and_check_their_input():
    rng = np.random.default_rng(0)
    true = rng.uniform(0.5, 6.0, (4, 8, 8))
    true[0, 0, :3] = 0.0  # invalid
    pred = true * rng.uniform(0.7, 1.4, true.shape)
    whole = depth_metrics(pred, true)
    parts = DepthMetricSums().update(pred[:1], true[:1]).update(pred[1:], true[1:]).result()
    assert parts == pytest.approx(whole)
    assert whole["n_pixels"] == 4 * 64 - 3
    with pytest.raises(ValueError, match="shape"):
        depth_metrics(pred[:, :4], true)
    with pytest.raises(ValueError, match="positive"):
        depth_metrics(np.where(true > 1, pred, 0.0), true)
    with pytest.raises(ValueError, match="no valid pixel"):
        depth_metrics(pred, np.zeros_like(true))


# ------------------------------------------------------------------------------------------------ loss


def test_scale_invariant_loss_on_a_hand_computed_case():
    # image 1: log predictions 0, 1, 2 against a true depth of 1 m (log 0): d = 0, 1, 2; sum d^2 = 5, sum d = 3, n = 3;
    # its fourth pixel has no true depth and a wild prediction that must not count
    log_pred = torch.tensor([[[0.0, 1.0, 2.0, 100.0]], [[math.log(2)] * 4]])  # (2, 1, 4)
    true = torch.tensor([[[1.0, 1.0, 1.0, 0.0]], [[1.0] * 4]])
    first = {0.0: 5 / 3, 0.5: 5 / 3 - 0.5 * 9 / 9, 1.0: 5 / 3 - 9 / 9}  # 1/n sum d^2 - lambda / n^2 (sum d)^2
    # image 2: d = log 2 at all four pixels: (log 2)^2 - lambda (log 2)^2
    second = {lam: (1 - lam) * math.log(2) ** 2 for lam in first}
    for lam, expected in first.items():
        assert float(scale_invariant_loss(log_pred[:1], true[:1], lam=lam)) == pytest.approx(expected)
        assert float(scale_invariant_loss(log_pred, true, lam=lam)) == pytest.approx((expected + second[lam]) / 2)


def test_scale_invariant_loss_ignores_a_global_scale_only_at_lambda_1():
    gen = torch.Generator().manual_seed(0)
    log_pred = torch.randn(3, 5, 6, generator=gen)
    true = torch.rand(3, 5, 6, generator=gen) * 5 + 0.5
    true[0, 0] = 0.0  # a row of invalid pixels
    scaled = log_pred + math.log(3.7)  # every prediction 3.7 times larger
    assert float(scale_invariant_loss(scaled, true, lam=1.0)) == pytest.approx(
        float(scale_invariant_loss(log_pred, true, lam=1.0)), rel=1e-5)
    assert float(scale_invariant_loss(scaled, true, lam=0.5)) != pytest.approx(
        float(scale_invariant_loss(log_pred, true, lam=0.5)), rel=1e-2)


# ------------------------------------------------------------------------------------------------ network


def test_a_tiny_depth_network_overfits_two_images(tiny_dataset):
    import cv2

    from benchmark.depth.model import DepthNet, normalise_rgb
    from benchmark.inputs.cache import InputCache

    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # two threads on two busy cores spin against each other (measured ~7x slower)
    cache = InputCache(tiny_dataset, TINY_SIZE).ensure()
    # two different rooms at 32 x 32 (the smallest input the encoder takes: a few seconds of CPU)
    rgb = np.stack([cv2.resize(np.asarray(im), (32, 32), interpolation=cv2.INTER_AREA) for im in cache.rgb[:2]])
    depth_mm = np.stack([cv2.resize(np.asarray(d), (32, 32), interpolation=cv2.INTER_NEAREST) for d in cache.depth[:2]])
    depth_m = torch.from_numpy(depth_mm.astype(np.float32) / 1000.0)
    valid = depth_m > 0
    median = float(depth_m[valid].median())
    floor = depth_metrics(np.full(depth_m.shape, median), depth_m.numpy())  # where the network starts
    net = DepthNet(width=16)
    net.set_log_depth_bias(math.log(median))
    x = normalise_rgb(torch.from_numpy(rgb))
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    net.train()  # batch statistics of these two images throughout: the fit itself, not the running averages
    try:
        for _ in range(40):
            opt.zero_grad()
            loss = scale_invariant_loss(net(x), depth_m, valid, lam=0.5)
            loss.backward()
            opt.step()
        with torch.no_grad():
            fitted = net(x).exp().numpy()
    finally:
        torch.set_num_threads(threads)
    after = depth_metrics(fitted, depth_m.numpy())
    assert floor["abs_rel"] > 0.15, floor  # one depth for both rooms is far from either
    assert after["abs_rel"] < 0.06 and after["delta_1"] > 0.95, after


# ------------------------------------------------------------------------------------------------ a tracked run


@pytest.fixture(scope="module")
def depth_run(tiny_dataset, tmp_path_factory):
    """One `forscene-bench depth train` of a few steps on the tiny dataset, into its own SQLite store."""
    import contextlib
    import io
    import re

    from benchmark import cli

    folder = tmp_path_factory.mktemp("depth")
    uri = "sqlite:///" + str(folder / "mlflow.db")
    out = io.StringIO()
    threads = torch.get_num_threads()  # the run sets threads=1 for the process: restored after
    with contextlib.redirect_stdout(out):
        rc = cli.main(["depth", "train", "--data", str(tiny_dataset), "--tracking-uri", uri, "--runs-dir",
                       str(folder / "runs"), "--max-steps", "6", "--seed", "1", "--no-progress",
                       "--set", "decoder_width=16", "--set", "batch_size=4", "--set", "log_every_n_steps=2",
                       "--set", "val_every_n_epochs=1", "--set", "figure_images=2", "--set", "threads=1"])
    torch.set_num_threads(threads)
    text = out.getvalue()
    assert rc == 0, text
    return {"uri": uri, "run_id": re.search(r"MLflow run id: (\w+)", text).group(1), "stdout": text,
            "folder": folder}


def test_depth_train_logs_a_run(depth_run, tiny_dataset):
    from benchmark.depth.train import load_depth_checkpoint

    client = MlflowClient(tracking_uri=depth_run["uri"])
    r = client.get_run(depth_run["run_id"])
    assert r.info.status == "FINISHED"
    assert r.data.tags["forscene.kind"] == "depth"
    assert r.data.tags["dataset.checksum"] == load_manifest(tiny_dataset)["checksum"]
    assert r.data.params["si_lambda"] == "0.5" and r.data.params["max_steps"] == "6"
    curve = client.get_metric_history(r.info.run_id, "train/loss")
    assert [m.step for m in curve] == [2, 4, 6]  # one point per 2 steps: the loss curve
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta_1", "delta_2", "delta_3"):
        assert f"test/{key}" in r.data.metrics and f"floor/median/{key}" in r.data.metrics
    assert "val/abs_rel" in r.data.metrics
    artifacts = {a.path for folder in ("checkpoints", "figures", "metrics")
                 for a in client.list_artifacts(r.info.run_id, folder)}
    assert {"checkpoints/depth.ckpt", "figures/depth_test.png", "metrics/test_depth_metrics.json"} <= artifacts
    _, meta = load_depth_checkpoint(depth_run["folder"] / "runs" / r.info.run_id / "checkpoints" / "depth.ckpt")
    assert meta["dataset_checksum"] == r.data.tags["dataset.checksum"] and meta["input_size"] == [TINY_SIZE] * 2
    assert meta["run_id"] == r.info.run_id  # what `predict` and the nearest neighbour check a depth checkpoint by
    assert "abs_rel" in depth_run["stdout"] and "median floor" in depth_run["stdout"]


def test_data_module_reads_predicted_depth_of_the_right_size_and_scale(depth_run, tiny_dataset, tmp_path):
    from benchmark.depth.predicted import resolve_depth_run
    from benchmark.depth.train import load_depth_checkpoint, predict_depth_m
    from benchmark.inputs.batch import DEPTH_CENTRE, DEPTH_SCALE
    from benchmark.inputs.cache import InputCache
    from benchmark.inputs.config import InputConfig
    from benchmark.inputs.datamodule import ForSceneDataModule

    checksum = load_manifest(tiny_dataset)["checksum"]
    run = resolve_depth_run(depth_run["uri"], checksum)  # the newest finished depth run on this dataset
    assert run.run_id == depth_run["run_id"]
    config = InputConfig(size=TINY_SIZE, depth=True, depth_source="predicted", eval_batch_size=8)
    dm = ForSceneDataModule(tiny_dataset, config, cache_root=tmp_path, depth_run=run)
    dm.setup()
    split = dm.splits["test"]
    raw = split.__getitems__(list(range(4)))
    assert raw["depth"].shape == (4, TINY_SIZE, TINY_SIZE)
    # the network's own prediction for those images, in millimetres: the same numbers the data module delivers
    net, _ = load_depth_checkpoint(run.checkpoint)
    images = split.image[:4]
    expected_mm = np.round(predict_depth_m(net, np.asarray(dm.cache.rgb[images])) * 1000.0)
    np.testing.assert_allclose(raw["depth"].numpy(), expected_mm, atol=1)
    assert 100 <= int(raw["depth"].min()) and int(raw["depth"].max()) <= 8000  # clipped to [0.1, 8] m
    sensor = InputCache(tiny_dataset, TINY_SIZE, root=tmp_path).ensure().depth[images]
    assert np.abs(raw["depth"].numpy() - sensor.astype(np.int64)).mean() > 10  # not the rendered depth
    # the depth channel of the model input has the sensor depth's scale: (d / 8 m - 0.5) / 0.25
    batch = dm.on_after_batch_transfer(raw, 0)
    channel = batch["image"][:, 4]  # R, G, B, M, depth
    np.testing.assert_allclose(channel.numpy(), (raw["depth"].numpy() / 8000.0 - DEPTH_CENTRE) / DEPTH_SCALE, atol=1e-5)
    # cached once, beside the input cache, keyed on the run and the dataset: a second data module reuses the file
    path = tmp_path / "predicted-depth" / run.run_id / f"{TINY_SIZE}x{TINY_SIZE}" / "depth.npy"
    stamp = path.stat().st_mtime_ns
    again = ForSceneDataModule(tiny_dataset, config, cache_root=tmp_path, depth_run=run)
    again.setup()
    assert path.stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(again.splits["test"].__getitems__([0])["depth"].numpy(), raw["depth"][:1].numpy())


@pytest.fixture(scope="module")
def predicted_run(depth_run, tiny_dataset) -> dict:
    """A 2-step `run --model resnet_depth --set depth=predicted` into the depth run's store and runs folder."""
    import contextlib
    import io
    import re

    from conftest import tiny_sets

    from benchmark import cli

    runs = depth_run["folder"] / "runs"
    threads = torch.get_num_threads()
    with contextlib.redirect_stdout(io.StringIO()) as out:
        rc = cli.main(["run", "--model", "resnet_depth", "--data", str(tiny_dataset), "--tracking-uri", depth_run["uri"],
                       "--runs-dir", str(runs), "--max-steps", "2", "--no-progress", "--no-verify",
                       *[arg for s in tiny_sets(depth="predicted", threads=1) for arg in ("--set", s)]])
    torch.set_num_threads(threads)
    assert rc == 0, out.getvalue()
    run_id = re.search(r"MLflow run id: (\w+)", out.getvalue()).group(1)
    return {"run_id": run_id, "checkpoint": runs / run_id / "checkpoints" / "best.ckpt", "runs": runs}


def test_run_with_predicted_depth_records_the_depth_run_it_read(predicted_run, depth_run, tiny_dataset):
    client = MlflowClient(tracking_uri=depth_run["uri"])
    run = client.get_run(predicted_run["run_id"])
    assert run.info.status == "FINISHED"
    assert (run.data.params["depth"], run.data.params["depth_model"]) == ("predicted", depth_run["run_id"])
    index = tiny_dataset / "cache" / "predicted-depth" / depth_run["run_id"] / f"{TINY_SIZE}x{TINY_SIZE}" / "index.json"
    assert index.is_file()  # the prediction the run read, cached beside the input cache


# ------------------------------------------------------------------------------------------------ predict


def _cli(capsys, *argv):
    from benchmark import cli

    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _query(tiny_dataset, r, out_png) -> list:
    """`predict` arguments of the push ``r`` of the push table (no --checkpoint, no --depth)."""
    return ["predict", "--image", tiny_dataset / r.rgb_path, "--box", f"{r.box_x0},{r.box_y0},{r.box_x1},{r.box_y1}",
            "--point", f"{r.impact_u},{r.impact_v}", "--azimuth", r.azimuth_deg,
            "--impulse", math.hypot(r.force_x, r.force_y), "--out", out_png]


def test_predict_runs_the_depth_network_of_a_predicted_depth_run(capsys, in_tmp, predicted_run, depth_run,
                                                                  tiny_dataset):
    """No --depth: the query image's depth is the depth run's prediction, the number the run's cache holds for
    it, so `predict` repeats the run's own test prediction (found beside the run: no tracking store here)."""
    import json

    import pandas as pd

    from benchmark.data.format import load_pushes
    from benchmark.depth.predicted import PREDICTED_FORMAT, load_depth_model
    from benchmark.files.images import read_rgb
    from benchmark.labels.directions import describe

    run_dir = predicted_run["runs"] / predicted_run["run_id"]
    preds = pd.read_parquet(run_dir / "predictions" / "test_predictions.parquet").set_index("push_id")
    test = load_pushes(tiny_dataset).query("split == 'test'").reset_index(drop=True)
    folder = tiny_dataset / "cache" / "predicted-depth" / depth_run["run_id"] / f"{TINY_SIZE}x{TINY_SIZE}"
    index = json.loads((folder / "index.json").read_text())
    assert index["format"] == PREDICTED_FORMAT
    cached = np.load(folder / "depth.npy")
    model = load_depth_model(depth_run["run_id"], depth_run["folder"] / "runs" / depth_run["run_id"] / "checkpoints"
                             / "depth.ckpt")
    for i in (0, 2):
        r = test.iloc[i]
        query = model.depth_mm(read_rgb(tiny_dataset / r.rgb_path), TINY_SIZE)  # (H, W) uint16 mm
        assert query.dtype == np.uint16 and query.shape == (TINY_SIZE, TINY_SIZE)
        np.testing.assert_allclose(query.astype(int), cached[index["images"].index(r.rgb_path)].astype(int), atol=1)
        rc, out, err = _cli(capsys, *_query(tiny_dataset, r, in_tmp / "q.png"), "--checkpoint", predicted_run["checkpoint"])
        assert rc == 0, err
        assert f"depth: predicted by depth run {depth_run['run_id']}" in out
        steps = [line.split(": ", 1)[1] for line in out.splitlines() if line.strip().startswith("step ")]
        assert steps == describe([int(preds.loc[r.push_id, f"pred_{t}"]) for t in range(6)])


def test_predict_with_predicted_depth_refusals_and_the_tracking_store(capsys, in_tmp, predicted_run, depth_run,
                                                                     tiny_dataset):
    import shutil

    from benchmark.data.format import load_pushes

    r = load_pushes(tiny_dataset).query("split == 'test'").iloc[1]
    query = _query(tiny_dataset, r, in_tmp / "q.png")
    ckpt = predicted_run["checkpoint"]
    rc, _, err = _cli(capsys, *query, "--checkpoint", ckpt, "--depth", tiny_dataset / r.depth_path)
    assert rc == 2 and "trained on predicted depth" in err and "drop --depth" in err
    # a checkpoint moved away from its runs folder, no store: the depth checkpoint is not found, and said so
    moved = in_tmp / "elsewhere" / "best.ckpt"
    moved.parent.mkdir()
    shutil.copy(ckpt, moved)
    rc, _, err = _cli(capsys, *query, "--checkpoint", moved)
    assert rc == 2 and f"depth_model {depth_run['run_id']}" in err and "depth.ckpt) is missing" in err, err
    assert "--depth-checkpoint" in err and "Traceback" not in err
    assert not (in_tmp / "runs").exists()  # the default store was looked for, not created
    # ... found through the tracking store (the depth run's folder tag)
    rc, out, err = _cli(capsys, *query, "--checkpoint", moved, "--tracking-uri", depth_run["uri"])
    assert rc == 0, err
    assert f"depth: predicted by depth run {depth_run['run_id']}" in out
    # ... or named; a missing file and another run's checkpoint are refused
    depth_ckpt = depth_run["folder"] / "runs" / depth_run["run_id"] / "checkpoints" / "depth.ckpt"
    rc, out, err = _cli(capsys, *query, "--checkpoint", moved, "--depth-checkpoint", depth_ckpt)
    assert rc == 0 and str(depth_ckpt) in out, err
    rc, _, err = _cli(capsys, *query, "--checkpoint", moved, "--depth-checkpoint", in_tmp / "gone.ckpt")
    assert rc == 2 and "gone.ckpt is missing" in err, err
    other = in_tmp / "other.ckpt"
    state = torch.load(depth_ckpt, weights_only=True)
    torch.save({**state, "run_id": "f" * 32}, other)
    rc, _, err = _cli(capsys, *query, "--checkpoint", moved, "--depth-checkpoint", other)
    assert rc == 2 and f"a checkpoint of depth run {'f' * 32}, not of depth_model {depth_run['run_id']}" in err, err


# ------------------------------------------------------------------------------------------- nearest neighbour


def test_nearest_neighbour_embeds_on_the_depth_its_feature_network_read(predicted_run, depth_run, tiny_dataset,
                                                                         tmp_path):
    """A nearest neighbour over a depth=predicted network's features embeds on that depth run's prediction (the
    registered ones search alexnet / resnet, which read no depth: a resnet_depth one is made here, unregistered)."""
    import copy

    from baselines.nearest_neighbour import NearestNeighbour, _registered, push_features
    from benchmark.data.format import load_pushes
    from benchmark.depth.predicted import resolve_depth_run
    from benchmark.errors import CheckpointError
    from benchmark.inputs.config import InputConfig
    from benchmark.inputs.datamodule import ForSceneDataModule
    from benchmark.tracking import Tracker
    from benchmark.train.config import resolve_config
    from benchmark.train.recipe import load_checkpoint

    cls = _registered("nearest_neighbour_resnet_depth", "resnet_depth")
    config = resolve_config("nearest_neighbour_resnet", "quick", {"data": str(tiny_dataset)},
                            [f"model_kwargs.features_from={predicted_run['run_id']}"])
    manifest = load_manifest(tiny_dataset)
    kwargs = cls.prepare(config, Tracker(depth_run["uri"]), manifest)
    depth_ckpt = (depth_run["folder"] / "runs" / depth_run["run_id"] / "checkpoints" / "depth.ckpt").resolve()
    assert kwargs["features_depth_from"] == str(depth_ckpt)
    nn = cls(seed=0, data_dir=str(tiny_dataset), **kwargs)
    table = load_pushes(tiny_dataset)
    train, test = (table[table["split"] == s].reset_index(drop=True) for s in ("train", "test"))
    nn.fit(train)
    assert nn.predict(test).shape == (len(test), 6)
    # the features are those of the inputs the network was trained on: the data module with predicted depth
    model, fconfig = load_checkpoint(predicted_run["checkpoint"])
    assert (fconfig.depth, fconfig.depth_model) == ("predicted", depth_run["run_id"])
    dm = ForSceneDataModule(tiny_dataset, InputConfig(size=fconfig.size, depth=True, depth_source="predicted",
                                                      force_sigma_min_px=fconfig.force_sigma_min_px),
                            depth_run=resolve_depth_run(depth_run["uri"], manifest["checksum"], fconfig.depth_model))
    dm.setup("fit")
    part = dm.splits["test"]
    with torch.no_grad():
        expected = model.forward_features(dm.on_after_batch_transfer(part.__getitems__(list(range(len(part)))), 0))
    np.testing.assert_allclose(nn.embed(test), expected.numpy(), rtol=1e-4, atol=1e-5)
    on_sensor = copy.deepcopy(fconfig)
    on_sensor.depth = "sensor"  # the same network on the rendered depth: another embedding
    assert not np.allclose(push_features(model, on_sensor, tiny_dataset, test), expected.numpy(), atol=1e-3)
    state = nn.state()
    assert state["features_depth_from"] == str(depth_ckpt) and len(state["features_depth_sha256"]) == 64
    # saved and reloaded for `predict`: the predictor carries the depth checkpoint
    nn.save(tmp_path / "model")
    predictor, loaded = cls.load(tmp_path / "model")
    assert predictor.depth_checkpoint == depth_ckpt and loaded.depth == "predicted"
    # refusals: no depth checkpoint for a depth=predicted network, or another depth run's
    with pytest.raises(CheckpointError, match="pass features_depth_from"):
        cls(data_dir=str(tiny_dataset), features_from=kwargs["features_from"]).fit(train)
    with pytest.raises(CheckpointError, match="trained on the predicted depth of depth run"):
        push_features(model, fconfig, tiny_dataset, test)  # no depth run given
    assert issubclass(cls, NearestNeighbour)


# ------------------------------------------------------------------------------------------------ refusals


def test_no_depth_run_is_a_clear_error(tiny_dataset, tmp_path):
    from benchmark.depth.predicted import resolve_depth_run

    uri = "sqlite:///" + str(tmp_path / "empty.db")
    with pytest.raises(ConfigError, match="forscene-bench depth train --data DIR"):
        resolve_depth_run(uri, load_manifest(tiny_dataset)["checksum"])


def test_run_with_predicted_depth_and_no_depth_run_refuses_before_creating_a_run(tiny_dataset, in_tmp, capsys):
    from benchmark import cli

    uri = "sqlite:///" + str(in_tmp / "mlflow.db")
    rc = cli.main(["run", "--model", "resnet_depth", "--data", str(tiny_dataset), "--tracking-uri", uri,
                   "--no-progress", "--no-verify", "--set", "depth=predicted"])
    err = capsys.readouterr().err
    assert rc == 2 and "no finished depth run" in err and "forscene-bench depth train --data DIR" in err
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("forscene-bench")
    assert exp is None or not client.search_runs([exp.experiment_id])


def test_a_depth_run_of_another_dataset_is_refused(tiny_dataset, tmp_path):
    from benchmark.depth.predicted import resolve_depth_run
    from benchmark.depth.train import DEPTH_EXPERIMENT
    from benchmark.tracking import Tracker

    uri = "sqlite:///" + str(tmp_path / "other.db")
    tracker = Tracker(uri, experiment=DEPTH_EXPERIMENT)
    other = tracker.start(run_name="depth-elsewhere", tags={"forscene.kind": "depth", "dataset.checksum": "f" * 64})
    tracker.end("FINISHED")
    checksum = load_manifest(tiny_dataset)["checksum"]
    with pytest.raises(ConfigError, match="trained on another dataset"):
        resolve_depth_run(uri, checksum, other)
    with pytest.raises(ConfigError, match="no finished depth run on this dataset"):
        resolve_depth_run(uri, checksum)  # the only depth run is another dataset's: not picked


def test_depth_source_keys_and_profiles():
    from benchmark.train.config import resolve_config

    assert resolve_config("resnet_depth", "quick").depth == "sensor"
    paper = resolve_config("resnet_depth", "paper")
    assert paper.depth == "predicted" and paper.depth_model is None and paper.input.depth_source == "predicted"
    picked = resolve_config("resnet_depth", "quick", sets=["depth=predicted", "depth_model=abc123"])
    assert (picked.input.depth_source, picked.input.depth_model) == ("predicted", "abc123")
    with pytest.raises(ConfigError, match="depth must be 'sensor'"):
        resolve_config("resnet_depth", "quick", sets=["depth=lidar"])
    assert resolve_depth_config("quick").si_lambda == 0.5 and resolve_depth_config("paper").input_size == 224
    with pytest.raises(ConfigError, match="si_lambda"):
        resolve_depth_config("quick", sets=["si_lambda=2"])


def test_depth_config_reads_values_as_the_run_config_does():
    from benchmark.depth.config import OWN_NUMBERS, SHARED_KEYS, DepthConfig
    from benchmark.train.config import RunConfig

    depth, run = DepthConfig(), RunConfig()
    assert set(SHARED_KEYS) | set(OWN_NUMBERS) == set(depth.to_dict())  # every key has a rule
    for key in SHARED_KEYS:  # the run config's rule fits: the same type of default
        assert type(getattr(depth, key)) is type(getattr(run, key)), key
    c = resolve_depth_config("quick", sets=["lr=1e-3", "threads=null", "input_size=[64, 96]", "si_lambda=1",
                                            "precision=32"])
    assert (c.lr, c.threads, c.input_size, c.si_lambda, c.precision) == (1e-3, None, [64, 96], 1.0, "32")
    assert isinstance(c.si_lambda, float)
    for text, match in [("decoder_width=2.5", "decoder_width must be an integer"),
                        ("si_lambda=abc", "si_lambda must be a number"),
                        ("batch_size=true", "batch_size must be an integer"),
                        ("hflip=3", "hflip must be true or false"),
                        ("input_size=[16, 64]", "at least 32 px"),
                        ("max_steps=null", "max_steps may not be null"),
                        ("colour=red", "unknown depth config key 'colour'")]:
        with pytest.raises(ConfigError, match=match):
            resolve_depth_config("quick", sets=[text])
