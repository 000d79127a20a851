"""The force-tower warm-up (benchmark/train/force_warmup.py): its synthetic pushes, targets, seed and effect."""

import colorsys
import math

import numpy as np
import pytest
import torch

from benchmark.errors import ConfigError
from benchmark.train.config import RunConfig, check_config
from benchmark.train.force_warmup import (
    synthetic_forces,
    warm_up_force_tower,
    warmup_batch,
)

FRAMES = torch.tensor([[480, 640]])


def test_synthetic_pushes_cover_the_frame_and_the_impulse_range():
    raw = synthetic_forces(4000, torch.tensor([[480, 640], [530, 730]]), torch.Generator().manual_seed(0))
    u, v, (h, w) = raw["impact"][:, 0], raw["impact"][:, 1], raw["src_hw"].T
    assert bool(((u >= 0) & (u < w) & (v >= 0) & (v < h)).all())
    assert set(map(tuple, raw["src_hw"].tolist())) == {(480, 640), (530, 730)}
    assert 0.0 <= float(raw["azimuth"].min()) and float(raw["azimuth"].max()) < 360.0
    log_j = raw["impulse"].log()
    assert math.log(0.04) <= float(log_j.min()) and float(log_j.max()) <= math.log(3.6)
    # log-uniform: the median |J| is the geometric mean of the range, sqrt(0.04 * 3.6) = 0.379 N s
    assert float(raw["impulse"].median()) == pytest.approx(0.379, rel=0.1)


def test_targets_are_what_the_force_image_shows():
    """The azimuth target is the hue of the blob's brightest pixel (decoded by colorsys, not by our code), the
    impact target the brightest pixel's place in the frame."""
    images, targets = warmup_batch(16, FRAMES, (64, 64), 6.0, torch.Generator().manual_seed(3))
    assert images.shape == (16, 3, 64, 64) and targets.shape == (16, 5)
    for image, (c, s, t, u, v) in zip(images.numpy(), targets.numpy()):
        y, x = np.unravel_index(image.max(axis=0).argmax(), image.shape[1:])
        r, g, b = image[:, y, x] / image[:, y, x].max()
        hue, sat, _ = colorsys.rgb_to_hsv(r, g, b)
        azimuth = math.degrees(math.atan2(s, c)) % 360.0
        assert (hue * 360.0 - azimuth + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1.0)
        assert 0.0 <= t <= 1.0 and sat == pytest.approx(0.2 + 0.8 * t, abs=0.01)  # SATURATION_MIN 0.2
        if 0 < x < 63 and 0 < y < 63:  # a blob cut by the border peaks at the border
            assert (x + 0.5) / 64 - 0.5 == pytest.approx(u, abs=1.0 / 64)
            assert (y + 0.5) / 64 - 0.5 == pytest.approx(v, abs=1.0 / 64)


def _tower(seed=0):
    from baselines.towers import ForceTower

    torch.manual_seed(seed)
    return ForceTower("none", fc_width=64)


def test_the_same_seed_gives_the_same_tower_whatever_came_before():
    a, b, c = _tower(0), _tower(1), _tower(2)  # different initial weights: the warm-up re-draws them
    torch.manual_seed(5)
    state = torch.get_rng_state()
    for tower, seed in ((a, 0), (b, 0), (c, 1)):
        torch.manual_seed(seed + 7)  # whatever the run drew before does not matter
        warm_up_force_tower(tower, FRAMES, (64, 64), 6.0, steps=3, seed=seed, batch_size=8)
    d = _tower()
    torch.set_rng_state(state)
    before = torch.rand(3)
    torch.set_rng_state(state)
    warm_up_force_tower(d, FRAMES, (64, 64), 6.0, steps=2, seed=0, batch_size=8)
    assert torch.equal(torch.rand(3), before)  # the run's global generator is left as it was
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_the_warm_up_teaches_the_tower_to_read_the_azimuth():
    """Untrained, the tower's linear read-out of the azimuth is off by about 90 degrees (median of a uniform
    error); after 150 steps it is within a sector (45 degrees)."""
    torch.set_num_threads(1)
    before = warm_up_force_tower(_tower(), FRAMES, (64, 64), 6.0, steps=0, seed=0)
    after = warm_up_force_tower(_tower(), FRAMES, (64, 64), 6.0, steps=150, seed=0, batch_size=32)
    assert before["force_warmup_azimuth_error_median_deg"] > 60.0
    assert after["force_warmup_azimuth_error_median_deg"] < 22.5
    assert after["force_warmup_mse"] < before["force_warmup_mse"] / 2


def test_negative_warm_up_steps_are_refused():
    config = RunConfig()
    config.force_warmup_steps = -1
    with pytest.raises(ConfigError, match="force_warmup_steps must be >= 0"):
        check_config(config)


