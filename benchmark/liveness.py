"""Is a RUNNING MLflow run really running? A lock file in its run folder says so.

MLflow's status is written by the process itself, so a process that dies without a word (SIGKILL, the
out-of-memory killer, a power cut) leaves its run RUNNING forever. While ``forscene-bench run`` works on a
run, it holds ``runs/<run_id>/run.lock`` locked with ``fcntl.flock(LOCK_EX | LOCK_NB)``; the file holds, as
JSON, the pid, host, start time and command of the process. The operating system drops the lock when the
process ends, however it ends (an exception, a signal, SIGKILL), so:

* lock file held: a live process works on the run. ``run --resume`` refuses it (:class:`RunInUseError`, exit 2);
* lock file present and not held: the process died. ``--resume`` reopens the run; the commands that read runs
  (``sweep``, ``leaderboard``) mark a RUNNING one FAILED with the tag ``forscene.ended = process died``
  (:func:`reap_dead_runs`);
* no lock file: a run made before this module, or by another command (``depth train``, ``submit``): left alone.

The file is written atomically and the lock handed over without a gap: a new file is written, flushed and
locked under a temporary name, then linked (a first lock) or renamed (a resume, while the old inode is held)
into place; a process that locked the old inode sees that the name now points elsewhere and tries again.
Whoever only looks (:func:`probe`) holds the lock for a moment; an acquirer (and :func:`held_by_live_process`)
that finds it held while the process it records is not alive on this host looks again for ``WAIT_S`` seconds
before calling it held.

Hung, not dead: a process that is alive but stuck (a deadlock, a stalled network file system) keeps its lock.
While a run trains, validates, tests or warms up its force tower it also touches ``runs/<run_id>/heartbeat``
(:class:`Heartbeat`, at most every ``HEARTBEAT_EVERY_S`` seconds, from the loop itself, never from a thread that
would beat on for a stuck loop). The refusal of a held run (:func:`in_use`, ``--resume``, a sweep meeting it)
says how long ago it last beat, and past ``HUNG_S`` that it may be hung and how to stop it; nothing is ever
ended for a stale heartbeat alone (a long evaluation on a slow machine is not a hang).

Limits: flock is as good as the file system's: local disks and NFSv4 (Linux emulates flock with POSIX locks)
carry it, a network mount with locking off does not. A child forked by the run (a DataLoader worker) shares the
locked file until it exits. POSIX only (``fcntl``); elsewhere no lock is taken and nothing is reaped.

Imports nothing heavy (MLflow only inside :func:`reap_dead_runs`).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
import uuid
from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path

from benchmark.errors import ForSceneError
from benchmark.files.atomic import pid_alive

LOCK_NAME = "run.lock"  # in the run folder
HEARTBEAT_NAME = "heartbeat"  # in the run folder: its modification time is the run's last sign of progress
HEARTBEAT_EVERY_S = 10.0  # a beat at most this often
HUNG_S = 600.0  # a held run whose last beat is older than this may be hung (the refusal says so)
ENDED_TAG = "forscene.ended"  # why a run that did not end itself was ended ("process died")
ENDED_DETAIL_TAG = "forscene.ended_detail"  # which process, which lock, found by whom and when
DIED = "process died"
WAIT_S = 2.0  # how long an acquirer waits out someone who is only looking (probe) before refusing
SUPPORTED = os.name == "posix"


class RunInUseError(ForSceneError):
    """The run is still running in another process (its lock file is held): exit code 2."""


def lock_path(run_dir: str | os.PathLike) -> Path:
    return Path(run_dir) / LOCK_NAME


def read_info(path: str | os.PathLike) -> dict:
    """What a lock file records ({} when it is missing or unreadable)."""
    try:
        info = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def _alive_here(info: dict) -> bool:
    """The recorded process runs on this host (signal 0 reaches it, or it belongs to another user)."""
    pid = info.get("pid")
    if info.get("host") != socket.gethostname() or not isinstance(pid, int) or pid <= 0:
        return False
    return pid_alive(pid)


def _same_file(fd: int, path: Path) -> bool:
    """``fd`` is still the file ``path`` names (not replaced or removed since it was opened)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (own.st_dev, own.st_ino) == (st.st_dev, st.st_ino)


def _open_existing(path: Path) -> int | None:
    """A read-write descriptor of ``path`` (read-only where writing is not allowed), or None if it is missing."""
    for flags in (os.O_RDWR, os.O_RDONLY):
        try:
            return os.open(path, flags | os.O_CLOEXEC)
        except FileNotFoundError:
            return None
        except PermissionError:
            continue
    return None


