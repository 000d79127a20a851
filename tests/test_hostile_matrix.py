"""The hostile-input matrix (issue 29, item 3): every sub-command x every hostile input that applies to it.

Each cell runs ``forscene-bench COMMAND ...`` in this process (``benchmark.cli.main``: a subprocess would spend
seconds importing Lightning per cell; ``tests/test_hostile.py`` runs the same refusals through real processes)
and asserts: exit code 2, exactly one line on stderr, ``forscene-bench: error:`` and no ``Traceback``, the line
names the offending thing (URI, folder, file), nothing left behind (no new file in the working folder, the
runs folder, the output folder or the dataset) and no MLflow run added to, or left RUNNING / FAILED in, the
module's store (every command that takes a store is pointed at it, except in the store columns).

The table (``TABLE`` below is the same, checked against this docstring by ``test_the_table_is_the_docstring``):

    command              bogus  http  pg   ro-out file-out missing empty edited pickle
    run                  y      y     y    y      y        y       y     y      y
    sweep grid           y      y     y    y      y        y       y     y      y
    sweep held-out       y      y     y    y      y        y       y     y      -
    evaluate             -      -     -    -      -        y       y     y      -
    submit               y      y     y    y      y        y       y     y      -
    leaderboard          y      y     y    y      y        y       -     -      -
    data build           -      -     -    y      y        y       -     -      -
    data info            -      -     -    -      -        y       -     y      -
    data show            -      -     -    y      y        y       -     -      -
    data export-sunrgbd  -      -     -    y      y        y       -     -      -
    simulate             -      -     -    -      -        y       -     -      -
    predict              -      -     -    y      y        y       -     -      y
    models               -      -     -    -      -        -       -     -      -
    depth train          y      y     y    y      y        y       y     y      y

    y: applies and passes; x: applies, fails today (an xfail, strict); -: does not apply (skipped, reason below).

The columns: ``bogus`` a tracking URI of an unknown scheme (``foo://x``); ``http`` / ``pg`` a dead tracking
server (``http://127.0.0.1:<closed port>``) / database server (``postgresql://u:p@127.0.0.1:<closed port>/db``);
``ro-out`` the output folder (``--runs-dir``, ``--out``) a read-only folder (``chattr +i`` as root, where a
mode of 0o555 does not stop writes; skipped where neither works); ``file-out`` the output an existing file (for
a PNG output: a path under a file); ``missing`` the dataset folder (``data build --source sunrgbd``: the
``--root``; ``predict``: a nearest-neighbour run's folder) does not exist; ``empty`` the dataset's test split is
empty (its pushes removed from the table, read with ``--no-verify``); ``edited`` one byte of a shard file
(``scenes/<id>/trajectories.npz``) changed after the build; ``pickle`` a checkpoint whose unpickling runs code
(``--pretrained`` of ``run`` / ``depth train`` / a sweep's ``--set pretrained=``, ``predict --checkpoint``; the
payload would write a marker file). Why a cell does not apply: ``REASONS``. ``run --resume`` with a pickle is
``tests/test_hostile.py::test_resume_never_unpickles_a_checkpoint``.
"""

from __future__ import annotations

import os
import shutil
import socket
import sqlite3
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from conftest import tiny_sets

from benchmark import cli
from benchmark.data.format import load_pushes
from benchmark.data.verify import verify_dataset

CASES = ("bogus", "http", "pg", "ro-out", "file-out", "missing", "empty", "edited", "pickle")
COMMANDS = ("run", "sweep grid", "sweep held-out", "evaluate", "submit", "leaderboard", "data build", "data info",
            "data show", "data export-sunrgbd", "simulate", "predict", "models", "depth train")


def _table_from_doc() -> dict[str, dict[str, str]]:
    lines = __doc__.split("    command ", 1)[1].split("\n\n", 1)[0].splitlines()[1:]
    table = {}
    for line in lines:
        words = line.split()
        table[" ".join(words[:-len(CASES)])] = dict(zip(CASES, words[-len(CASES):]))
    return table


TABLE = _table_from_doc()

