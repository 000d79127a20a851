"""MLflow on a real PostgreSQL server: a throwaway server per module (``initdb`` + ``pg_ctl`` on a temporary
folder and a free port), four ``forscene-bench run`` processes writing into it at once, and the leaderboard read
from it against the one read from a SQLite store holding the same runs.

The PostgreSQL server binaries are required (``.ci/run`` installs Debian's ``postgresql`` package when
``initdb`` is missing): without them the tests fail and say what to install, they are never skipped."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest

RUNS = 4  # concurrent writers
INSTALL_HINT = ("PostgreSQL server binaries (initdb, pg_ctl) not found on PATH: install them "
                "(Debian/Ubuntu: apt-get install -y postgresql, then add /usr/lib/postgresql/*/bin to PATH; "
                "macOS: brew install postgresql@15); .ci/run does this on a fresh machine")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_server_user(cmd: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: as root, run it as the ``postgres`` user."""
    if os.geteuid() != 0:
        return cmd
    if shutil.which("runuser") is None:
        pytest.fail("running as root and `runuser` is missing: cannot start PostgreSQL as the postgres user")
    return ["runuser", "-u", "postgres", "--", *cmd]


@pytest.fixture(scope="module")
def postgres():
    """A running throwaway PostgreSQL server: yields ``new_database(name) -> SQLAlchemy URI`` (psycopg 3)."""
    initdb, pg_ctl = shutil.which("initdb"), shutil.which("pg_ctl")
    if not (initdb and pg_ctl):
        pytest.fail(INSTALL_HINT)
    import psycopg

    # Not under pytest's tmp folder: its parents are private to the test user, and the server runs as postgres.
    root = Path(tempfile.mkdtemp(prefix="forscene-pg-"))
    data, sock = root / "data", root / "sock"
    data.mkdir()
    sock.mkdir()
    if os.geteuid() == 0:
        import pwd

        pw = pwd.getpwnam("postgres")
        for p in (root, data, sock):
            os.chown(p, pw.pw_uid, pw.pw_gid)
    port = _free_port()
    log = root / "server.log"
    subprocess.run(_as_server_user([initdb, "-D", str(data), "-U", "postgres", "--auth=trust", "--no-sync",
                                    "-E", "UTF8"]), check=True, capture_output=True, text=True)
    start = subprocess.run(_as_server_user([pg_ctl, "-D", str(data), "-l", str(log), "-w", "-t", "60", "-o",
                                            f"-p {port} -k {sock} -c listen_addresses=127.0.0.1 -c fsync=off",
                                            "start"]), capture_output=True, text=True)
    if start.returncode != 0:
        text = log.read_text() if log.exists() else ""
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"pg_ctl start failed: {start.stdout}{start.stderr}{text}")

    def new_database(name: str) -> str:
        with psycopg.connect(f"host=127.0.0.1 port={port} user=postgres dbname=postgres", autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return f"postgresql+psycopg://postgres@127.0.0.1:{port}/{name}"

    try:
        yield new_database
    finally:
        subprocess.run(_as_server_user([pg_ctl, "-D", str(data), "-m", "fast", "-w", "stop"]), capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def _run_child(args: list[str], log: str) -> None:
    """A forked writer: ``forscene-bench ARGS`` in this process (Lightning is already imported), output to ``log``."""
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    from benchmark import cli

    os._exit(cli.main(args))


def concurrent_runs(uri: str, data: Path, workdir: Path) -> tuple[list[tuple[int, str]], float]:
    """``RUNS`` rule runs (most_frequent, seeds 0..RUNS-1) started at once into ``uri``: [(rc, output)], seconds.

    Each writer is a forked process running the CLI (``benchmark.cli.main``): separate processes, separate
    database connections, without each spending its time importing Lightning."""
    import multiprocessing

    import benchmark.train.run  # noqa: F401  (imported before the fork)
    from benchmark import cli  # noqa: F401

    workdir.mkdir(parents=True, exist_ok=True)
    ctx = multiprocessing.get_context("fork")
    logs = [workdir / f"writer{seed}.log" for seed in range(RUNS)]
    procs = [ctx.Process(target=_run_child, args=(["run", "--model", "most_frequent", "--seed", str(seed),
                                                   "--data", str(data), "--tracking-uri", uri,
                                                   "--runs-dir", str(workdir / "runs"), "--no-progress",
                                                   "--no-verify"], str(logs[seed])))
             for seed in range(RUNS)]
    cwd = os.getcwd()
    os.chdir(workdir)  # a database store without a server keeps its artifacts in ./mlruns of the first writer
    t0 = time.perf_counter()
    try:
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=600)
    finally:
        os.chdir(cwd)
    seconds = time.perf_counter() - t0
    return [(p.exitcode, log.read_text()) for p, log in zip(procs, logs)], seconds


def complete_runs(uri: str) -> list:
    """The runs of the forscene-bench experiment in ``uri``, each checked complete (status, params, tags,
    metrics, artifacts)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("forscene-bench")
    assert exp is not None
    runs = client.search_runs([exp.experiment_id])
    for r in runs:
        assert r.info.status == "FINISHED", r.info
        assert r.data.params["model"] == "most_frequent"
        assert {"dataset.checksum", "seed", "forscene.model", "package.version"} <= set(r.data.tags)
        assert {"test/exact", "test/exact_moving"} <= set(r.data.metrics)
        arts = {a.path for a in client.list_artifacts(r.info.run_id, "predictions")}
        assert "predictions/test_predictions.parquet" in arts
    return runs


@pytest.fixture(scope="module")
def pg_runs(postgres, tiny_dataset, tmp_path_factory) -> dict:
    uri = postgres("four_writers")
    work = tmp_path_factory.mktemp("pg")
    results, seconds = concurrent_runs(uri, tiny_dataset, work)
    print(f"\nPostgreSQL: {RUNS} concurrent runs, {sum(rc == 0 for rc, _ in results)} succeeded in {seconds:.1f} s")
    return {"uri": uri, "results": results, "seconds": seconds, "work": work}


def test_postgresql_uris_pass_the_tracking_uri_check(pg_runs, tmp_path):
    """The live throwaway server passes the check (scheme, driver installed, a TCP answer); a dead one is refused
    (tests/test_store_refusals.py)."""
    from benchmark.tracking import check_tracking_uri

    check_tracking_uri(pg_runs["uri"], runs_dir=tmp_path / "runs")  # no UserError


def test_four_concurrent_runs_all_finished_and_complete(pg_runs):
    for rc, out in pg_runs["results"]:
        assert rc == 0, out[-3000:]
    runs = complete_runs(pg_runs["uri"])
    assert sorted(r.data.tags["seed"] for r in runs) == [str(s) for s in range(RUNS)]
    assert len({r.info.run_id for r in runs}) == RUNS


def test_leaderboard_from_postgresql_equals_sqlite(pg_runs, tiny_dataset, tmp_path):
    sqlite_uri = "sqlite:///" + str(tmp_path / "store" / "mlflow.db")
    (tmp_path / "store").mkdir()
    results, seconds = concurrent_runs(sqlite_uri, tiny_dataset, tmp_path / "sqlite")
    print(f"\nSQLite: {RUNS} concurrent runs, {sum(rc == 0 for rc, _ in results)} succeeded in {seconds:.1f} s")
    for rc, out in results:
        assert rc == 0, out[-3000:]
    assert len(complete_runs(sqlite_uri)) == RUNS

    from benchmark import cli

    boards = {}
    for name, uri in (("pg", pg_runs["uri"]), ("sqlite", sqlite_uri)):
        out = tmp_path / f"lb-{name}"
        rc = cli.main(["leaderboard", "--tracking-uri", uri, "--runs-dir", str(tmp_path / "runs"), "--out", str(out),
                       "--no-log"])
        assert rc == 0
        boards[name] = pd.read_csv(out / "leaderboard.csv")
    pg, lite = boards["pg"], boards["sqlite"]
    assert len(pg) == 1 and pg.loc[0, "method"] == "most_frequent" and pg.loc[0, "runs"] == RUNS
    for board, uri in ((pg, pg_runs["uri"]), (lite, sqlite_uri)):  # each lists its own store's runs
        assert set(board.loc[0, "run_ids"].split(",")) == {r.info.run_id for r in complete_runs(uri)}
    same = ["run_ids", "wall_s_mean"]  # the two stores' runs are different runs: their ids and run times differ
    pd.testing.assert_frame_equal(pg.drop(columns=same), lite.drop(columns=same))
