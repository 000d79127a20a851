"""Hostile but fair input and faults (issue 12), each through the command line in a subprocess: the exit code,
one line naming the file / field / value, no traceback, and nothing created outside the output or lost.

A case runs in-process (``benchmark.cli.main``) only where a subprocess would be slow (a training run) or
where the fault is injected in-process (a read-only folder when the tests run as root)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import refused

FIGURE2 = Path(__file__).parent / "scenes" / "figure2.json"
CLI = str(Path(sys.executable).with_name("forscene-bench"))


def cli(*args, cwd=None, env=None, timeout=300) -> subprocess.CompletedProcess:
    """``forscene-bench ARGS`` in a subprocess (no MLflow URI from the environment)."""
    environ = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    environ.update(env or {})
    return subprocess.run([CLI, *map(str, args)], cwd=cwd, env=environ, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def in_process(monkeypatch, capsys):
    """``in_process(*args, cwd=...)``: ``benchmark.cli.main(args)`` in this process (where a subprocess would spend
    seconds importing torch), as a CompletedProcess; an exception escaping main fails the test."""
    from benchmark.cli import main

    def call(*args, cwd=None) -> subprocess.CompletedProcess:
        monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capsys.readouterr()
        rc = main([str(a) for a in args])
        out = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, out.out, out.err)

    return call




def tree(folder: Path) -> set[str]:
    """Every path under ``folder`` (relative), to show that nothing was created or removed."""
    return {str(p.relative_to(folder)) for p in Path(folder).rglob("*")}


# ---- export-sunrgbd writes only inside --out ---------------------------------------------------------------
@pytest.fixture
def dataset_copy(tiny_dataset, tmp_path) -> Path:
    """A writable copy of the tiny dataset (its scene JSONs are edited by the tests)."""
    copy = tmp_path / "work" / "dataset"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    return copy


def _first_scene_json(dataset: Path) -> Path:
    return sorted((dataset / "scenes").glob("*/scene.json"))[0]


@pytest.mark.parametrize("field, value", [
    ("source", "../../escaped"),
    ("source", "/tmp/forscene-hostile-absolute"),
    ("source", "a/../../b"),
    ("source", "..\\..\\escaped"),
    ("scene_id", ".."),
    ("scene_id", "."),
])
def test_export_refuses_a_scene_name_that_is_a_path(dataset_copy, tmp_path, field, value):
    path = _first_scene_json(dataset_copy)
    scene = json.loads(path.read_text())
    scene[field] = value
    path.write_text(json.dumps(scene))
    work = tmp_path / "work"
    before = tree(tmp_path)
    proc = cli("data", "export-sunrgbd", dataset_copy, "--out", work / "out" / "root", cwd=work)
    refused(proc, field, repr(value))
    assert tree(tmp_path) == before  # no --out folder, nothing beside it or above it
    assert not Path("/tmp/forscene-hostile-absolute").exists()


def test_export_refuses_a_symlink_that_leaves_out(dataset_copy, tmp_path):
    out, outside = tmp_path / "out", tmp_path / "outside"
    out.mkdir()
    outside.mkdir()
    (out / "procedural").symlink_to(outside, target_is_directory=True)  # out/procedural -> outside
    proc = cli("data", "export-sunrgbd", dataset_copy, "--out", out)
    refused(proc, "outside")
    assert list(outside.iterdir()) == []


def test_export_replaces_an_existing_scene_only_with_overwrite(dataset_copy, tmp_path):
    out = tmp_path / "out"
    first = json.loads(_first_scene_json(dataset_copy).read_text())["scene_id"]
    existing = out / "procedural" / first
    existing.mkdir(parents=True)
    (existing / "mine.txt").write_text("keep me")
    before = tree(out)
    proc = cli("data", "export-sunrgbd", dataset_copy, "--out", out)
    refused(proc, str(existing), "--overwrite")
    assert tree(out) == before  # the user's folder is intact and no other scene was written first
    assert (existing / "mine.txt").read_text() == "keep me"

    proc = cli("data", "export-sunrgbd", dataset_copy, "--out", out, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert not (existing / "mine.txt").exists()
    assert (existing / "image" / f"{first}.jpg").is_file()
    assert len(list((out / "procedural").iterdir())) == 5  # the tiny dataset's five scenes


def test_export_out_is_a_file(tmp_path):
    out = tmp_path / "a-file"
    out.write_text("not a folder")
    proc = cli("data", "export-sunrgbd", "1", "--out", out)
    refused(proc, "--out", str(out), "not a folder")
    assert out.read_text() == "not a folder"


# ---- physics results are checked -------------------------------------------------------------------------
# figure2.json's object 4 is a 0.4 m cube centred at (-0.2, 1.2, 0.2): its -x face is at x = -0.4.
ON_FACE = "--point=-0.4,1.2,0.2"


def _simulate(scene: Path, *extra, point=ON_FACE, force="--force=0.5,0,0"):
    return cli("simulate", "--scene", scene, "--object", "4", point, force, *extra)


@pytest.mark.parametrize("force, names", [
    ("--force=0,1e300,0", ["impulse", "1e+300", "100 N s"]),  # |J| over sim.physics.MAX_IMPULSE (100 N s)
    ("--force=101,0,0", ["impulse", "101 N s"]),
    ("--force=60,60,60", ["impulse", "103.9 N s"]),  # sqrt(3) * 60
])
def test_simulate_refuses_an_impulse_beyond_the_bound(force, names):
    refused(_simulate(FIGURE2, force=force), "object 4", *names)


def test_simulate_accepts_the_largest_impulse_and_prints_valid_json():
    proc = _simulate(FIGURE2, force="--force=100,0,0")  # exactly the bound: allowed
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert result["velocities"][0][0] > 10.0  # 100 N s on 1 kg: it flies off to +x


@pytest.mark.parametrize("point, distance", [
    ("--point=-0.5,1.2,0.2", "0.1 m"),  # 10 cm left of the -x face
    ("--point=5,5,5", "7.69 m"),  # sqrt(5^2 + 3.6^2 + 4.6^2) from the nearest corner (0, 1.4, 0.4)
])
def test_simulate_refuses_an_impact_point_off_the_box(point, distance):
    refused(_simulate(FIGURE2, point=point), "impact point", distance, "0.05 m")


def test_simulate_accepts_a_point_within_the_tolerance():
    proc = _simulate(FIGURE2, point="--point=-0.44,1.2,0.2")  # 4 cm off the face, under the 5 cm tolerance
    assert proc.returncode == 0, proc.stderr
    json.loads(proc.stdout)


def test_simulate_refuses_a_box_at_1e308(tmp_path):
    scene = json.loads(FIGURE2.read_text())
    scene["objects"][3]["center"] = [1e308, 1.2, 0.2]
    path = tmp_path / "far.json"
    path.write_text(json.dumps(scene))
    proc = _simulate(path, point="--point=1e308,1.2,0.2")
    refused(proc, "object 4", "center", "1e+308")
    assert proc.stdout == ""  # no half-printed JSON


def test_simulate_refuses_a_non_finite_state(tmp_path):
    scene = json.loads(FIGURE2.read_text())
    scene["objects"][3]["half_extents"] = [1e-200] * 3  # valid (> 0) but its inertia underflows to 0
    path = tmp_path / "degenerate.json"
    path.write_text(json.dumps(scene))
    proc = _simulate(path, point="--point=-0.19,1.2,0.21")  # off-centre: the spin is J x r / 0
    refused(proc, "object 4", "not finite", "tick 1")
    assert proc.stdout == ""


# ---- validation before side effects ------------------------------------------------------------------------
AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0  # root writes into read-only folders: chmod tests skip


@pytest.fixture
def run_place(dataset_copy, tmp_path):
    """(dataset, working folder, run args with a runs folder and SQLite store inside it)."""
    work = tmp_path / "cwd"
    work.mkdir()
    args = ["run", "--model", "resnet_depth", "--data", dataset_copy, "--no-progress", "--max-steps", "2",
            "--runs-dir", work / "runs", "--tracking-uri", f"sqlite:///{work / 'store' / 'mlflow.db'}"]
    return dataset_copy, work, args


def _untouched(dataset: Path, work: Path, dataset_before: set[str]) -> None:
    assert list(work.iterdir()) == []  # no runs folder, no store, no default dataset
    assert tree(dataset) == dataset_before  # no input cache


@pytest.mark.parametrize("setting, names", [
    ("input_size=8", ["input_size", "8", "too small", "resnet_depth"]),
    ("input_size=62", ["input_size", "62"]),
    ("precision=bogus", ["precision", "'bogus'"]),
    ("num_workers=-1", ["num_workers", "-1"]),
    ("momentum=-5", ["momentum", "-5"]),
    ("model_kwargs.bogus=1", ["model_kwargs", "bogus"]),
])
def test_run_refuses_a_bad_config_before_anything_exists(run_place, in_process, setting, names):
    dataset, work, args = run_place
    before = tree(dataset)
    call = cli if setting == "input_size=8" else in_process  # one through a real process, the rest in this one
    refused(call(*args, "--set", setting, cwd=work), *names)
    _untouched(dataset, work, before)


def test_alexnet_refuses_62_px_and_accepts_63(run_place):
    from benchmark.errors import ConfigError
    from benchmark.train.config import resolve_config

    with pytest.raises(ConfigError, match="input_size 62"):
        resolve_config("alexnet", sets=["input_size=62"])
    assert resolve_config("alexnet", sets=["input_size=63"]).size == (63, 63)  # the smallest AlexNet input


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="this machine has a GPU")
def test_run_refuses_gpu_without_one(run_place, in_process):
    dataset, work, args = run_place
    before = tree(dataset)
    refused(in_process(*args, "--set", "accelerator=gpu", cwd=work), "accelerator", "gpu", "no such device")
    _untouched(dataset, work, before)


def _closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when the block ends: nothing listens there


@pytest.mark.parametrize("uri, names", [
    ("bogus://somewhere/x", ["tracking URI", "'bogus'", "unknown scheme"]),
    ("dead-server", ["tracking URI", "127.0.0.1:{port}", "no tracking server"]),
    ("sqlite:///{work}/a-file/mlflow.db", ["tracking URI", "a-file", "not a folder"]),
])
def test_run_refuses_a_bad_tracking_uri(run_place, in_process, uri, names):
    dataset, work, args = run_place
    port = _closed_port()
    uri = f"http://127.0.0.1:{port}" if uri == "dead-server" else uri.format(work=work)
    if "a-file" in uri:
        (work / "a-file").write_text("x")
    args = [a for a in args if not str(a).startswith("sqlite:///")]
    args[args.index("--tracking-uri") + 1:args.index("--tracking-uri") + 1] = [uri]
    before, work_before = tree(dataset), tree(work)
    call = cli if uri.startswith("http") else in_process
    refused(call(*args, cwd=work), *[n.format(port=port) for n in names])
    assert tree(work) == work_before and tree(dataset) == before


def test_run_refuses_a_runs_dir_that_is_a_file(run_place, in_process):
    dataset, work, args = run_place
    (work / "runs").write_text("a file")
    refused(in_process(*args, cwd=work), "--runs-dir", "not a folder")
    assert sorted(tree(work)) == ["runs"]


@pytest.mark.skipif(AS_ROOT, reason="root writes into read-only folders")
def test_run_refuses_a_read_only_runs_dir(run_place):
    dataset, work, args = run_place
    (work / "runs").mkdir()
    (work / "runs").chmod(0o555)
    try:
        refused(cli(*args, cwd=work), "--runs-dir", "not writable")
    finally:
        (work / "runs").chmod(0o755)
    assert sorted(tree(work)) == ["runs"]


def test_run_refuses_a_push_table_missing_a_column(run_place, in_process):
    import pandas as pd

    dataset, work, args = run_place
    table = pd.read_parquet(dataset / "pushes.parquet")
    table.drop(columns=["azimuth_deg"]).to_parquet(dataset / "pushes.parquet", index=False)
    before = tree(dataset)
    refused(in_process(*args, "--no-verify", cwd=work), "pushes.parquet", "azimuth_deg")  # unverified: the schema check
    refused(in_process(*args, cwd=work), "pushes.parquet")  # verified: the checksum names the edited table
    _untouched(dataset, work, before)


@pytest.mark.parametrize("extra, names", [
    (["--workers", "0"], ["--workers", "0"]),
    (["--workers", "-4"], ["--workers", "-4"]),
    (["--out", "{work}/a-file"], ["--out", "a-file", "not a folder"]),
    (["--out", "{work}/a-file/sub"], ["--out", "a-file", "not a folder"]),
])
def test_data_build_refuses_bad_options_before_building(tmp_path, extra, names):
    work = tmp_path / "cwd"
    work.mkdir()
    (work / "a-file").write_text("x")
    extra = [e.format(work=work) for e in extra]
    if "--out" not in extra:
        extra += ["--out", str(work / "new")]
    refused(cli("data", "build", "--scenes", "1", "--quiet", *extra, cwd=work), *names)
    assert sorted(tree(work)) == ["a-file"] and (work / "a-file").read_text() == "x"


@pytest.mark.skipif(AS_ROOT, reason="root writes into read-only folders")
def test_data_build_refuses_a_read_only_out(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        refused(cli("data", "build", "--scenes", "1", "--quiet", "--out", ro / "data"), "--out", "not writable")
    finally:
        ro.chmod(0o755)
    assert list(ro.iterdir()) == []


def test_scene_json_whose_layout_is_a_list(tmp_path):
    scene = json.loads(FIGURE2.read_text())
    scene["layout"] = [scene["layout"]]
    path = tmp_path / "list-layout.json"
    path.write_text(json.dumps(scene))
    refused(_simulate(path), str(path), "'layout'", "list")


def _query_image(tmp_path) -> Path:
    import numpy as np

    from benchmark.files.images import encode_png

    path = tmp_path / "query.png"
    path.write_bytes(encode_png(np.zeros((48, 64, 3), np.uint8)))  # 64 wide, 48 high
    return path


@pytest.mark.parametrize("box, azimuth, out, names", [
    ("100,10,120,30", "0", "o.png", ["--box", "100,10,120,30", "outside the 64x48 image"]),
    ("-30,-30,-10,-10", "0", "o.png", ["--box", "outside the 64x48 image"]),
    ("10,10,30,30", "nan", "o.png", ["--azimuth", "nan"]),
    ("10,10,30,30", "inf", "o.png", ["--azimuth", "inf"]),
    ("10,10,30,30", "0", "x.txt", ["--out", "x.txt", "PNG"]),
])
def test_predict_refuses_a_bad_query_before_loading_the_model(tmp_path, in_process, box, azimuth, out, names):
    image = _query_image(tmp_path)
    work = tmp_path / "cwd"
    work.mkdir()
    call = cli if box.startswith("100") else in_process
    proc = call("predict", "--checkpoint", tmp_path / "never-read.ckpt", "--image", image, f"--box={box}",
               "--point", "15,15", f"--azimuth={azimuth}", "--level", "1", "--out", out, cwd=work)
    refused(proc, *names)
    assert list(work.iterdir()) == []


# ---- corrupt input cache, killed builds, a truncated checkpoint ---------------------------------------------
@pytest.fixture
def built_cache(dataset_copy):
    from benchmark.inputs.cache import InputCache

    cache = InputCache(dataset_copy, (32, 32)).ensure()
    expected = np.array(cache.rgb)  # the decoded, resized images of the intact build
    return dataset_copy, cache.path, expected





@pytest.mark.parametrize("victim, damage", [
    ("rgb.npy", b""),  # zero bytes
    ("rgb.npy", "truncate"),  # the first half of the file
    ("depth.npy", b"garbage, not an array" * 10),
    ("index.json", b"{not json"),
    ("index.json", b"[1, 2, 3]"),  # JSON, but not an index
])
def test_corrupt_cache_is_rebuilt(built_cache, capfd, victim, damage):
    from benchmark.inputs.cache import InputCache

    dataset, path, expected = built_cache
    data = (path / victim).read_bytes()
    (path / victim).write_bytes(data[: len(data) // 2] if damage == "truncate" else damage)
    cache = InputCache(dataset, (32, 32)).ensure()
    np.testing.assert_array_equal(cache.rgb, expected)  # rebuilt, the same pixels
    assert cache.depth.shape == expected.shape[:3]
    assert sorted(p.name for p in path.parent.iterdir()) == ["32x32"]  # no temporary or old folder left
    if victim.endswith(".npy"):
        assert f"{path / victim}: corrupt input cache" in capfd.readouterr().err  # it says what it rebuilt


def test_corrupt_cache_opened_without_ensure_says_to_delete_it(built_cache):
    from benchmark.errors import DatasetError
    from benchmark.inputs.cache import InputCache

    dataset, path, _ = built_cache
    (path / "rgb.npy").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"rgb\.npy: corrupt input cache .*delete the folder"):
        InputCache(dataset, (32, 32)).open()


@pytest.mark.parametrize("image", ["rgb_path", "depth_path"])
@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_a_damaged_source_image_is_not_served_from_the_cache(built_cache, image, damage):
    import pandas as pd

    from benchmark.errors import DatasetError
    from benchmark.inputs.cache import InputCache

    dataset, path, _ = built_cache
    rel = pd.read_parquet(dataset / "pushes.parquet")[image].iloc[0]
    data = (dataset / rel).read_bytes()
    (dataset / rel).write_bytes(b"" if damage == "empty" else data[: len(data) // 3])
    with pytest.raises(DatasetError, match=rel.replace("/", ".")):  # the stale cache is rebuilt, the image fails
        InputCache(dataset, (32, 32)).ensure()
    assert (path / "index.json").is_file()  # the old cache stays until a whole new one replaces it


def test_killed_cache_builds_leave_nothing_behind(built_cache):
    from benchmark.inputs.cache import InputCache

    dataset, path, _ = built_cache
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)  # a process that has exited: its temporaries are stale
    stale = path.parent / f".64x64.tmp-{pid}-deadbeef"
    stale.mkdir()
    (stale / "rgb.npy").write_bytes(b"\0" * 1000)
    mine = path.parent / f".16x16.tmp-{os.getpid()}-cafe0000"  # a live process's build: kept
    mine.mkdir()
    InputCache(dataset, (32, 32)).ensure()
    assert not stale.exists()
    assert mine.exists()


def _killed_run(tmp_path, last_ckpt: bytes) -> tuple[str, str, Path]:
    """A KILLED MLflow run whose folder holds ``last_ckpt`` and a config: (tracking URI, run id, checkpoint)."""
    from benchmark.tracking import Tracker

    uri = f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}"
    (tmp_path / "store").mkdir()
    tracker = Tracker(uri)
    run_dir = tmp_path / "runs" / "killed"
    run_id = tracker.start(run_name="killed", tags={"forscene.run_dir": str(run_dir)})
    tracker.end("KILLED")
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "config.yaml").write_text("model: resnet_depth\n")
    (run_dir / "checkpoints" / "last.ckpt").write_bytes(last_ckpt)
    return uri, run_id, run_dir / "checkpoints" / "last.ckpt"


@pytest.mark.parametrize("damage", ["truncated", "empty", "flipped"])
def test_resume_from_a_damaged_checkpoint_is_one_line(dataset_copy, tmp_path, in_process, damage):
    import io

    import torch

    buffer = io.BytesIO()
    torch.save({"state_dict": {"w": torch.arange(4096, dtype=torch.float32)}}, buffer)
    data = bytearray(buffer.getvalue())
    if damage == "flipped":
        i = data.index(bytes(torch.arange(4096, dtype=torch.float32).numpy()[100:104].tobytes()))
        data[i] ^= 0xFF  # one byte of the tensor: the member's CRC fails
    data = b"" if damage == "empty" else bytes(data[: len(data) // 2] if damage == "truncated" else data)
    uri, run_id, ckpt = _killed_run(tmp_path, data)
    call = cli if damage == "truncated" else in_process  # a `run` process spends ~10 s importing Lightning
    proc = call("run", "--data", dataset_copy, "--tracking-uri", uri, "--runs-dir", tmp_path / "runs",
               "--resume", run_id, "--no-progress")
    refused(proc, str(ckpt), "truncated or corrupt")
    from benchmark.tracking import Tracker

    assert Tracker(uri).get_run(run_id).info.status == "KILLED"  # not reopened


class _Payload:
    """Unpickling this writes a marker file: proof that a checkpoint's code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.parametrize("kind", ["crafted", "plain"])
