"""A run whose process died is recognised, and a run that is alive elsewhere is not reopened (issue 12).

``forscene-bench run`` holds ``runs/<id>/run.lock`` (``fcntl.flock``) while it works (``benchmark.liveness``).
Through the command line in subprocesses: a run SIGKILLed mid-training stays RUNNING, ``leaderboard`` finds it
dead and marks it FAILED (``forscene.ended = process died``), and ``run --resume`` continues it to the end; a
run whose lock this test holds is refused (exit 2, one line naming the run and the pid). In-process: the lock's
hand-over, the states the reaper tells apart, and ``--resume latest`` choosing by ``held_out``."""

from __future__ import annotations

import fcntl
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from conftest import TINY_SIZE, refused, tiny_sets

CLI = str(Path(sys.executable).with_name("forscene-bench"))
MAX_STEPS = 24
EVERY = 3  # checkpoint period (steps)


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}


def cli(*args, cwd=None, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([CLI, *map(str, args)], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout, check=False)




def hold(run_dir: Path):
    """Hold ``run_dir/run.lock`` as a live run would, independently of ``benchmark.liveness``: this process's
    record written atomically (temporary + rename), then the file flocked. Close the handle to let go."""
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / ".run.lock.test-tmp"
    tmp.write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": "now"}))
    os.replace(tmp, run_dir / "run.lock")
    handle = open(run_dir / "run.lock", "r+")  # noqa: SIM115 (the caller holds it open)
    fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return handle


def is_locked(path: Path) -> bool:
    with open(path) as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
        return False


def whole_zip(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.testzip() is None
    except (OSError, zipfile.BadZipFile, EOFError, ValueError):
        return False


def client(uri: str):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


# ---- a SIGKILLed run: found dead, marked FAILED, resumed ------------------------------------------------------
def test_a_sigkilled_run_is_found_dead_marked_failed_and_resumed(tiny_dataset, tmp_path):
    uri, runs = f"sqlite:///{tmp_path / 'mlflow.db'}", tmp_path / "runs"
    sets = tiny_sets(checkpoint_every_n_steps=EVERY, val_every_n_epochs=1000)
    args = ["run", "--model", "alexnet_depth", "--data", tiny_dataset, "--tracking-uri", uri, "--runs-dir", runs,
            "--max-steps", MAX_STEPS, "--no-progress", "--no-verify", *[a for s in sets for a in ("--set", s)]]
    proc = subprocess.Popen([CLI, *map(str, args)], cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 400
        ckpt = None
        while ckpt is None:  # the first whole periodic checkpoint: kill at once, far from the next one
            assert proc.poll() is None, f"the run exited ({proc.returncode}) before its first checkpoint"
            assert time.monotonic() < end, "no checkpoint within 400 s"
            found = list(runs.glob("*/checkpoints/last.ckpt"))
            if found and whole_zip(found[0]):
                ckpt = found[0]
            else:
                time.sleep(0.05)
        run_dir = ckpt.parent.parent
        assert is_locked(run_dir / "run.lock")  # held while it trains
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    run_id = run_dir.name
    import torch

    killed_at = torch.load(ckpt, map_location="cpu", weights_only=False)["global_step"]
    assert 0 < killed_at < MAX_STEPS
    record = json.loads((run_dir / "run.lock").read_text())
    assert record["pid"] == proc.pid and record["run_id"] == run_id and record["host"] == socket.gethostname()
    assert not is_locked(run_dir / "run.lock")  # the OS let go of it
    assert client(uri).get_run(run_id).info.status == "RUNNING"  # what MLflow still believes

    board = cli("leaderboard", "--tracking-uri", uri, "--runs-dir", runs, "--out", tmp_path / "board", "--no-log",
                cwd=tmp_path)
    assert board.returncode == 0, board.stderr[-3000:]
    assert f"run {run_id} was RUNNING but its process died (pid {proc.pid}" in board.stderr
    dead = client(uri).get_run(run_id)
    assert dead.info.status == "FAILED" and dead.data.tags["forscene.ended"] == "process died"
    assert f"pid {proc.pid}" in dead.data.tags["forscene.ended_detail"]

    resumed = cli("run", "--model", "alexnet_depth", "--data", tiny_dataset, "--tracking-uri", uri, "--runs-dir",
                  runs, "--resume", run_id, "--no-progress", "--no-verify", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"resuming from {ckpt}" in resumed.stderr and f"MLflow run id: {run_id}" in resumed.stdout
    assert f"steps {MAX_STEPS}," in resumed.stdout
    done = client(uri).get_run(run_id)
    assert done.info.status == "FINISHED" and "forscene.ended" not in done.data.tags
    assert not is_locked(run_dir / "run.lock")


# ---- a live run is not reopened ---------------------------------------------------------------------------------
def _unfinished_run(tmp_path, status: str = "RUNNING", held_out=None, name: str = "r") -> tuple[str, str, Path]:
    """A run with a whole last.ckpt and a saved config in the store: (tracking URI, run id, run folder)."""
    import torch

    from benchmark.tracking import Tracker
    from benchmark.train.config import RunConfig, config_yaml

    uri = f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}"
    (tmp_path / "store").mkdir(exist_ok=True)
    tracker = Tracker(uri)
    config = RunConfig.from_dict({"model": "alexnet_depth", "input_size": TINY_SIZE, "held_out": held_out})
    run_id = tracker.start(run_name=name, tags={"forscene.model": "alexnet_depth", "forscene.profile": "quick",
                                                "seed": "0", "dataset.id": "c0ffee"})
    run_dir = tmp_path / "runs" / run_id
    tracker.set_tags({"forscene.run_dir": str(run_dir)})
    tracker.log_params({"held_out": str(held_out)})
    if status != "RUNNING":
        tracker.end(status)
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "config.yaml").write_text(config_yaml(config))
    buffer = io.BytesIO()
    torch.save({"pytorch-lightning_version": "2.6", "state_dict": {}, "loops": {}, "hyper_parameters": {},
                "global_step": 2}, buffer)  # the keys resume checks for (benchmark.train.run._check_checkpoint_archive)
    (run_dir / "checkpoints" / "last.ckpt").write_bytes(buffer.getvalue())
    return uri, run_id, run_dir


def test_resume_of_a_run_whose_lock_is_held_is_refused(tiny_dataset, tmp_path):
    uri, run_id, run_dir = _unfinished_run(tmp_path)
    handle = hold(run_dir)
    try:
        proc = cli("run", "--model", "alexnet_depth", "--data", tiny_dataset, "--tracking-uri", uri, "--runs-dir",
                   tmp_path / "runs", "--resume", run_id, "--no-progress", "--no-verify", cwd=tmp_path)
    finally:
        handle.close()
    refused(proc, "--resume", f"run {run_id}", "still running", f"pid {os.getpid()}", str(run_dir / "run.lock"))
    run = client(uri).get_run(run_id)
    assert run.info.status == "RUNNING"  # untouched
    assert json.loads((run_dir / "run.lock").read_text())["pid"] == os.getpid()  # our record, not overwritten


def _open(uri, tmp_path, resume, **config):
    """``train.run._open_run`` of an alexnet_depth config against the fake dataset checksum c0ffee."""
    from benchmark.tracking import Tracker
    from benchmark.train.config import RunConfig
    from benchmark.train.run import _open_run

    run_config = RunConfig.from_dict({"model": "alexnet_depth", "input_size": TINY_SIZE, **config})
    return _open_run(Tracker(uri), run_config, {"checksum": "c0ffee"}, tmp_path / "runs", resume)


def test_resume_latest_refuses_when_the_newest_run_is_alive(tmp_path):
    from benchmark.liveness import RunInUseError

    _unfinished_run(tmp_path, "KILLED", name="older")
    uri, run_id, run_dir = _unfinished_run(tmp_path, name="newer")
    with hold(run_dir), pytest.raises(RunInUseError, match=f"run {run_id} is still running.*pid {os.getpid()}"):
        _open(uri, tmp_path, "latest")
    assert client(uri).get_run(run_id).info.status == "RUNNING"


def test_resume_of_a_dead_running_run_reopens_it_and_takes_its_lock(tmp_path):
    uri, run_id, run_dir = _unfinished_run(tmp_path)
    hold(run_dir).close()  # a lock file left by a process that died
    opened, _, ckpt, folder, lock = _open(uri, tmp_path, run_id)
    try:
        assert (opened, folder, ckpt) == (run_id, run_dir, run_dir / "checkpoints" / "last.ckpt")
        assert is_locked(run_dir / "run.lock")
        record = json.loads((run_dir / "run.lock").read_text())
        assert record["pid"] == os.getpid() and record["run_id"] == run_id
    finally:
        lock.release()
    assert not is_locked(run_dir / "run.lock")
    assert not [p.name for p in run_dir.iterdir() if p.name.startswith(".")]  # no temporary left


@pytest.mark.parametrize("held_out, expected", [(None, "all seen"), ("chair", "chair"), ("sofa", "sofa")])
def test_resume_latest_picks_the_run_with_the_same_held_out(tmp_path, held_out, expected):
    ids = {}
    for name, value in [("chair", "chair"), ("all seen", None), ("sofa", "sofa")]:  # sofa newest, chair oldest
        uri, ids[name], _ = _unfinished_run(tmp_path, "KILLED", held_out=value, name=name)
        time.sleep(0.01)  # distinct start times
    run_id, config, _, _, lock = _open(uri, tmp_path, "latest", held_out=held_out)
    lock.release()
    assert run_id == ids[expected] and config.held_out == held_out


def test_resume_latest_with_no_run_of_that_held_out_names_it(tmp_path):
    from benchmark.errors import CheckpointError

    uri, _, _ = _unfinished_run(tmp_path, "KILLED", held_out=None)
    with pytest.raises(CheckpointError, match="held_out bed"):
        _open(uri, tmp_path, "latest", held_out="bed")


# ---- the lock itself ------------------------------------------------------------------------------------------
def test_a_second_process_cannot_take_a_held_lock_and_takes_it_once_released(tmp_path):
    from benchmark.liveness import acquire

    take = ("import sys\nfrom benchmark.liveness import RunInUseError, acquire\n"
            "try:\n    acquire(sys.argv[1], 'r1')\n    print('taken')\n"
            "except RunInUseError as e:\n    print('refused:', e)\n")
    lock = acquire(tmp_path / "r1", "r1")
    first = subprocess.run([sys.executable, "-c", take, str(tmp_path / "r1")], capture_output=True, text=True,
                           check=False)
    assert first.stdout.startswith("refused: run r1 is still running") and f"pid {os.getpid()}" in first.stdout
    lock.release()
    second = subprocess.run([sys.executable, "-c", take, str(tmp_path / "r1")], capture_output=True, text=True,
                            check=False)
    assert second.stdout == "taken\n", second.stderr
    assert json.loads((tmp_path / "r1" / "run.lock").read_text())["pid"] != os.getpid()  # the new holder's record


def test_a_probe_in_progress_does_not_refuse_an_acquirer(tmp_path):
    """Someone looking (the reaper holds the lock for a moment) delays an acquirer; it does not refuse it."""
    import threading

    from benchmark.liveness import acquire, held_by_live_process, probe

    take = "import sys; from benchmark.liveness import acquire; acquire(sys.argv[1], 'r')"
    subprocess.run([sys.executable, "-c", take, str(tmp_path / "r")], check=True)  # a holder that has died
    taken, looked = [], []
    with probe(tmp_path / "r") as (state, _):
        assert state == "free"
        workers = [threading.Thread(target=lambda: taken.append(acquire(tmp_path / "r", "r"))),
                   threading.Thread(target=lambda: looked.append(held_by_live_process(tmp_path / "r")))]
        for worker in workers:
            worker.start()
        time.sleep(0.3)
        assert not taken and not looked  # waiting
    for worker in workers:
        worker.join(timeout=10)
    assert taken and is_locked(tmp_path / "r" / "run.lock")
    assert looked == [None] or looked[0]["pid"] == os.getpid()  # free, or already taken by the acquirer
    taken[0].release()


def test_the_reaper_marks_only_runs_whose_lock_exists_and_is_free(tmp_path):
    from benchmark.liveness import reap_dead_runs

    uri, dead, dead_dir = _unfinished_run(tmp_path, name="dead")
    hold(dead_dir).close()
    _, alive, alive_dir = _unfinished_run(tmp_path, name="alive")
    _, legacy, _ = _unfinished_run(tmp_path, name="legacy")  # an older version's run: no lock file
    _, killed, killed_dir = _unfinished_run(tmp_path, "KILLED", name="killed")
    hold(killed_dir).close()
    with hold(alive_dir):
        assert reap_dead_runs(uri, tmp_path / "runs") == [dead]
        assert reap_dead_runs(uri, tmp_path / "runs") == []  # once
    runs = {r: client(uri).get_run(r) for r in (dead, alive, legacy, killed)}
    assert {r: v.info.status for r, v in runs.items()} == {dead: "FAILED", alive: "RUNNING", legacy: "RUNNING",
                                                          killed: "KILLED"}
    assert runs[dead].data.tags["forscene.ended"] == "process died"
    assert all("forscene.ended" not in runs[r].data.tags for r in (alive, legacy, killed))
    assert reap_dead_runs(uri, tmp_path / "runs") == [alive]  # let go of: now it counts as dead


def test_the_reaper_does_not_create_a_store(tmp_path):
    from benchmark.liveness import reap_dead_runs

    assert reap_dead_runs(f"sqlite:///{tmp_path / 'none' / 'mlflow.db'}", tmp_path / "runs") == []
    assert not (tmp_path / "none").exists()


# ------------------------------------------------------------------------------------------------ heartbeat


def test_a_heartbeat_beats_at_most_every_interval_and_ignores_an_unwritable_folder(tmp_path):
    from benchmark.liveness import Heartbeat, heartbeat_age

    heart = Heartbeat(tmp_path, every_s=10.0)
    assert heartbeat_age(tmp_path) is None  # never beat
    assert heart.beat(now=100.0) and (tmp_path / "heartbeat").exists()
    assert not heart.beat(now=105.0)  # 5 s later: too soon
    assert heart.beat(now=110.5)
    assert heartbeat_age(tmp_path) < 5.0
    assert not Heartbeat(tmp_path / "missing" / "folder").beat()  # no folder: no beat, no error


def test_a_held_run_is_refused_with_its_heartbeat_age_and_a_hung_warning_when_old(tmp_path):
    from benchmark.liveness import RunInUseError, in_use, lock_path

    run_dir = tmp_path / "r"
    run_dir.mkdir()
    beat = run_dir / "heartbeat"
    beat.touch()
    now = time.time()
    os.utime(beat, (now - 30, now - 30))
    info = {"pid": os.getpid(), "host": socket.gethostname(), "started": "then"}
    fresh = str(in_use("abc", lock_path(run_dir), info))
    assert "last heartbeat 30 s ago" in fresh and "hung" not in fresh
    os.utime(beat, (now - 20 * 60, now - 20 * 60))
    stale = in_use("abc", lock_path(run_dir), info)
    assert isinstance(stale, RunInUseError) and "no heartbeat for 20 min: it may be hung" in str(stale)
    assert "\n" not in str(stale)


def test_a_run_beats_while_it_trains(tiny_run):
    run_dir = tiny_run["runs_dir"] / tiny_run["run_id"]
    beat = run_dir / "heartbeat"
    assert beat.exists()
    assert beat.stat().st_mtime >= (run_dir / "config.yaml").stat().st_mtime  # touched after the run started
