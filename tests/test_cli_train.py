"""The `run`, `evaluate`, `predict` and `models` commands through `benchmark.cli.app`: output and exit codes."""

from __future__ import annotations

import math
import json
import re
import shutil
import subprocess
import sys

import pandas as pd
import pytest

from benchmark.registry import list_models
from benchmark import cli
from benchmark.data.format import labels_of, load_pushes
from benchmark.labels.directions import CLASS_NAMES, describe
from conftest import tiny_sets

SETS = sum((["--set", s] for s in tiny_sets()), [])


def run_cli(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_stays_import_light():
    code = "import sys, benchmark.cli, benchmark.cli.train; benchmark.cli.app.build_parser(); print(sorted(m for m in ('torch', 'mlflow', 'pytorch_lightning') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_models_lists_the_registry(capsys):
    rc, out, _ = run_cli(capsys, "models")
    assert rc == 0
    for name in list_models():
        assert name in out
    assert "rgb + mask + depth + force_image" in out and "5+3" in out and "M" in out


# ------------------------------------------------------------------------------------------- bad input


def test_unknown_model_lists_the_known_ones(capsys, in_tmp, tiny_dataset):
    rc, _, err = run_cli(capsys, "run", "--model", "resnet50_lstm", "--data", tiny_dataset)
    assert rc == 2
    assert "unknown model 'resnet50_lstm'" in err and all(n in err for n in list_models())
    assert len(err.strip().splitlines()) == 1


def test_missing_data_folder(capsys, in_tmp):
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet", "--data", in_tmp / "nowhere")
    assert rc == 2 and "nowhere: no such dataset folder" in err


def test_data_folder_of_another_format_version(capsys, in_tmp, tiny_dataset):
    other = in_tmp / "old"
    other.mkdir()
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    manifest["format_version"] = "forscene-dataset/0"
    (other / "manifest.json").write_text(json.dumps(manifest))
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet", "--data", other)
    assert rc == 2 and "format_version" in err and "forscene-dataset/0" in err


def test_corrupt_image_file(capsys, in_tmp, tiny_dataset):
    copy = in_tmp / "data"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    victim = load_pushes(copy)["rgb_path"].iloc[-1]
    (copy / victim).write_bytes(b"not a png at all")
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet", "--data", copy, "--max-steps", "1", "--no-progress", *SETS)
    assert rc == 2 and victim in err and "edited" in err  # the dataset check names the file before training
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet", "--data", copy, "--max-steps", "1", "--no-progress",
                         "--no-verify", *SETS)
    assert rc == 2 and victim in err and "cannot decode image" in err  # unverified, decoding still names it


def test_offline_imagenet_weights_say_how_to_pass_a_file(capsys, in_tmp, tiny_dataset, offline):
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet", "--data", tiny_dataset, "--pretrained", "imagenet",
                         "--max-steps", "1", "--no-progress", "--set", "input_size=64")
    assert rc == 2, err
    assert "ImageNet weights" in err and "--pretrained PATH" in err


def test_missing_pretrained_file(capsys, in_tmp, tiny_dataset):
    rc, _, err = run_cli(capsys, "run", "--model", "resnet", "--data", tiny_dataset, "--pretrained",
                         in_tmp / "resnet18.pth", "--max-steps", "1", "--no-progress", "--set", "input_size=64")
    assert rc == 2 and "resnet18.pth" in err and "not found" in err


def test_bad_override_and_profile(capsys, in_tmp, tiny_dataset):
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet", "--data", tiny_dataset, "--set", "lr=fast")
    assert rc == 2 and "lr must be a number" in err
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet", "--data", tiny_dataset, "--profile", "turbo")
    assert rc == 2 and "unknown profile 'turbo'" in err


def test_resume_without_a_killed_run(capsys, in_tmp, tiny_dataset):
    rc, _, err = run_cli(capsys, "run", "--model", "alexnet_depth", "--data", tiny_dataset, "--resume", *SETS)
    assert rc == 2 and "no unfinished run with a checkpoint" in err