def test_resume_never_unpickles_a_checkpoint(dataset_copy, tmp_path, in_process, monkeypatch, kind):
    """A last.ckpt that carries code is refused before any of it runs, even where the environment asks torch to
    unpickle (TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1); one saved by plain torch.save({}) is named, not a KeyError."""
    import io

    import torch

    marker = tmp_path / "payload-ran"
    buffer = io.BytesIO()
    torch.save({"state_dict": {}, "evil": _Payload(marker)} if kind == "crafted" else {}, buffer)
    uri, run_id, ckpt = _killed_run(tmp_path, buffer.getvalue())
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    proc = in_process("run", "--data", dataset_copy, "--tracking-uri", uri, "--runs-dir", tmp_path / "runs",
                      "--resume", run_id, "--no-progress")
    refused(proc, str(ckpt), "weights-only checkpoint" if kind == "crafted" else "not a checkpoint of")
    assert not marker.exists()
    from benchmark.tracking import Tracker

    assert Tracker(uri).get_run(run_id).info.status == "KILLED"  # not reopened, not turned FAILED


# ---- signals ---------------------------------------------------------------------------------------------
def _start(args, cwd) -> tuple[subprocess.Popen, list[str]]:
    """``forscene-bench ARGS`` started in the background; its stderr lines collect in the returned list."""
    import threading

    environ = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    proc = subprocess.Popen([CLI, *map(str, args)], cwd=cwd, env=environ, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
    return proc, lines


def _wait_for(lines: list[str], text: str, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    import time

    end = time.monotonic() + timeout
    while not any(text in line for line in list(lines)):
        assert proc.poll() is None, f"exited {proc.returncode} before {text!r}: {''.join(lines)[-3000:]}"
        assert time.monotonic() < end, f"no {text!r} in {timeout} s: {''.join(lines)[-3000:]}"
        time.sleep(0.05)


def _long_run(dataset, tmp_path) -> tuple[str, list[str]]:
    """(tracking URI, CLI args) of a tiny run that would take 100,000 steps, without periodic checkpoints."""
    from conftest import tiny_sets

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    sets = tiny_sets(checkpoint_every_n_steps=100000, val_every_n_epochs=1000)
    return uri, ["run", "--data", dataset, "--tracking-uri", uri, "--runs-dir", tmp_path / "runs", "--max-steps",
                 "100000", "--no-progress", "--no-verify", *sum((["--set", s] for s in sets), [])]


def _stopped_as_killed(tmp_path, uri: str, text: str, signum: int) -> None:
    """The run's last.ckpt was written by the signal, the MLflow run is KILLED, the message names the signal."""
    import signal

    import torch

    from benchmark.tracking import Tracker

    assert "Traceback" not in text
    assert f"forscene-bench: stopped by {signal.Signals(signum).name}" in text
    (run_dir,) = (tmp_path / "runs").iterdir()
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["global_step"] >= 1  # written by the signal: the periodic checkpoint never came
    assert f"saved {run_dir / 'checkpoints' / 'last.ckpt'} at step {ckpt['global_step']}" in text
    assert Tracker(uri).get_run(run_dir.name).info.status == "KILLED"


def test_sigterm_stops_a_run_with_exit_143(dataset_copy, tmp_path):
    import time

    uri, args = _long_run(dataset_copy, tmp_path)
    proc, lines = _start(args, tmp_path)
    _wait_for(lines, "training resnet_depth", proc)
    time.sleep(2.0)  # some steps
    proc.terminate()
    try:
        rc = proc.wait(timeout=120)
    finally:
        proc.kill()
    text = "".join(lines)
    assert rc == 143, text[-3000:]
    _stopped_as_killed(tmp_path, uri, text, 15)


def test_sigint_stops_a_run_with_exit_130(dataset_copy, tmp_path, in_process):
    """In this process (a second `run` process would spend ~10 s importing Lightning): a real SIGINT to itself,
    sent once the training loop is running."""
    import signal
    import threading
    import time

    import benchmark.signals

    uri, args = _long_run(dataset_copy, tmp_path)

    def interrupt():
        end = time.monotonic() + 240
        while not benchmark.signals._deferring and time.monotonic() < end:  # the training loop has started
            time.sleep(0.05)
        time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=interrupt, daemon=True).start()
    proc = in_process(*args, cwd=tmp_path)
    assert proc.returncode == 130, proc.stderr[-3000:]
    _stopped_as_killed(tmp_path, uri, proc.stderr, 2)
    assert signal.getsignal(signal.SIGINT) is not benchmark.signals._handler  # pytest's handler is back


def test_sigterm_outside_training_exits_143(tmp_path):
    import time

    proc, lines = _start(["data", "build", "--scenes", "400", "--workers", "1", "--out", tmp_path / "data"], tmp_path)
    time.sleep(4.0)  # building scenes
    assert proc.poll() is None, "".join(lines)
    proc.terminate()
    rc = proc.wait(timeout=120)
    text = "".join(lines)
    assert rc == 143, text[-3000:]
    assert "Traceback" not in text and "forscene-bench: stopped by SIGTERM" in text
    assert not (tmp_path / "data" / "manifest.json").exists()  # an incomplete build has no manifest (resumable)


# ---- a new tracking store, first used by several processes at once --------------------------------------
def _first_use(uri: str, barrier, results) -> None:
    from benchmark.tracking import Tracker

    try:
        barrier.wait(timeout=120)  # every process opens the new store at the same moment
        tracker = Tracker(uri)
        tracker.start(run_name="concurrent")
        tracker.end("FINISHED")
        results.put("ok")
    except Exception as e:  # noqa: BLE001 - reported to the test
        results.put(f"{type(e).__name__}: {e}")


@pytest.mark.parametrize("processes", [2, 4])
def test_a_new_store_first_used_by_several_processes(tmp_path, processes):
    import multiprocessing

    from benchmark.tracking import Tracker

    ctx = multiprocessing.get_context("fork")  # the parent has imported MLflow: the children start at once
    uri = f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}"
    (tmp_path / "store").mkdir()
    barrier, results = ctx.Barrier(processes), ctx.Queue()
    children = [ctx.Process(target=_first_use, args=(uri, barrier, results)) for _ in range(processes)]
    for child in children:
        child.start()
    for child in children:
        child.join(timeout=300)
    outcomes = [results.get(timeout=5) for _ in children]
    assert outcomes == ["ok"] * processes, outcomes
    tracker = Tracker(uri)
    runs = tracker.client.search_runs([tracker.experiment_id])
    assert len(runs) == processes and {r.info.status for r in runs} == {"FINISHED"}