def test_a_cached_tower_is_the_computed_one_and_a_broken_cache_is_replaced(tmp_path):
    from benchmark.train.force_warmup import cached_warm_up

    computed, cached, again = _tower(0), _tower(1), _tower(2)
    stats, key, hit = cached_warm_up(computed, tmp_path, FRAMES, (64, 64), 6.0, steps=2, seed=4, batch_size=8)
    assert not hit and (tmp_path / f"{key}.pt").is_file()
    assert [p.name for p in tmp_path.iterdir()] == [f"{key}.pt"]  # no temporary left
    stats2, key2, hit2 = cached_warm_up(cached, tmp_path, FRAMES, (64, 64), 6.0, steps=2, seed=4, batch_size=8)
    assert hit2 and key2 == key and stats2 == stats
    assert all(torch.equal(v, cached.state_dict()[k]) for k, v in computed.state_dict().items())
    _, other, _ = cached_warm_up(_tower(), tmp_path, FRAMES, (64, 64), 6.0, steps=2, seed=5, batch_size=8)
    assert other != key  # another seed is another tower
    (tmp_path / f"{key}.pt").write_bytes(b"not a checkpoint")
    with pytest.warns(UserWarning, match="unreadable"):
        _, _, hit3 = cached_warm_up(again, tmp_path, FRAMES, (64, 64), 6.0, steps=2, seed=4, batch_size=8)
    assert not hit3
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in computed.state_dict().items())


def test_a_short_run_warms_up_at_most_half_its_steps():
    from benchmark.train.force_warmup import effective_steps

    assert effective_steps(600, 1200) == 600  # the reference runs: unchanged
    assert effective_steps(600, 10) == 5 and effective_steps(600, 1) == 0
    assert effective_steps(0, 1200) == 0


def test_the_warm_up_cache_is_the_users_not_a_runs_folders(monkeypatch, tmp_path):
    from benchmark.train.force_warmup import default_cache_dir

    monkeypatch.setenv("FORSCENE_CACHE", str(tmp_path / "mine"))
    assert default_cache_dir() == tmp_path / "mine" / "force_warmup"
    monkeypatch.delenv("FORSCENE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "forscene-bench" / "force_warmup"


def test_the_warm_up_reports_its_progress(tmp_path):
    from benchmark.train.force_warmup import cached_warm_up

    lines = []
    cached_warm_up(_tower(0), tmp_path, FRAMES, (64, 64), 6.0, steps=10, seed=4, batch_size=4, report=lines.append)
    assert len(lines) == 9 and lines[0].startswith("force warm-up: step 1/10") and "to go" in lines[-1]


def test_sigterm_during_the_warm_up_stops_the_run_at_once(tiny_dataset, tmp_path, user_cache):
    """A real SIGTERM to `forscene-bench run` while the force tower warms up (issue 29): exit 143 within seconds,
    one line, the run KILLED, no warmed tower cached (a later run warms up again)."""
    import os
    import signal
    import subprocess
    import sys
    import threading
    import time
    from pathlib import Path

    from conftest import tiny_sets

    from benchmark.tracking import Tracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    sets = tiny_sets(force_warmup_steps=50000, checkpoint_every_n_steps=100000)  # a warm-up of minutes
    cli = str(Path(sys.executable).with_name("forscene-bench"))
    environ = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    cached = set((user_cache / "force_warmup").glob("*"))
    proc = subprocess.Popen([cli, "run", "--model", "alexnet", "--data", str(tiny_dataset), "--tracking-uri", uri,
                             "--runs-dir", str(tmp_path / "runs"), "--max-steps", "100000", "--no-progress",
                             "--no-verify", *[arg for s in sets for arg in ("--set", s)]],
                            cwd=tmp_path, env=environ, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
    try:
        end = time.monotonic() + 180
        while not any("force tower: warming up" in line for line in list(lines)):
            assert proc.poll() is None and time.monotonic() < end, "".join(lines)[-3000:]
            time.sleep(0.05)
        time.sleep(2.0)  # some warm-up steps
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
        stopped_s = time.monotonic() - t0
    finally:
        proc.kill()
    text = "".join(lines)
    assert rc == 143, text[-3000:]
    assert stopped_s < 10, stopped_s
    assert "Traceback" not in text and "training alexnet" not in text, text[-3000:]
    assert [line for line in text.splitlines() if line.startswith("forscene-bench:")] == [
        "forscene-bench: stopped by SIGTERM"]
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert Tracker(uri).get_run(run_dir.name).info.status == "KILLED"
    assert set((user_cache / "force_warmup").glob("*")) == cached  # no tower, no temporary left
