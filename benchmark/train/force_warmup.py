"""Force-tower warm-up: teach a from-scratch force tower to read the force image before the main loop.

The paper starts both towers from an ImageNet AlexNet. From scratch (the quick profile, offline machines) the
force tower has to learn to read a colour from a small blob on a black image out of a few thousand pushes,
and in the quick budget it reads the direction worse than a rule that looks at the force's numbers.
The warm-up gives it a task-specific init instead of ImageNet's. For ``force_warmup_steps`` AdamW steps it
regresses what the force image encodes, out of *synthetic* force images drawn fresh at every step:

* the impact pixel is uniform over a source frame, the frame drawn from the training pushes' frame sizes;
* the azimuth is uniform over 0-360 degrees;
* |J| is log-uniform over ``IMPULSE_RANGE_NS``;
* the images are rendered exactly as the run's batches are (``make_model_inputs``: input size, blob sigma
  with ``force_sigma_min_px``);
* the five targets are ``(cos phi, sin phi, t, u, v)``: ``t`` is the magnitude scale in [0, 1] and ``u, v``
  the impact point in frame units centred on 0, as in ``inputs.batch.force_vector``.

A linear head on the tower's output and a mean squared error do the learning. The head is dropped afterwards;
the tower keeps its weights and the main loop trains everything end to end, as the paper does. No dataset
label, image or push enters the warm-up (only the frame sizes), so it is an init, like ImageNet weights.
The tower is first re-drawn from scratch (He init) and everything the warm-up draws (that init, the synthetic
pushes, the tower's dropout) comes from the run's seed, under a forked generator: the warmed tower is the same
for every model with the same seed and settings, and the run's own draws are those of a run without warm-up.

A resumed run does not warm up again: its weights come from the checkpoint. Since the warmed tower depends on
the settings and the seed only, :func:`cached_warm_up` keeps it in ``<runs>/force_warmup/<key>.pt``: the four
CNN-RNNs of one seed pay for the warm-up once, and a cache hit gives the same weights bit for bit as a miss
(a test checks it). The key hashes every setting the tower depends on (``cache_key``).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import torch
from torch import nn

from benchmark.files.atomic import atomic_path
from benchmark.files.user_cache import user_cache_dir
from benchmark.inputs.batch import force_vector, make_model_inputs
from benchmark.inputs.force_image import IMPULSE_RANGE_NS
from benchmark.weights import he_init_

TARGETS = ("cos_azimuth", "sin_azimuth", "magnitude", "impact_u", "impact_v")
RECIPE_VERSION = 1  # bump when the warm-up itself changes: older cached towers are then not reused


def synthetic_forces(n: int, frames: torch.Tensor, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """``n`` random pushes as a raw batch's force fields: ``impact`` (n, 2) px, ``azimuth`` (n,) degrees,
    ``impulse`` (n,) N s, ``src_hw`` (n, 2); ``frames`` (F, 2) int64 (H, W) source sizes to draw from."""

    lo, hi = IMPULSE_RANGE_NS
    src_hw = frames[torch.randint(len(frames), (n,), generator=generator)]  # (n, 2)
    uv = torch.rand(n, 2, generator=generator) * src_hw.flip(1).float()  # (n, 2) u in [0, W), v in [0, H)
    azimuth = torch.rand(n, generator=generator) * 360.0
    impulse = torch.exp(math.log(lo) + torch.rand(n, generator=generator) * math.log(hi / lo))
    return {"impact": uv, "azimuth": azimuth, "impulse": impulse, "src_hw": src_hw}


def warmup_batch(n: int, frames: torch.Tensor, size: tuple[int, int], sigma_min_px: float,
                 generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(force images (n, 3, H, W), targets (n, 5)) of ``n`` synthetic pushes (module docstring)."""

    raw = synthetic_forces(n, frames, generator)
    h, w = size
    centre = raw["impact"].mean(dim=0, keepdim=True).expand(n, 2)  # the box does not enter the force image
    raw = {**raw, "rgb": torch.zeros(n, h, w, 3, dtype=torch.uint8),
           "box": torch.cat([centre - 1.0, centre + 1.0], dim=1)}
    batch = make_model_inputs(raw, depth=False, force_sigma_min_px=sigma_min_px)
    return batch["force_image"], force_vector(raw)[:, :5]  # cos, sin, t, u, v


def warm_up_force_tower(tower: nn.Module, frames, size: tuple[int, int], sigma_min_px: float, steps: int,
                        seed: int, batch_size: int = 64, lr: float = 1e-3, report=None) -> dict[str, float]:
    """Re-initialise ``tower`` (force image (B, 3, H, W) -> (B, D); He init, as a from-scratch AlexNet tower) and
    train it ``steps`` steps on synthetic force images (module docstring). Everything it draws comes from
    ``seed`` and torch's global generator is restored afterwards, so the warmed tower depends on the seed and
    the settings only, not on the model around it or on what the run drew before. Returns what it reached on 512 fresh pushes: ``force_warmup_mse``, the median and 90th
    percentile azimuth error in degrees, and the seconds it took. ``report(line)``: called every tenth of the
    steps with the step and an estimate of the time left."""
    with torch.random.fork_rng(devices=[]):  # the run's global generator is left as it was
        torch.manual_seed(int(seed))  # the tower's fresh init, the head's and the dropout masks
        return _warm_up(tower, frames, size, sigma_min_px, steps, seed, batch_size, lr, report)