@pytest.mark.parametrize("args, names", [
    (["--model", "force_lookup", "--seed", "-1"], ["seed", "-1"]),
    (["--model", "force_lookup", "--set", "model_kwargs.min_count=<b>3</b>"], ["model_kwargs.min_count", "int"]),
    (["--model", "alexnet", "--set", "input_size=[0,0]"], ["input_size", "[0, 0]"]),
    (["--model", "alexnet", "--set", "input_size=[-64,64]"], ["input_size", "[-64, 64]"]),
    (["--model", "alexnet", "--set", "input_size=[100000,100000]"], ["input_size", "4096"]),
])
def test_values_out_of_range_are_refused_before_the_run_exists(dataset_copy, tmp_path, in_process, args, names):
    proc = in_process("run", "--data", dataset_copy, "--runs-dir", tmp_path / "runs", "--no-progress", *args)
    refused(proc, *names)
    db = tmp_path / "runs" / "mlflow.db"
    if db.exists():
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=f"sqlite:///{db}")
        exp = client.get_experiment_by_name("forscene-bench")
        assert exp is None or client.search_runs([exp.experiment_id]) == []


def test_a_database_uri_without_its_driver_names_the_package(tmp_path, monkeypatch):
    import importlib.util

    from benchmark.errors import UserError
    from benchmark.tracking import check_tracking_uri

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in ("MySQLdb", "psycopg")
                        else real(name, *a))
    with pytest.raises(UserError, match="'MySQLdb' is not installed") as e:
        check_tracking_uri("mysql://user:secret@db.example/mlflow", tmp_path / "runs")
    assert "secret" not in str(e.value)  # the password is not printed
    with pytest.raises(UserError, match=r"'psycopg' is not installed; pip install .*\[postgres\]"):
        check_tracking_uri("postgresql://u:p@db.example/mlflow", tmp_path / "runs")