def _try_flock(fd: int) -> bool:
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def describe(info: dict) -> str:
    """``pid 123 on host, started 2024-...`` (what the lock file records)."""
    if not info:
        return "pid unknown (the lock file is unreadable)"
    return f"pid {info.get('pid', '?')} on {info.get('host', '?')}, started {info.get('started', '?')}"


def heartbeat_path(run_dir: str | os.PathLike) -> Path:
    return Path(run_dir) / HEARTBEAT_NAME


class Heartbeat:
    """``beat()`` touches the run folder's heartbeat file, at most every ``every_s`` seconds (the first call
    always); an unwritable folder is ignored (the lock, not the heartbeat, decides who owns a run)."""

    def __init__(self, run_dir: str | os.PathLike, every_s: float = HEARTBEAT_EVERY_S):
        self.path = heartbeat_path(run_dir)
        self.every_s = float(every_s)
        self._last = -float("inf")

    def beat(self, now: float | None = None) -> bool:
        """Touch the file unless the last beat is under ``every_s`` old; whether it was touched."""
        now = time.monotonic() if now is None else now
        if now - self._last < self.every_s:
            return False
        self._last = now
        try:
            self.path.touch()
            os.utime(self.path)
        except OSError:
            return False
        return True


def heartbeat_age(run_dir: str | os.PathLike, now: float | None = None) -> float | None:
    """Seconds since the run last beat (by the file's modification time), None if it never did."""
    try:
        mtime = heartbeat_path(run_dir).stat().st_mtime
    except OSError:
        return None
    return max(0.0, (time.time() if now is None else now) - mtime)


def heartbeat_note(run_dir: str | os.PathLike, now: float | None = None) -> str:
    """``; last heartbeat 12 s ago`` (and past ``HUNG_S`` the warning that it may be hung), or nothing."""
    age = heartbeat_age(run_dir, now)
    if age is None:
        return ""
    if age <= HUNG_S:
        return f"; last heartbeat {age:.0f} s ago"
    return (f"; no heartbeat for {age / 60:.0f} min: it may be hung (stop it with kill, its pid above, then "
            "resume)")


def in_use(run_id: str, path: Path, info: dict, prefix: str = "") -> RunInUseError:
    """The refusal of a run whose lock ``path`` is held, naming the run, the pid its lock file records and how
    long ago the run last beat (:class:`Heartbeat`)."""
    alive = "" if _alive_here(info) or info.get("host") != socket.gethostname() else \
        " (that pid no longer runs here, yet another process holds the lock)"
    return RunInUseError(f"{prefix}run {run_id} is still running in another process ({describe(info)}{alive}"
                         f"{heartbeat_note(path.parent)}; its lock {path} is held): let it finish or stop it, "
                         "then resume")


class RunLock:
    """The held lock of one run folder; :meth:`release` (or the process's end) lets it go."""

    def __init__(self, fd: int | None, path: Path, info: dict):
        self.fd, self.path, self.info = fd, path, info

    def release(self) -> None:
        if self.fd is None:
            return
        import fcntl

        with contextlib.suppress(OSError):
            fcntl.flock(self.fd, fcntl.LOCK_UN)
        with contextlib.suppress(OSError):
            os.close(self.fd)
        self.fd = None

    def __enter__(self) -> RunLock:  # noqa: PYI034 (Python 3.10 has no typing.Self)
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _locked_temporary(run_dir: Path, info: dict) -> tuple[int, Path]:
    """A new file beside the lock holding ``info``, flushed and locked by us: (descriptor, its temporary name)."""
    tmp = run_dir / f".{LOCK_NAME}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"  # files.atomic's temporary names
    fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
    try:
        os.write(fd, (json.dumps(info, indent=1) + "\n").encode())
        os.fsync(fd)
        if not _try_flock(fd):  # nobody else knows this name
            raise OSError(f"{tmp}: cannot lock a new file")
    except BaseException:
        os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    return fd, tmp


