"""A build worker that dies (the kernel's OOM killer, say: here a SIGKILL) ends the build with a one-line error
and exit 2 instead of a wait without end, writes no manifest, and the same command then resumes and finishes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmark.liveness import process_table

CLI = "import sys; from benchmark.cli import main; sys.exit(main())"

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers in /proc (Linux)")


def workers_of(pid: int) -> list[int]:
    """The multiprocessing workers (not the resource tracker) whose parent is ``pid``."""
    out = []
    for child, (ppid, _) in process_table().items():
        if ppid != pid:
            continue
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # ended while we looked
            continue
        if "multiprocessing" in cmdline and "resource_tracker" not in cmdline:
            out.append(child)
    return out


def build(out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CLI, "data", "build", "--scenes", "6", "--workers", "2",
                             "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_a_killed_worker_fails_the_build_in_one_line_and_the_same_command_resumes(tmp_path):
    out = tmp_path / "six"
    proc = build(out)
    deadline = time.monotonic() + 120
    while len(workers_of(proc.pid)) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    victims = workers_of(proc.pid)
    assert victims, "no worker started"
    time.sleep(1.0)  # the worker has its first scene
    os.kill(victims[0], signal.SIGKILL)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the build still waits two minutes after its worker was killed")
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert proc.returncode == 2, err[-2000:]
    assert len(lines) == 1 and "a build worker died" in lines[0] and str(out) in lines[0], err[-2000:]
    assert not (out / "manifest.json").exists()
    again = build(out)
    stdout, err = again.communicate(timeout=300)
    assert again.returncode == 0, err[-2000:]
    assert (out / "manifest.json").exists() and "6 scenes" in stdout
