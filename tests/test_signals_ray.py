"""Real signals to real ``forscene-bench ... --engine ray`` processes (issue 29, item 9): a data build stopped by
SIGTERM / SIGINT exits 143 / 130 with one line, leaves no manifest and resumes to the checksum of an
uninterrupted build; a SIGKILLed build leaves no Ray process behind (the watchdog ends Ray's agents); a sweep
of tiny network runs stopped by SIGTERM exits 143 with its children KILLED (``last.ckpt`` saved), its parent
KILLED, and nothing of its Ray instance left.

Each command runs with ``RAY_TMPDIR`` set to a fresh short folder, so its Ray session is its own; "nothing left"
is checked on the driver's process tree noted just before the signal (every Ray process the driver started,
the agents and workers below the raylet, the watchdog) and on any process whose command line names the
session folder. Zombies (ended, waiting to be reaped by init) count as ended."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from conftest import TINY_SCENES, TINY_SEED, tiny_sets

pytest.importorskip("ray", reason="the Ray extra is not installed: pip install -e '.[ray]'")

CLI = str(Path(sys.executable).with_name("forscene-bench"))
SCENES = TINY_SCENES  # the session's tiny dataset is the uninterrupted build to compare with


@pytest.fixture
def ray_tmp():
    """A short folder for Ray's session (its sockets' paths must stay under 108 bytes)."""
    folder = tempfile.mkdtemp(prefix="fsr-", dir="/tmp")
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _start(args, cwd, ray_tmp) -> tuple[subprocess.Popen, list[str]]:
    environ = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "RAY_ADDRESS")}
    environ["RAY_TMPDIR"] = ray_tmp
    proc = subprocess.Popen([CLI, *map(str, args)], cwd=cwd, env=environ, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    return proc, lines


def _until(condition, proc, lines, what: str, timeout: float = 360.0) -> None:
    # 360 s: with a training run beside the suite on 2 cores a Ray worker took over 180 s to start training
    end = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, f"exited {proc.returncode} before {what}: {''.join(lines)[-3000:]}"
        assert time.monotonic() < end, f"no {what} in {timeout} s: {''.join(lines)[-3000:]}"
        time.sleep(0.1)


def _tree(pid: int) -> dict[int, str]:
    from benchmark.liveness import descendants

    return descendants([pid])


def _alive(noted: dict[int, str], ray_tmp: str) -> list[str]:
    """Processes of ``noted`` ({pid: start time}) still running, and any naming ``ray_tmp``: "pid cmdline"."""
    from benchmark.liveness import process_table

    left = []
    for pid, (_, start) in process_table().items():
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if stat[stat.rindex(")") + 2] == "Z":  # ended; init reaps it
            continue
        if noted.get(pid) == start or ray_tmp in cmdline:
            left.append(f"{pid} {cmdline[:120]}")
    return left


def _nothing_left(noted, ray_tmp, within: float = 15.0) -> None:
    end = time.monotonic() + within
    while _alive(noted, ray_tmp) and time.monotonic() < end:
        time.sleep(0.2)
    assert not _alive(noted, ray_tmp), _alive(noted, ray_tmp)


def _one_line(text: str, signum: int) -> None:
    assert "Traceback" not in text and "SIGTERM received" not in text, text[-3000:]
    stopped = [line for line in text.splitlines() if line.startswith("forscene-bench:")]
    assert stopped == [f"forscene-bench: stopped by {signal.Signals(signum).name}"], text[-3000:]


def _shards(out: Path) -> list[Path]:
    return [p for p in (out / "scenes").iterdir() if (p / "metadata.json").is_file()] if (out / "scenes").is_dir() else []


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=lambda s: s.name)
def test_a_ray_build_stops_on_a_signal_and_resumes(signum, tiny_dataset, tmp_path, ray_tmp):
    out = tmp_path / "ray-build"
    args = ["data", "build", "--engine", "ray", "--scenes", SCENES, "--seed", TINY_SEED, "--out", out, "--quiet"]
    proc, lines = _start(args, tmp_path, ray_tmp)
    try:
        _until(lambda: _shards(out), proc, lines, "a first shard")  # Ray runs, tasks are building
        noted = _tree(proc.pid)
        assert any("raylet" in Path(f"/proc/{p}/cmdline").read_text(errors="replace") for p in noted
               if Path(f"/proc/{p}/cmdline").exists()), noted  # the local instance is the driver's
        t0 = time.monotonic()
        proc.send_signal(signum)
        rc = proc.wait(timeout=60)
        stopped_s = time.monotonic() - t0
    finally:
        proc.kill()
    text = "".join(lines)
    assert rc == (-9 if signum == signal.SIGKILL else 128 + signum), text[-3000:]
    assert stopped_s < 20, stopped_s
    if signum != signal.SIGKILL:
        _one_line(text, signum)
    _nothing_left(noted, ray_tmp)  # Ray's agents included, after a SIGKILL too (the watchdog)
    assert not (out / "manifest.json").exists()  # an incomplete build has no manifest
    assert len(_shards(out)) < SCENES, "the build finished before the signal: nothing was tested"

    if signum == signal.SIGTERM:  # resumable as a local build is: the rest is built, the checksum is the same
        from benchmark.data.build import BuildConfig, build_dataset
        from benchmark.sources import ProceduralSource

        kept = {p.name: (p / "metadata.json").stat().st_mtime_ns for p in _shards(out)}
        resumed = build_dataset(ProceduralSource(scenes=SCENES), out, BuildConfig(seed=TINY_SEED), workers=2,
                                progress=False)
        assert {p.name: (p / "metadata.json").stat().st_mtime_ns for p in _shards(out) if p.name in kept} == kept
        assert resumed["checksum"] == json.loads((tiny_dataset / "manifest.json").read_text())["checksum"]


def test_a_ray_sweep_stopped_by_sigterm_kills_its_runs(tiny_dataset, tmp_path, ray_tmp):
    """Two tiny network runs as Ray tasks; SIGTERM once one of them trains: exit 143, every child run KILLED
    (the training one with the ``last.ckpt`` the signal made it write), the parent KILLED, no Ray process left."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    sets = tiny_sets(checkpoint_every_n_steps=100000, val_every_n_epochs=1000, threads=1)
    args = ["sweep", "--models", "resnet_depth", "--seeds", "0,1", "--data", tiny_dataset, "--tracking-uri", uri,
            "--runs-dir", tmp_path / "runs", "--no-progress", "--engine", "ray", "--set", "max_steps=100000",
            *[arg for s in sets for arg in ("--set", s)]]
    proc, lines = _start(args, tmp_path, ray_tmp)

    def training() -> bool:  # a worker's log (its stderr, in the session folder) says the loop has started
        return any("training resnet_depth" in p.read_text(errors="replace")
                   for p in Path(ray_tmp).glob("ray/session_*/logs/worker-*.err"))

    try:
        _until(training, proc, lines, "a run training")
        time.sleep(1.0)  # some steps
        noted = _tree(proc.pid)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=90)
        stopped_s = time.monotonic() - t0
    finally:
        proc.kill()
    text = "".join(lines)
    assert rc == 143, text[-3000:]
    assert stopped_s < 45, stopped_s
    _one_line(text, signal.SIGTERM)
    _nothing_left(noted, ray_tmp)

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("forscene-bench")
    runs = client.search_runs([exp.experiment_id])
    (parent,) = [r for r in runs if r.data.tags.get("forscene.sweep_parent") == "true"]
    children = [r for r in runs if r.info.run_id != parent.info.run_id]
    assert parent.info.status == "KILLED"
    assert children and all(r.info.status == "KILLED" for r in children), [r.info.status for r in children]
    assert all(r.data.tags.get("mlflow.parentRunId") == parent.info.run_id for r in children)
    saved = [r for r in children if (tmp_path / "runs" / r.info.run_id / "checkpoints" / "last.ckpt").is_file()]
    assert saved, "no child wrote last.ckpt on the signal"
    record = json.loads(Path(client.download_artifacts(parent.info.run_id, "sweep.json", str(tmp_path))).read_text())
    assert {c["status"] for c in record["children"]} <= {"killed"}