STORE_SKIP = "takes no tracking store"
REASONS = {  # (command, case) -> why it does not apply; a command's "*" covers every case not named
    ("evaluate", "*"): "reads a dataset and a predictions file, writes nothing, takes no store or checkpoint",
    ("leaderboard", "empty"): "reads runs and records, not a split: an empty split is no leaderboard input",
    ("leaderboard", "edited"): "--data only selects the runs by the manifest's dataset ID (no file is read)",
    ("leaderboard", "pickle"): "loads no checkpoint",
    ("sweep held-out", "pickle"): "the same runs as sweep grid's column (the held-out runs are grid runs)",
    ("data build", "*"): "builds a dataset: takes no store, dataset or checkpoint",
    ("data info", "*"): "reads a dataset and writes nothing; an empty split is a count of 0 (the report)",
    ("data show", "*"): "draws one push, verifies nothing (data info does), takes no store or checkpoint",
    ("data export-sunrgbd", "*"): "copies scenes: verifies nothing, takes no store or checkpoint",
    ("simulate", "*"): "prints JSON: re-simulates a stored push from its scene.json and shows the stored label "
                       "beside the new one (an edit shows as agrees=false); no store, output or checkpoint",
    ("predict", "*"): "reads a checkpoint and an image, no dataset; its --tracking-uri is read only for a "
                      "depth=predicted model (a trained checkpoint: no training here)",
    ("models", "*"): "prints the registered models: reads no file",
    ("submit", "pickle"): "loads no checkpoint",
}
XFAIL: dict = {  # (command, case) -> the bug, where a cell fails today (none now)
}


def _reason(command: str, case: str) -> str:
    if case in ("bogus", "http", "pg") and (command, case) not in REASONS and (command, "*") in REASONS:
        return STORE_SKIP + ": " + REASONS[(command, "*")]
    return REASONS.get((command, case)) or REASONS.get((command, "*"), "")


def test_the_table_is_the_docstring():
    assert list(TABLE) == list(COMMANDS)
    for command, row in TABLE.items():
        for case, cell in row.items():
            assert cell in "yx-", (command, case, cell)
            assert (cell == "x") == ((command, case) in XFAIL), (command, case)
            if cell == "-":
                assert _reason(command, case), (command, case)
            else:
                assert (command, case) not in REASONS, (command, case)


# ---- the worlds the cells run in ----------------------------------------------------------------------------
def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens there once the block ends


def _copy(tiny_dataset, folder: Path) -> Path:
    shutil.copytree(tiny_dataset, folder, ignore=shutil.ignore_patterns("cache", ".verified.json"))
    return folder


@pytest.fixture(scope="module")
def datasets(tiny_dataset, tmp_path_factory) -> dict[str, Path]:
    """The intact tiny dataset (a copy), one with an empty test split, one with one byte of a shard file edited."""
    root = tmp_path_factory.mktemp("matrix-data")
    intact = _copy(tiny_dataset, root / "intact")
    verify_dataset(intact)  # its .verified.json exists before any cell (a cell that verifies rewrites it)
    empty = _copy(tiny_dataset, root / "empty-test")
    table = load_pushes(empty)
    table[table["split"] != "test"].to_parquet(empty / "pushes.parquet", index=False)
    edited = _copy(tiny_dataset, root / "edited")
    victim = min((edited / "scenes").glob("*/trajectories.npz"))
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01
    victim.write_bytes(bytes(data))
    return {"intact": intact, "empty": empty, "edited": edited, "victim": victim, "missing": root / "no-such-dataset"}


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> tuple[str, Path]:
    """A SQLite MLflow store every cell points its command at (outside the cell's folders): (URI, database)."""
    from benchmark.tracking import Tracker

    folder = tmp_path_factory.mktemp("matrix-store")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    Tracker(uri)  # created and migrated once, not per cell
    return uri, folder / "mlflow.db"


class _Payload:
    """Unpickling this writes a marker file: proof that a checkpoint's code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def evil(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(a state dict with a payload, a checkpoint with a payload, the marker the payload would write)."""
    import torch

    folder = tmp_path_factory.mktemp("evil")
    marker = folder / "payload-ran"
    torch.save({"conv1.weight": torch.zeros(1), "evil": _Payload(marker)}, folder / "weights.pth")
    torch.save({"state_dict": {}, "pytorch-lightning_version": "2.0.0", "evil": _Payload(marker)},
               folder / "model.ckpt")
    return folder / "weights.pth", folder / "model.ckpt", marker


def _read_only(folder: Path) -> None:
    """Make ``folder`` unwritable even for root (``chattr +i``), or by its mode; skip where neither holds."""
    folder.mkdir()
    if os.geteuid() == 0:
        done = shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], check=False,
                                                        capture_output=True).returncode == 0
        if not done:
            pytest.skip("root, and no chattr +i here: a read-only folder cannot be made")
    else:
        folder.chmod(0o555)
    try:
        (folder / ".probe").write_text("x")
    except OSError:
        return
    (folder / ".probe").unlink()
    _writable(folder)
    pytest.skip(f"{folder} stays writable here")