# ---------------------------------------------------------------------------------------------- evaluate


@pytest.fixture
def test_split(tiny_dataset):
    table = load_pushes(tiny_dataset)
    return table[table["split"] == "test"].reset_index(drop=True)


def predictions_of(test, labels):
    df = pd.DataFrame({"push_id": test["push_id"]})
    for t in range(6):
        df[f"pred_{t}"] = labels[:, t]
    return df


def test_evaluate_scores_a_csv_file(capsys, tmp_path, tiny_dataset, test_split):
    path = tmp_path / "perfect.csv"
    predictions_of(test_split, labels_of(test_split)).sample(frac=1.0, random_state=0).to_csv(path, index=False)
    rc, out, _ = run_cli(capsys, "evaluate", "--data", tiny_dataset, "--predictions", path, "--json")
    assert rc == 0
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["exact"] == 1.0 and metrics["n"] == len(test_split)
    assert "most_frequent" in out and "force_direction" in out and "exact_moving" in out


def test_evaluate_reproduces_the_runs_test_metrics(capsys, tiny_run, tiny_dataset):
    from mlflow.tracking import MlflowClient

    path = tiny_run["runs_dir"] / tiny_run["run_id"] / "predictions" / "test_predictions.parquet"
    rc, out, _ = run_cli(capsys, "evaluate", "--data", tiny_dataset, "--predictions", path, "--json")
    assert rc == 0
    metrics = json.loads(out.strip().splitlines()[-1])
    logged = MlflowClient(tracking_uri=tiny_run["uri"]).get_run(tiny_run["run_id"]).data.metrics
    assert metrics["exact"] == pytest.approx(logged["test/exact"]) and metrics["edit_2"] == pytest.approx(logged["test/edit_2"])


def test_evaluate_missing_and_extra_ids(capsys, tmp_path, tiny_dataset, test_split):
    df = predictions_of(test_split, labels_of(test_split))
    path = tmp_path / "partial.parquet"
    df.iloc[5:].to_parquet(path, index=False)
    rc, _, err = run_cli(capsys, "evaluate", "--data", tiny_dataset, "--predictions", path)
    assert rc == 2 and "5 test push ids missing" in err and test_split["push_id"][0] in err
    extra = pd.concat([df, df.iloc[:1].assign(push_id="proc-999999/1/0/1")])
    extra.to_csv(tmp_path / "extra.csv", index=False)
    rc, _, err = run_cli(capsys, "evaluate", "--data", tiny_dataset, "--predictions", tmp_path / "extra.csv")
    assert rc == 2 and "1 ids that are not test pushes" in err and "proc-999999/1/0/1" in err


@pytest.mark.parametrize("mutate, match", [
    (lambda df: df.drop(columns=["pred_5"]), "missing columns \\['pred_5'\\]"),
    (lambda df: df.assign(pred_0=99), "label 99"),
    (lambda df: df.assign(pred_0=0.5), "integer class indices"),
])
def test_evaluate_rejects_malformed_predictions(capsys, tmp_path, tiny_dataset, test_split, mutate, match):
    path = tmp_path / "bad.csv"
    mutate(predictions_of(test_split, labels_of(test_split))).to_csv(path, index=False)
    rc, _, err = run_cli(capsys, "evaluate", "--data", tiny_dataset, "--predictions", path)
    assert rc == 2
    assert re.search(match, err), err


def test_evaluate_missing_file(capsys, tmp_path, tiny_dataset):
    rc, _, err = run_cli(capsys, "evaluate", "--data", tiny_dataset, "--predictions", tmp_path / "none.csv")
    assert rc == 2 and "none.csv: predictions file not found" in err


# ----------------------------------------------------------------------------------------------- predict


