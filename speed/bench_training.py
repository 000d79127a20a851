"""Training-loop speed: the Lightning loop against a bare PyTorch loop, and the data module against the model.

1. Lightning vs bare loop: the same model (same init), the same optimiser and schedule, the same
   pre-assembled batches, ``--steps`` optimiser steps each, alternated over ``--rounds`` rounds (the median
   is reported, so a noisy shared machine hurts both alike). Target: Lightning samples/s >= 0.95 x bare.
2. Data module vs model: samples/s of the training loader plus the on-device assembly of force images and
   masks (``ForSceneDataModule.on_after_batch_transfer``) against the samples/s the model trains at.
   Target: >= 3x.
3. numpy force images and masks of 128 pushes at 64 px: ms per batch. Target: < 50 ms.
4. ``--paper-throughput`` (CUDA only): training images/s of every registered network at the paper profile's
   input size and batch, with bf16 autocast and channels-last, on synthetic batches (:func:`synthetic_batch`:
   the inputs of the model's contract plus ``labels`` and the ``velocities`` they quantise from). Each step is
   the recipe's own loss (``SequenceRecipe.output_loss``: the paper's weighted cross entropy, or the model's
   ``output_loss``, the regression's smooth L1 on velocities), as in training. :func:`model_throughput` is the
   same measure on any device, profile and size (``tests/test_bench_training.py`` runs it on the CPU at a tiny
   size for every registered network).

    .venv/bin/python speed/bench_training.py [--data DIR] [--model resnet_depth] [--profile quick]
        [--steps 12] [--rounds 3] [--paper-throughput]

Without ``--data`` a 12-scene procedural dataset is built once into ``bench_out/forscene-bench-12``. The last
line printed is a one-line JSON summary.
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import replace
import sys
import time
from pathlib import Path

try:
    import benchmark  # noqa: F401  (installed with `pip install -e .`)
except ImportError:  # run from a plain checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmark.inputs.datamodule import ForSceneDataModule
from benchmark.train.config import resolve_config
from benchmark.train.recipe import build_trainer, make_recipe, needs_depth, set_determinism

LIGHTNING_TARGET = 0.95
DATA_TARGET = 3.0
FORCE_IMAGE_MS = 50.0  # numpy force images + masks of 128 pushes at 64 px (a few ms in practice)


def default_dataset() -> Path:
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.sources import ProceduralSource

    out = Path("bench_out") / "forscene-bench-12"
    if not (out / "manifest.json").exists():
        print(f"building {out} (12 procedural scenes, once)", file=sys.stderr)
        build_dataset(ProceduralSource(scenes=12), out, BuildConfig(seed=0), workers=2, progress=False)
    return out


class _Batches(torch.utils.data.Dataset):
    """Pre-assembled model batches, served one per index (the loader adds nothing)."""

    def __init__(self, batches):
        self.batches = batches

    def __len__(self):
        return len(self.batches)

    def __getitem__(self, i):
        return self.batches[i]


def bare_loop(recipe, batches) -> float:
    """Seconds for one optimiser step per batch in plain PyTorch (the recipe's loss, optimiser, schedule)."""
    opt = recipe.configure_optimizers()
    optimizer, sched = opt["optimizer"], opt["lr_scheduler"]["scheduler"]
    recipe.train()
    t0 = time.perf_counter()
    for batch in batches:
        loss = recipe.output_loss(recipe(batch), batch)  # as training_step: the model's own loss where it has one
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        sched.step()
    return time.perf_counter() - t0


def lightning_loop(recipe, config, batches) -> float:
    """Seconds for the same steps through ``Trainer.fit`` (timed from the first to past the last batch)."""
    import pytorch_lightning as pl

    marks = {}

    class Clock(pl.Callback):
        def on_train_batch_start(self, trainer, module, batch, i):
            marks.setdefault("start", time.perf_counter())

        def on_train_end(self, trainer, module):
            marks["end"] = time.perf_counter()

    loader = torch.utils.data.DataLoader(_Batches(batches), batch_size=None, shuffle=False)
    trainer = build_trainer(config, None, callbacks=[Clock()], progress=False, max_steps=len(batches),
                            limit_val_batches=0, check_val_every_n_epoch=None, val_check_interval=None)
    trainer.fit(recipe, train_dataloaders=loader)
    return marks["end"] - marks["start"]  # from the first step's start to the end of fitting: all steps


def data_throughput(dm, n_batches: int) -> float:
    """Samples/s of the training loader plus the per-batch assembly of the model inputs."""
    n, t0 = 0, time.perf_counter()
    while n < n_batches * dm.config.batch_size:
        for raw in dm.train_dataloader():
            dm.on_after_batch_transfer(raw, 0)
            n += len(raw["labels"])
            if n >= n_batches * dm.config.batch_size:
                break
    return n / (time.perf_counter() - t0)


def force_image_ms(n: int = 128, size=(64, 64), repeats: int = 5) -> float:
    """Milliseconds per batch of numpy force images and masks (n pushes from a 427x561 source) (was a test)."""
    import numpy as np

    from benchmark.inputs import force_image as fi

    src = (427, 561)
    rng = np.random.default_rng(2)
    u, v = rng.integers(0, src[1], n), rng.integers(0, src[0], n)
    az, lev = rng.uniform(0, 360, n), rng.integers(1, 4, n)
    x0, y0 = rng.uniform(0, 400, n), rng.uniform(0, 300, n)
    boxes = np.stack([x0, y0, x0 + 100, y0 + 100], axis=1)
    fi.force_images(u, v, az, lev / 3, src, size)  # warm up
    t0 = time.perf_counter()
    for _ in range(repeats):
        fi.force_images(u, v, az, lev / 3, src, size)
        fi.box_masks(boxes, src, size)
    return 1000 * (time.perf_counter() - t0) / repeats


def synthetic_batch(name: str, batch_size: int, size: tuple[int, int], generator) -> dict:
    """A random training batch of the network ``name`` (CPU tensors): the inputs of its contract
    (``registry.example_batch``: ``image`` (B, C, H, W), ``force_image`` (B, 3, H, W) and / or ``force_vector``
    (B, 9)) plus what any registered loss reads: ``velocities`` (B, 6, 3) m/s (0 to 6 moving steps, then 0) and
    ``labels`` (B, 6) int64, the dataset's quantiser on those velocities cut at the first stop (so the
    regression's targets and the sequence labels agree, as in a real batch)."""
    from benchmark.labels.directions import quantise, terminate
    from benchmark.registry import example_batch

    batch = example_batch(name, generator=generator, batch_size=batch_size, size=size)
    moving = torch.arange(6) < torch.randint(0, 7, (batch_size, 1), generator=generator)  # (B, 6): 0-6 steps
    velocities = 0.5 * torch.randn(batch_size, 6, 3, generator=generator) * moving.unsqueeze(-1)  # (B, 6, 3) m/s
    batch["velocities"] = velocities
    batch["labels"] = terminate(torch.from_numpy(quantise(velocities.numpy())))  # (B, 6)
    return batch


def train_rate(recipe, batch: dict, steps: int, *, device: str, autocast_dtype=torch.bfloat16,
               warmup: int = 3) -> tuple[float, float]:
    """(samples/s, last loss) of ``steps`` optimiser steps of ``recipe`` on ``batch`` after ``warmup`` untimed
    ones: the recipe's forward and its ``output_loss`` (the loss training uses for this model) under autocast
    (``autocast_dtype``; None: off), backward, the recipe's optimiser."""
    import contextlib

    optimizer = recipe.configure_optimizers()["optimizer"]
    recipe.train()
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    t0 = time.perf_counter()
    for i in range(warmup + steps):
        if i == warmup:
            sync()
            t0 = time.perf_counter()
        cast = torch.autocast(device.split(":")[0], dtype=autocast_dtype) if autocast_dtype else contextlib.nullcontext()
        with cast:
            loss = recipe.output_loss(recipe(batch), batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    sync()
    return steps * len(batch["labels"]) / (time.perf_counter() - t0), float(loss.detach())


def model_throughput(steps: int = 10, *, device: str = "cuda", profile: str = "paper",
                     sets=("channels_last=true",), models=None, batch_size: int | None = None,
                     input_size: int | None = None, tiny: bool = False, autocast_dtype=torch.bfloat16,
                     warmup: int = 3) -> list[dict]:
    """Training images/s of every registered network (or ``models``) under ``profile`` + ``sets`` on
    synthetic batches (:func:`synthetic_batch`, :func:`train_rate`), one row each. ``batch_size`` /
    ``input_size`` override the profile's; ``tiny``: the registry's tiny kwargs of each model (tests)."""
    import numpy as np

    from benchmark.registry import list_models, model_entry

    rows = []
    for name in models or list_models("network"):
        overrides = {"pretrained": "none", "batch_size": batch_size, "input_size": input_size,
                     "model_kwargs": dict(model_entry(name).tiny_kwargs) if tiny else None}
        config = resolve_config(name, profile, overrides, list(sets))
        recipe = make_recipe(config, np.ones((6, 18), dtype=np.float32)).to(device)
        batch = synthetic_batch(name, config.batch_size, config.size, torch.Generator().manual_seed(0))
        batch = {k: (v.to(device).contiguous(memory_format=torch.channels_last)
                     if config.channels_last and v.ndim == 4 else v.to(device)) for k, v in batch.items()}
        rate, loss = train_rate(recipe, batch, steps, device=device, autocast_dtype=autocast_dtype, warmup=warmup)
        rows.append({"model": name, "batch": config.batch_size, "size": config.size[0], "images_per_s": round(rate, 1),
                     "loss": loss, "device": torch.cuda.get_device_name(0) if device.startswith("cuda") else device})
    return rows


def paper_throughput(steps: int = 10) -> list[dict]:
    """Training images/s of every network at the paper profile's settings, bf16 autocast + channels-last (CUDA)."""
    return model_throughput(steps, device="cuda", profile="paper", sets=("channels_last=true",))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--model", default="resnet_depth")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--steps", type=int, default=12, help="optimiser steps per loop per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--paper-throughput", action="store_true")
    args = ap.parse_args(argv)

    import logging
    import warnings

    logging.getLogger("pytorch_lightning").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore")
    data = Path(args.data) if args.data else default_dataset()
    config = resolve_config(args.model, args.profile, {"threads": args.threads})
    depth = needs_depth(config.model)
    set_determinism(0, config.threads)
    dm = ForSceneDataModule(data, replace(config.input, depth=depth, seed=0))
    dm.prepare_data()
    dm.setup("fit")
    weights = dm.class_weights(config.class_weight_power)

    batches = []
    while len(batches) < args.steps + 1:
        for raw in dm.train_dataloader():
            batches.append(dm.on_after_batch_transfer(raw, 0))
            if len(batches) == args.steps + 1:
                break
    warm = batches[:1]
    batches = batches[1:]

    bare_s, light_s = [], []
    for _ in range(args.rounds):
        set_determinism(0, config.threads)
        recipe = make_recipe(config, weights)
        bare_loop(recipe, warm)  # first-call allocations outside the clock
        bare_s.append(bare_loop(recipe, batches))
        set_determinism(0, config.threads)
        recipe = make_recipe(config, weights)
        bare_loop(recipe, warm)
        light_s.append(lightning_loop(recipe, config, batches))
    samples = sum(len(b["labels"]) for b in batches)
    bare = samples / statistics.median(bare_s)
    light = samples / statistics.median(light_s)
    data_rate = data_throughput(dm, n_batches=max(20, args.steps))

    summary = {
        "model": config.model, "profile": config.profile, "input_size": config.size[0], "batch": config.batch_size,
        "torch_threads": torch.get_num_threads(), "steps": args.steps, "rounds": args.rounds,
        "bare_samples_per_s": round(bare, 2), "lightning_samples_per_s": round(light, 2),
        "lightning_over_bare": round(light / bare, 3), "data_samples_per_s": round(data_rate, 1),
        "data_over_model": round(data_rate / light, 1),
        "lightning_ok": light / bare >= LIGHTNING_TARGET, "data_ok": data_rate / light >= DATA_TARGET,
        "force_image_ms_per_128": round(force_image_ms(), 2), "force_image_ok": force_image_ms() < FORCE_IMAGE_MS,
    }
    if args.paper_throughput:
        summary["paper_throughput"] = paper_throughput() if torch.cuda.is_available() else "no CUDA device"

    print(f"{'measure':<34}{'value':>14}   target")
    print(f"{'bare PyTorch loop, samples/s':<34}{bare:>14.2f}")
    print(f"{'Lightning loop, samples/s':<34}{light:>14.2f}")
    print(f"{'Lightning / bare':<34}{light / bare:>14.3f}   >= {LIGHTNING_TARGET}")
    print(f"{'data module, samples/s':<34}{data_rate:>14.1f}")
    print(f"{'data module / model':<34}{data_rate / light:>14.1f}   >= {DATA_TARGET}")
    print(f"{'numpy force images, ms / 128':<34}{summary['force_image_ms_per_128']:>14.2f}   < {FORCE_IMAGE_MS}")
    if isinstance(summary.get("paper_throughput"), list):
        for row in summary["paper_throughput"]:
            print(f"paper profile {row['model']:<22} {row['images_per_s']:>10.1f} images/s ({row['device']}, "
                  f"batch {row['batch']}, {row['size']} px)")
    print(json.dumps(summary))
    return 0 if summary["lightning_ok"] and summary["data_ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
