"""A real SIGTERM in the two phases of a run no other test stops: while the input cache is being built (its
decoding threads busy) and while the test split is being evaluated. Each: exit 143, the one line
``forscene-bench: stopped by SIGTERM``, the MLflow run KILLED (never FAILED or left RUNNING), and nothing
half-written (no cache folder or temporary, no test predictions). The signal is sent by this process to itself
from the phase (``os.kill``), so it lands there every time; ``benchmark.cli.main`` runs in this process (a
second process would spend ~10 s importing Lightning)."""

from __future__ import annotations

import os
import shutil
import signal
import sqlite3

import pytorch_lightning as pl
from conftest import tiny_sets

from benchmark import cli
from benchmark.inputs import cache as input_cache
from benchmark.train import run as train_run


def _args(data, tmp_path, *extra) -> list[str]:
    sets = tiny_sets(max_steps=2, val_every_n_epochs=100, model_selection=False)
    return ["run", "--model", "alexnet", "--data", str(data), "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}",
            "--runs-dir", str(tmp_path / "runs"), "--no-verify", "--quiet", *extra,
            *[a for s in sets for a in ("--set", s)]]


def _statuses(tmp_path) -> list[str]:
    with sqlite3.connect(tmp_path / "mlflow.db") as db:
        return [s for (s,) in db.execute("select status from runs")]


def _stopped(rc: int, err: str) -> None:
    assert rc == 143, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    assert [line for line in err.splitlines() if line.startswith("forscene-bench:")] == [
        "forscene-bench: stopped by SIGTERM"], err[-3000:]


def test_sigterm_while_the_input_cache_is_built(tiny_dataset, tmp_path, monkeypatch, capsys):
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data, ignore=shutil.ignore_patterns("cache"))  # no cache yet
    original, sent = input_cache.resize_rgb, []

    def resize_and_signal(rgb, size):  # runs in a decoding thread; the main thread waits on the pool
        if not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)
        return original(rgb, size)

    monkeypatch.setattr(input_cache, "resize_rgb", resize_and_signal)
    rc = cli.main(_args(data, tmp_path))
    _stopped(rc, capsys.readouterr().err)
    assert sent
    assert not (data / "cache").exists() or not any((data / "cache").iterdir())  # no cache, no temporary
    assert set(_statuses(tmp_path)) <= {"KILLED"}  # the run, if it had started, KILLED


class SignalAtTest(pl.Callback):
    def __init__(self):
        self.sent = False

    def _send(self, *args, **kwargs) -> None:
        if not self.sent:
            self.sent = True
            os.kill(os.getpid(), signal.SIGTERM)

    on_test_batch_start = on_predict_batch_start = _send


def test_sigterm_while_the_test_split_is_evaluated(tiny_dataset, tmp_path, monkeypatch, capsys):
    callback = SignalAtTest()
    original = train_run.train_and_test

    def with_callback(config, tracker, run_id, run_dir, data, manifest, resume_ckpt, progress, callbacks, *a, **k):
        return original(config, tracker, run_id, run_dir, data, manifest, resume_ckpt, progress,
                        [*callbacks, callback], *a, **k)

    monkeypatch.setattr(train_run, "train_and_test", with_callback)
    rc = cli.main(_args(tiny_dataset, tmp_path))
    _stopped(rc, capsys.readouterr().err)
    assert callback.sent  # the signal came during testing, after training
    assert _statuses(tmp_path) == ["KILLED"]
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert not (run_dir / "predictions" / "test_predictions.parquet").exists()
    assert (run_dir / "checkpoints" / "last.ckpt").exists()  # trained: resumable from its last checkpoint