def test_predict_matches_the_runs_prediction_and_draws_it(capsys, tmp_path, tiny_run, tiny_dataset, test_split):
    run_dir = tiny_run["runs_dir"] / tiny_run["run_id"]
    preds = pd.read_parquet(run_dir / "predictions" / "test_predictions.parquet").set_index("push_id")
    r = test_split.iloc[3]
    out_png = tmp_path / "what-if.png"
    rc, out, err = run_cli(capsys, "predict", "--checkpoint", run_dir / "checkpoints" / "best.ckpt",
                           "--image", tiny_dataset / r.rgb_path, "--depth", tiny_dataset / r.depth_path,
                           "--box", f"{r.box_x0},{r.box_y0},{r.box_x1},{r.box_y1}", "--point", f"{r.impact_u},{r.impact_v}",
                           "--azimuth", r.azimuth_deg, "--impulse", math.hypot(r.force_x, r.force_y),
                           "--out", out_png)
    assert rc == 0, err
    steps = [line.split(": ", 1)[1] for line in out.splitlines() if line.strip().startswith("step ")]
    assert steps == describe([int(preds.loc[r.push_id, f"pred_{t}"]) for t in range(6)])
    assert set(steps) <= set(CLASS_NAMES)
    assert out_png.is_file() and out_png.stat().st_size > 10_000


def test_predict_bad_queries(capsys, tmp_path, tiny_run, tiny_dataset, test_split):
    ckpt = tiny_run["runs_dir"] / tiny_run["run_id"] / "checkpoints" / "best.ckpt"
    r = test_split.iloc[0]
    base = ["predict", "--checkpoint", ckpt, "--image", tiny_dataset / r.rgb_path, "--box", "10,10,50,60",
            "--point", "20,20", "--azimuth", "45", "--level", "1", "--out", tmp_path / "x.png"]
    rc, _, err = run_cli(capsys, *base)
    assert rc == 2 and "reads depth: pass --depth" in err
    rc, _, err = run_cli(capsys, *base, "--depth", tiny_dataset / r.depth_path, "--point", "5000,1")
    assert rc == 2 and "outside the" in err
    rc, _, err = run_cli(capsys, *base[:2], tmp_path / "none.ckpt", *base[3:])
    assert rc == 2 and "checkpoint not found" in err
    rc, _, err = run_cli(capsys, *base, "--box", "50,10,10,60")
    assert rc == 2 and "X0 < X1" in err


def test_default_dataset_is_built_on_first_use(capsys, in_tmp):
    """Without --data, `run` builds data/forscene-procedural in the current folder (here 3 scenes: the first three
    of a block of the split are one train, one val and one test scene) and runs on it."""
    rc, out, err = run_cli(capsys, "run", "--model", "most_frequent", "--no-progress", "--set", "default_scenes=3")
    manifest = json.loads((in_tmp / "data" / "forscene-procedural" / "manifest.json").read_text())
    assert manifest["counts"]["scenes_by_split"] == {"test": 1, "train": 1, "val": 1}
    assert rc == 0, err
    assert "default dataset data/forscene-procedural not found: building it (3 procedural scenes" in err


def test_predict_never_runs_code_from_a_checkpoint(capsys, tmp_path, tiny_dataset, test_split):
    import os
    import pickle

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    evil = tmp_path / "evil.ckpt"
    evil.write_bytes(pickle.dumps({"state_dict": Evil(), "hyper_parameters": {"config": {}}}))
    r = test_split.iloc[0]
    rc, _, err = run_cli(capsys, "predict", "--checkpoint", evil, "--image", tiny_dataset / r.rgb_path,
                         "--box", "10,10,50,60", "--point", "20,20", "--azimuth", "45", "--impulse", "0.5",
                         "--out", tmp_path / "x.png")
    assert rc == 2 and "evil.ckpt" in err and "weights-only" in err and "Traceback" not in err
    assert not marker.exists() and not (tmp_path / "x.png").exists()