def _warm_up(tower, frames, size, sigma_min_px, steps, seed, batch_size, lr, report=None) -> dict[str, float]:
    t0 = time.perf_counter()
    frames = torch.as_tensor(frames, dtype=torch.int64).reshape(-1, 2)
    generator = torch.Generator().manual_seed(int(seed))
    device = next(tower.parameters()).device
    he_init_(tower)  # a from-scratch init drawn from the seed alone: the same warmed tower for every model
    head = nn.Linear(tower.out_dim, len(TARGETS)).to(device)
    opt = torch.optim.AdamW([*tower.parameters(), *head.parameters()], lr=lr, weight_decay=1e-4)
    was_training = tower.training
    tower.train()
    every = max(1, steps // 10)
    for step in range(steps):
        if report is not None and step and step % every == 0:
            elapsed = time.perf_counter() - t0
            report(f"force warm-up: step {step}/{steps}, {elapsed:.0f} s, about {elapsed * (steps - step) / step:.0f} s "
                   "to go")
        images, targets = warmup_batch(batch_size, frames, size, sigma_min_px, generator)
        loss = nn.functional.mse_loss(head(tower(images.to(device))), targets.to(device))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    tower.eval()
    with torch.no_grad():
        images, targets = warmup_batch(512, frames, size, sigma_min_px, generator)
        pred = head(tower(images.to(device))).cpu()
    tower.train(was_training)
    error = torch.rad2deg(torch.atan2(pred[:, 1], pred[:, 0]) - torch.atan2(targets[:, 1], targets[:, 0]))
    error = (torch.remainder(error + 180.0, 360.0) - 180.0).abs()
    return {"force_warmup_mse": float(nn.functional.mse_loss(pred, targets)),
            "force_warmup_azimuth_error_median_deg": float(error.median()),
            "force_warmup_azimuth_error_p90_deg": float(error.quantile(0.9)),
            "force_warmup_seconds": time.perf_counter() - t0}


def effective_steps(warmup_steps: int, max_steps: int) -> int:
    """The warm-up steps a run takes: ``force_warmup_steps``, but never more than half the run's own
    ``max_steps`` (a 10-step try warms up 5 steps, not 600; the reference runs' 600 of 1,200 are unchanged)."""
    return min(int(warmup_steps), int(max_steps) // 2)


def default_cache_dir() -> Path:
    """Where warmed towers are kept for every runs folder: ``$FORSCENE_CACHE/force_warmup``, else
    ``$XDG_CACHE_HOME/forscene-bench/force_warmup``, else ``~/.cache/forscene-bench/force_warmup``."""
    return user_cache_dir("force_warmup")


def cache_key(tower: nn.Module, frames, size, sigma_min_px: float, steps: int, seed: int,
              batch_size: int = 64, lr: float = 1e-3) -> str:
    """16 hex digits naming a warmed tower: the warm-up's settings, the tower's parameter shapes, torch's version."""
    settings = {"recipe": RECIPE_VERSION, "frames": sorted(map(list, torch.as_tensor(frames).reshape(-1, 2).tolist())),
                "size": list(size), "sigma_min_px": float(sigma_min_px), "steps": int(steps), "seed": int(seed),
                "batch_size": int(batch_size), "lr": float(lr), "torch": torch.__version__,
                "shapes": {k: list(v.shape) for k, v in tower.state_dict().items()}}
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def cached_warm_up(tower: nn.Module, cache_dir, frames, size, sigma_min_px: float, steps: int, seed: int,
                   report=None, **kwargs) -> tuple[dict[str, float], str, bool]:
    """:func:`warm_up_force_tower`, or its result loaded from ``cache_dir``: (stats, key, whether it was cached).
    The file is written under a temporary name, then renamed (a killed run leaves no half-written tower)."""

    key = cache_key(tower, frames, size, sigma_min_px, steps, seed, **kwargs)
    path = Path(cache_dir) / f"{key}.pt"
    if path.is_file():
        try:
            saved = torch.load(path, map_location="cpu", weights_only=True)
            tower.load_state_dict(saved["state_dict"])
            return dict(saved["stats"]), key, True
        except Exception as err:  # noqa: BLE001 - unreadable or stale cache file: warm up again, replace it
            import warnings

            warnings.warn(f"force warm-up cache {path} unreadable ({err}); warming up again", stacklevel=2)
    stats = warm_up_force_tower(tower, frames, size, sigma_min_px, steps, seed, report=report, **kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save({"state_dict": {k: v.detach().cpu() for k, v in tower.state_dict().items()}, "stats": stats}, tmp)
    return stats, key, False