def acquire(run_dir: str | os.PathLike, run_id: str, wait_s: float = WAIT_S, prefix: str = "") -> RunLock:
    """Hold ``run_dir/run.lock`` for this process (the folder is created); :class:`RunInUseError` (its message
    starting with ``prefix``) naming the run and the holder's pid if a live process holds it. Returns the
    :class:`RunLock` (keep it: its :meth:`~RunLock.release`, or the process's end, lets the lock go)."""
    run_dir = Path(run_dir)
    path = lock_path(run_dir)
    info = {"pid": os.getpid(), "host": socket.gethostname(), "run_id": run_id,
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"), "started_unix": time.time(),
            "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else ""}
    if not SUPPORTED:
        return RunLock(None, path, info)
    run_dir.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + wait_s
    while True:
        old = _open_existing(path)
        if old is not None:
            if not _try_flock(old):
                holder = read_info(path)
                os.close(old)
                if _alive_here(holder) or time.monotonic() > deadline:
                    raise in_use(run_id, path, holder, prefix)
                time.sleep(0.05)  # someone who only looks (probe), or a holder that has just died
                continue
            if not _same_file(old, path):  # replaced or removed while we opened it: look again
                os.close(old)
                continue
        fd, tmp = _locked_temporary(run_dir, info)
        try:
            if old is None:
                try:
                    os.link(tmp, path)  # only if no one created the lock meanwhile
                except FileExistsError:
                    os.close(fd)
                    continue
                except OSError:  # a file system without hard links: a rename (a narrow race instead of none)
                    if path.exists():
                        os.close(fd)
                        continue
                    os.replace(tmp, path)
            else:
                os.replace(tmp, path)  # we hold the old inode: nobody can hold the name between the two
        except OSError:
            os.close(fd)
            raise
        finally:
            tmp.unlink(missing_ok=True)
            if old is not None:
                os.close(old)  # releases the old inode; a waiter on it finds the name moved and retries
        return RunLock(fd, path, info)


@contextlib.contextmanager
def probe(run_dir: str | os.PathLike) -> Iterator[tuple[str, dict]]:
    """("absent" | "held" | "free", the lock file's record) of a run folder. While the block runs on "free", the
    lock is held by this process, so nobody resumes the run in the meantime (mark it, then let go)."""
    path = lock_path(run_dir)
    fd = _open_existing(path) if SUPPORTED else None
    if fd is None:
        yield "absent", {}
        return
    try:
        for _ in range(10):  # another prober or a hand-over: look again
            if _try_flock(fd):
                if _same_file(fd, path):
                    break
                os.close(fd)
                fd = _open_existing(path)
                if fd is None:
                    yield "absent", {}
                    return
                continue
            yield "held", read_info(path)
            return
        else:
            yield "held", read_info(path)
            return
        yield "free", read_info(path)
    finally:
        if fd is not None:
            os.close(fd)


def held_by_live_process(run_dir: str | os.PathLike, wait_s: float = WAIT_S) -> dict | None:
    """The lock record of ``run_dir`` if a live process holds it, else None. A lock held while the process it
    records does not run here (someone probing it for a moment) is looked at again for up to ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while True:
        with probe(run_dir) as (state, info):
            if state != "held":
                return None
        if _alive_here(info) or time.monotonic() > deadline:
            return info
        time.sleep(0.05)


def run_folder(run, runs_dir: str | os.PathLike) -> Path:
    """The folder of an MLflow run: its ``forscene.run_dir`` tag, else ``runs_dir/<run_id>``."""
    return Path(run.data.tags.get("forscene.run_dir") or Path(runs_dir) / run.info.run_id)


def reap_dead_runs(uri: str, runs_dir: str | os.PathLike = "runs", experiment: str = "forscene-bench",
                   found_by: str = "forscene-bench", *, status: str = "FAILED", why: str = DIED,
                   started_after: float | None = None) -> list[str]:
    """Mark ``status`` (FAILED) every RUNNING run of ``experiment`` whose lock file exists and is not held (its
    process died), with the tags ``forscene.ended = why`` (``process died``) and ``forscene.ended_detail``;
    returns their ids. Runs without a lock file are left as they are. A SQLite store that does not exist yet is
    not created. ``started_after`` (seconds since the epoch): only runs started since (a stopped Ray sweep marks
    the runs its force-cancelled tasks left KILLED: ``engines.ray_engine.SweepRunner.stop``)."""
    if not SUPPORTED:
        return []
    if uri.startswith("sqlite:///") and not Path(uri[len("sqlite:///"):]).is_file():
        return []
    from mlflow.tracking import MlflowClient

    from benchmark.tracking import store_lock

    with store_lock(uri):
        client = MlflowClient(tracking_uri=uri)
        exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    running, token = [], None
    query = "attributes.status = 'RUNNING'" + (f" and attributes.start_time >= {int(started_after * 1000)}"
                                               if started_after is not None else "")
    while True:
        page = client.search_runs([exp.experiment_id], filter_string=query,
                                  max_results=1000, page_token=token)
        running += list(page)
        token = page.token
        if not token:
            break
    reaped = []
    for run in running:
        run_dir = run_folder(run, runs_dir)
        with probe(run_dir) as (state, info):
            if state != "free" or client.get_run(run.info.run_id).info.status != "RUNNING":
                continue  # alive, an older run without a lock, or it changed while we looked
            now = datetime.now(timezone.utc).isoformat(timespec="seconds")
            client.set_tag(run.info.run_id, ENDED_TAG, why)
            client.set_tag(run.info.run_id, ENDED_DETAIL_TAG,
                           f"{describe(info)}; lock {lock_path(run_dir)} not held; found by {found_by} at {now}")
            client.set_terminated(run.info.run_id, status=status)
        print(f"[forscene-bench] run {run.info.run_id} was RUNNING but its process died ({describe(info)}): "
              f"marked {status} (resume it with `forscene-bench run --resume " + run.info.run_id + "`)",
              file=sys.stderr, flush=True)
        reaped.append(run.info.run_id)
    return reaped


# ---- a watchdog: what a command started dies with it, SIGKILL included -------------------------------------
def process_table() -> dict[int, tuple[int, str]]:
    """{pid: (parent pid, start time in clock ticks)} of every process (Linux ``/proc``; empty elsewhere)."""
    table = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return table
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:  # ended while we looked
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state, ppid, ..., starttime (22nd)
        table[int(entry)] = (int(fields[1]), fields[19])
    return table


def descendants(roots, table: dict[int, tuple[int, str]] | None = None) -> dict[int, str]:
    """{pid: start time} of the processes ``roots`` and every process below them."""
    table = process_table() if table is None else table
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    found: dict[int, str] = {}
    todo = [int(r) for r in roots if int(r) in table]
    while todo:
        pid = todo.pop()
        if pid not in found:
            found[pid] = table[pid][1]
            todo += children.get(pid, [])
    return found


def end_processes(noted: dict[int, str], grace_s: float = 2.0) -> list[int]:
    """SIGTERM to every process of ``noted`` ({pid: start time}) still alive with that start time (not a new
    process that reuses the pid), SIGKILL to those left after ``grace_s``; returns the pids signalled."""
    import signal

    def alive() -> list[int]:
        table = process_table()
        return [pid for pid, start in noted.items() if table.get(pid, (0, None))[1] == start]

    signalled = alive()
    for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 0.0)):
        for pid in alive():
            with contextlib.suppress(OSError):
                os.kill(pid, sig)
        end = time.monotonic() + wait
        while wait and alive() and time.monotonic() < end:
            time.sleep(0.05)
    return signalled


def watch(fd: int, roots, interval_s: float = 0.5, grace_s: float = 2.0) -> None:
    """A watchdog's loop (:class:`Watchdog` runs it in its own process): every ``interval_s`` it notes the
    processes ``roots`` and their descendants; once ``fd`` (the read end of a pipe whose write end only the
    watched command holds) reads end-of-file, the command has ended, however it ended, and every noted process
    still alive is ended (:func:`end_processes`). SIGINT, SIGTERM and SIGHUP are ignored (a Ctrl-C or a
    scheduler's SIGTERM to the whole process group must not end the watchdog before the command)."""
    import select
    import signal

    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    noted: dict[int, str] = {}
    while True:
        noted.update(descendants(roots))
        ready, _, _ = select.select([fd], [], [], interval_s)
        if ready and not os.read(fd, 64):
            break
    end_processes(noted, grace_s)


class Watchdog:
    """A process that ends ``roots`` and their descendants when this process ends (a return, an exception, a
    signal or SIGKILL): it holds the read end of a pipe whose write end only this process holds, and reads
    end-of-file when this process closes it (:meth:`close`) or dies. POSIX only; elsewhere it does nothing."""

    def __init__(self, roots, interval_s: float = 0.5, grace_s: float = 2.0):
        import subprocess

        self.proc, self._fd = None, None
        roots = [int(r) for r in roots]
        if not SUPPORTED or not roots:
            return
        read, self._fd = os.pipe()
        code = ("import sys; from benchmark.liveness import watch; "
                "watch(int(sys.argv[1]), [int(p) for p in sys.argv[2].split(',')], float(sys.argv[3]), "
                "float(sys.argv[4]))")
        package_root = str(Path(__file__).resolve().parents[1])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", code, str(read), ",".join(map(str, roots)),
                                          str(interval_s), str(grace_s)], pass_fds=(read,), stdin=subprocess.DEVNULL,
                                         start_new_session=True, env=env)
        finally:
            os.close(read)

    def close(self, timeout_s: float = 10.0) -> None:
        """This process is done with ``roots``: the watchdog ends what is left of them, and is waited for."""
        import subprocess
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self.proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):  # it goes on by itself
                self.proc.wait(timeout=timeout_s)
            self.proc = None