def _writable(folder: Path) -> None:
    if os.geteuid() == 0 and shutil.which("chattr"):
        subprocess.run(["chattr", "-i", str(folder)], check=False, capture_output=True)
    folder.chmod(0o755)


def _tree(*folders: Path) -> set[str]:
    return {str(p) for f in folders if f.exists() for p in Path(f).rglob("*")}


def _runs_by_status(db: Path) -> dict[str, int]:
    with sqlite3.connect(db) as con:
        return dict(con.execute("select status, count(*) from runs group by status").fetchall())


SETS = [word for s in tiny_sets() for word in ("--set", s)]


def _cell(command: str, case: str, w: dict) -> tuple[list[str], list[str]]:
    """(the command line of the cell, what its error line must name)."""
    d, work, uri = w["datasets"], w["work"], w["uri"]
    data = {"missing": d["missing"], "empty": d["empty"], "edited": d["edited"]}.get(case, d["intact"])
    runs = work / "runs"
    names: list[str] = []
    stores = {"bogus": ("foo://x", ["tracking URI", "'foo'"]),
              "http": (f"http://127.0.0.1:{w['port']}", ["tracking URI", f"127.0.0.1:{w['port']}"]),
              "pg": (f"postgresql://u:p@127.0.0.1:{w['port']}/db", ["tracking URI", f"127.0.0.1:{w['port']}"])}
    if case in stores:
        uri, names = stores[case]
    if case == "ro-out":
        runs = w["ro"] / "runs"
        names = ["not writable", str(w["ro"])]
    elif case == "file-out":
        runs = w["file"]
        names = [str(w["file"]), "not a folder"]
    elif case == "missing":
        names = [str(d["missing"])]
    elif case == "empty":
        names = ["the test split has no pushes", str(d["empty"])]
    elif case == "edited":
        names = [str(d["victim"].relative_to(d["edited"]))]
    elif case == "pickle":
        names = [str(w["weights"])]
    no_verify = ["--no-verify"] if case == "empty" else []
    store = ["--tracking-uri", uri, "--runs-dir", str(runs)]
    if command == "run":
        model = ["--model", "alexnet", "--pretrained", str(w["weights"]), *SETS] if case == "pickle" else \
            ["--model", "force_direction"]
        return ["run", *model, "--data", str(data), *store, "--quiet", "--max-steps", "2", *no_verify], names
    if command in ("sweep grid", "sweep held-out"):
        if command == "sweep grid":
            kind = ["grid", "--models", "alexnet" if case == "pickle" else "force_direction"]
        else:
            kind = ["held-out", "--model", "force_direction", "--categories", w["category"]]
        sets = [*SETS, "--set", f"pretrained={w['weights']}"] if case == "pickle" else []
        return ["sweep", *kind, "--seeds", "0", "--data", str(data), *store, "--quiet", *sets], names
    if command == "evaluate":
        return ["evaluate", "--data", str(data), "--predictions", str(w["preds"]), *no_verify], names
    if command == "submit":
        return ["submit", "--data", str(data), "--predictions", str(w["preds"]), "--name", "mine", *store,
                *no_verify], names
    if command == "leaderboard":
        out = {"ro-out": w["ro"] / "lb", "file-out": w["file"]}.get(case, work / "lb")
        if case in ("ro-out", "file-out"):
            names = ["--out", *names]
        selection = ["--data", str(data)] if case == "missing" else []
        return ["leaderboard", "--tracking-uri", uri, "--runs-dir", str(work / "runs"), "--out", str(out),
                *selection], names
    if command == "data build":
        out = {"ro-out": w["ro"] / "ds", "file-out": w["file"]}.get(case, work / "ds")
        source = ["--source", "sunrgbd", "--root", str(d["missing"])] if case == "missing" else ["--scenes", "3"]
        return ["data", "build", *source, "--workers", "1", "--quiet", "--out", str(out)], ["--out", *names] \
            if case != "missing" else names
    if command == "data info":
        return ["data", "info", str(data)], names
    if command in ("data show", "predict"):
        png = {"ro-out": w["ro"] / "x.png", "file-out": w["file"] / "x.png"}.get(case, work / "x.png")
        if case == "file-out":
            names = [str(w["file"]), "not a folder"]
        if command == "data show":
            return ["data", "show", str(data), "--sample", "0", "--out", str(png)], ["--out", *names] \
                if case != "missing" else names
        checkpoint = {"pickle": w["checkpoint"], "missing": d["missing"] / "model"}.get(case, work / "never-read.ckpt")
        names = [str(w["checkpoint"])] if case == "pickle" else names
        return ["predict", "--checkpoint", str(checkpoint), "--image", str(w["image"]), "--box", "10,10,30,30",
                "--point", "15,15", "--azimuth", "0", "--level", "1", "--out", str(png)], names
    if command == "data export-sunrgbd":
        out = {"ro-out": w["ro"] / "sun", "file-out": w["file"]}.get(case, work / "sun")
        return ["data", "export-sunrgbd", str(data), "--out", str(out)], names
    if command == "simulate":
        return ["simulate", "--data", str(data), "--push", w["push"]], names
    if command == "depth train":
        pretrained = ["--pretrained", str(w["weights"])] if case == "pickle" else []
        names = [str(d["empty"]), "no test images"] if case == "empty" else names
        return ["depth", "train", "--data", str(data), *store, "--quiet", "--max-steps", "2", "--set",
                "batch_size=4", *pretrained, *no_verify], names
    raise AssertionError(command)