# ---- MLflow names and tags are bounded (issue 29, item 6) --------------------------------------------------
@pytest.mark.parametrize("name, tags, says", [
    ("two\nlines", {}, "MLflow run name"),
    ("x" * 251, {}, "at most 250"),
    ("ok", {"a\nb": "v"}, "MLflow tag"),
    ("ok", {"big": "v" * 8001}, "8,001 characters"),
])
def test_a_run_name_or_tag_past_mlflows_bounds_creates_no_run(tmp_path, name, tags, says):
    from benchmark.errors import UserError
    from benchmark.tracking import Tracker

    tracker = Tracker(f"sqlite:///{tmp_path / 'mlflow.db'}")
    with pytest.raises(UserError, match=says):
        tracker.start(run_name=name, tags=tags)
    assert tracker.client.search_runs([tracker.experiment_id]) == []


def test_a_long_tag_on_a_live_run_is_cut_not_fatal(tmp_path):
    from benchmark.tracking import CUT_MARK, TAG_VALUE_MAX, Tracker

    tracker = Tracker(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run_id = tracker.start(run_name="live")
    tracker.set_tags({"forscene.error": "e" * 20000})  # an error text: recorded, cut to MLflow's bound
    value = tracker.get_run(run_id).data.tags["forscene.error"]
    assert len(value) == TAG_VALUE_MAX and value.endswith(CUT_MARK)


# ---- leaderboard --check can fail (issue 29, item 6; NaN, negative, empty: tests/test_leaderboard.py) ------
HEADER = "dataset,method,held_out,metric,expected,tolerance\n"


@pytest.mark.parametrize("body, names", [
    ("3bf7692f6666,,,exact,41.3,0.5\n", ["line 2", "'method' is empty"]),
    ("3bf7692f6666,force_lookup,,exakt,41.3,0.5\n", ["line 2", "unknown metric 'exakt'", "main"]),
    ("3bf7692f6666,force_lookup,,full_exact,41.3,0.5\n", ["unknown metric 'full_exact'", "main"]),
    ("3bf7692f6666,force_lookup,chair,exact,41.3,0.5\n", ["unknown metric 'exact'", "held-out"]),
    ("3bf7692f6666,force_lookup,,exact,inf,0.5\n", ["line 2", "finite"]),
    ("3bf7692f6666,force_lookup,,exact,41.3,\n", ["line 2", "must be numbers"]),
])
def test_leaderboard_check_refuses_a_row_that_checks_nothing_before_writing(tmp_path, in_process, body, names):
    (tmp_path / "expected.csv").write_text(HEADER + body)
    proc = in_process("leaderboard", "--records", tmp_path / "no-records", "--out", tmp_path / "lb",
                      "--check", tmp_path / "expected.csv", cwd=tmp_path)
    refused(proc, "expected.csv", *names)
    assert sorted(tree(tmp_path)) == ["expected.csv"]  # no --out folder, no store


def test_a_check_row_without_runs_fails_the_check(tmp_path):
    from benchmark.leaderboard import check

    expected = tmp_path / "expected.csv"
    expected.write_text(HEADER + "3bf7692f6666,force_lookup,,exact,41.3,0.5\n")
    failures = check([], expected)  # a store with no runs: no dataset matches the row
    assert len(failures) == 1 and "no dataset in the store matches" in failures[0]


@pytest.mark.parametrize("args, names", [
    (["run", "--model", "force_direction", "--set", "seed=!!python/name:os.system"], ["--set seed", "not valid YAML"]),
    (["run", "--model", "force_direction", "--profile", "{work}/profile.yaml"], ["profile.yaml", "unreadable"]),
])
def test_a_yaml_error_is_one_line(tmp_path, in_process, args, names):
    """YAML's errors quote the source over several lines: the command line prints them as one (issue 29, item 10)."""
    (tmp_path / "profile.yaml").write_text("batch_size: !!binary xx\n")
    args = [a.format(work=tmp_path) for a in args]
    proc = in_process(*args, "--data", tmp_path / "no-dataset", "--runs-dir", tmp_path / "runs", cwd=tmp_path)
    refused(proc, *names)
    assert sorted(tree(tmp_path)) == ["profile.yaml"]