def _params():
    for command in COMMANDS:
        for case in CASES:
            cell = TABLE[command][case]
            marks = [pytest.mark.xfail(strict=True, reason=XFAIL[(command, case)])] if cell == "x" else []
            yield pytest.param(command, case, marks=marks, id=f"{command.replace(' ', '-')}-{case}")


def _check_cell(command, case, datasets, store, evil, tmp_path, call) -> None:
    """Run one cell with ``call(args, cwd) -> (exit code, stderr)`` and assert the refusal and that nothing is
    left behind."""
    work = tmp_path / "work"
    work.mkdir()
    table = load_pushes(datasets["intact"])
    test = table[table["split"] == "test"]
    preds = tmp_path / "preds.csv"
    pd.DataFrame({"push_id": test["push_id"], **{f"pred_{t}": 17 for t in range(6)}}).to_csv(preds, index=False)
    image = tmp_path / "query.png"
    shutil.copy(datasets["intact"] / table["rgb_path"].iloc[0], image)
    (tmp_path / "a-file").write_text("x")
    w = {"datasets": datasets, "work": work, "uri": store[0], "port": _closed_port(), "ro": tmp_path / "ro",
         "file": tmp_path / "a-file", "weights": evil[0], "checkpoint": evil[1], "preds": preds, "image": image,
         "category": str(table["category"].iloc[0]), "push": str(table["push_id"].iloc[0])}
    if case == "ro-out":
        _read_only(w["ro"])
    args, names = _cell(command, case, w)
    watched = [tmp_path, *(datasets[k] for k in ("intact", "empty", "edited"))]
    before, runs_before = _tree(*watched), _runs_by_status(store[1])
    try:
        rc, err = call(args, work)
    finally:
        if case == "ro-out":
            _writable(w["ro"])
    assert rc == 2, (rc, err[-3000:])
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("forscene-bench: error:"), err
    for name in names:
        assert name in lines[0], (name, lines[0])
    assert ":p@" not in err  # a database password is never printed
    assert not evil[2].exists(), "the checkpoint's payload ran"
    assert _tree(*watched) == before  # nothing created (or removed) in the cell's folders or the datasets
    assert _runs_by_status(store[1]) == runs_before  # no run added, none RUNNING or FAILED


@pytest.mark.parametrize("command, case", list(_params()))
def test_hostile_cell(command, case, datasets, store, evil, tmp_path, monkeypatch, capsys):
    if TABLE[command][case] == "-":
        pytest.skip(_reason(command, case))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)

    def in_process(args, cwd):
        monkeypatch.chdir(cwd)  # relative defaults (runs/, data/) would land there
        capsys.readouterr()
        rc = cli.main(args)
        return rc, capsys.readouterr().err

    _check_cell(command, case, datasets, store, evil, tmp_path, in_process)


CLI = str(Path(sys.executable).with_name("forscene-bench"))


@pytest.mark.parametrize("command, case", [("sweep grid", "edited"), ("depth train", "pickle")])
def test_a_cell_through_a_real_process(command, case, datasets, store, evil, tmp_path):
    """Two cells through a real ``forscene-bench`` process: its whole stderr (warnings, logging, a library's
    print) is one line too."""
    def subprocess_call(args, cwd):
        environ = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
        proc = subprocess.run([CLI, *args], check=False, cwd=cwd, env=environ, capture_output=True, text=True, timeout=300)
        return proc.returncode, proc.stderr

    _check_cell(command, case, datasets, store, evil, tmp_path, subprocess_call)
