"""``forscene-bench depth train``: train the depth network on a dataset's training images, test it, track it.

Order of work: check the config and the tracking URI -> read (and verify) the dataset -> build the input cache
at the depth network's input size (``benchmark.inputs.cache.InputCache``: the same decoded, resized images and
uint16-mm depth the CNN-RNNs read) -> split the images: the distinct images of the ``train`` pushes are the
training images, those of ``val`` / ``test`` pushes (minus any training image) the validation / test images
-> start an MLflow run in the experiment ``forscene-bench-depth`` -> fit (:class:`DepthRecipe`, Eigen et al.'s
scale-invariant loss with ``si_lambda``, AdamW with a geometric learning-rate decay, mirror augmentation) to
``max_steps`` -> save the weights-only checkpoint ``runs/<run_id>/checkpoints/depth.ckpt`` -> predict the test
images and score them (:func:`benchmark.depth.metrics.depth_metrics`) beside a floor: every pixel at the
training images' median depth -> log metrics, the figure and the checkpoint.

The run records (experiment ``forscene-bench-depth``):

* params: the flat :class:`benchmark.depth.config.DepthConfig`, ``n_train_images``, ``n_val_images``,
  ``n_test_images``, ``n_parameters``;
* tags: ``forscene.kind`` = ``depth``, ``forscene.model`` = ``depth_resnet18``, ``forscene.profile``, ``seed``,
  ``dataset.checksum`` (what ``depth_model`` resolution matches on), ``dataset.format_version``,
  ``dataset.path``, ``dataset.source``, ``package.version``, ``git.commit``, ``forscene.run_dir``, ``hardware``;
* metrics: ``train/loss`` (mean over each ``log_every_n_steps`` window: the loss curve) and ``lr``; ``val/loss``
  and ``val/<metric>`` after each validation; ``test/<metric>`` and ``floor/median/<metric>`` at the end
  (abs_rel, sq_rel, rmse, rmse_log, delta_1, delta_2, delta_3, n_pixels), ``global_step``, ``wall_s``;
* artifacts: ``config.yaml``, ``checkpoints/depth.ckpt``, ``metrics/test_depth_metrics.json``,
  ``figures/depth_test.png`` (test images: image, true depth, predicted depth).

The checkpoint is ``torch.save`` of plain data and tensors (``torch.load(weights_only=True)`` reads it):
``format``, ``config`` (the flat config), ``dataset_checksum``, ``input_size`` [H, W], ``run_id`` (the MLflow run
that wrote it; absent from checkpoints written before it was added), ``state_dict`` (the
:class:`benchmark.depth.model.DepthNet`'s).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch

from benchmark import __version__
from benchmark.console import log, quiet_backends
from benchmark.data.format import load_manifest, load_pushes
from benchmark.data.verify import verify_dataset
from benchmark.depth.config import DepthConfig, check_depth_config
from benchmark.depth.loss import scale_invariant_loss
from benchmark.depth.metrics import METRIC_KEYS, DepthMetricSums
from benchmark.depth.model import (
    ARCH,
    DEPTH_MAX_M,
    DEPTH_MIN_M,
    DepthNet,
    normalise_rgb,
)
from benchmark.errors import CheckpointError, DatasetError
from benchmark.files.atomic import atomic_path, write_json, write_text
from benchmark.inputs.cache import InputCache
from benchmark.inputs.sampler import EpochBatches
from benchmark.signals import Interrupted
from benchmark.tracking import Tracker, check_tracking_uri, git_commit, hardware, resolve_tracking_uri

DEPTH_EXPERIMENT = "forscene-bench-depth"
CHECKPOINT_FORMAT = "forscene-depth-checkpoint/1"
CHECKPOINT_NAME = "depth.ckpt"
DEFAULT_DATA = Path("data") / "forscene-procedural"  # as benchmark.train.prepare.DEFAULT_DATA (not built here)


# ------------------------------------------------------------------------------------------------ images


def split_images(table, image_index: dict[str, int]) -> dict[str, np.ndarray]:
    """{split: (N_split,) int64 sorted input-cache rows of its distinct images}. An image holding a training push
    is a training image only (never validation or test); one of a validation push is never a test image."""
    paths = {s: set(table.loc[table["split"] == s, "rgb_path"]) for s in ("train", "val", "test")}
    paths["val"] -= paths["train"]
    paths["test"] -= paths["train"] | paths["val"]
    return {s: np.array(sorted(image_index[p] for p in ps), dtype=np.int64) for s, ps in paths.items()}


class DepthImages(torch.utils.data.Dataset):
    """Images of one split over an input cache; a list of rows, or (B, 2) (row, mirror) pairs as
    :class:`benchmark.inputs.datamodule.EpochBatches` yields them, gives one batch: ``rgb`` (B, H, W, 3)
    uint8, ``depth`` (B, H, W) int32 mm (0: invalid), ``image`` (B,) int64 cache rows."""

    def __init__(self, rgb: np.ndarray, depth: np.ndarray, rows: np.ndarray):
        self.rgb, self.depth, self.rows = rgb, depth, np.asarray(rows, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitems__(self, items) -> dict[str, torch.Tensor]:
        items = np.asarray(items, dtype=np.int64)
        mirror = items[:, 1].astype(bool) if items.ndim == 2 else np.zeros(len(items), dtype=bool)
        rows = self.rows[items[:, 0] if items.ndim == 2 else items]
        order = np.argsort(rows, kind="stable")  # memmap reads in file order
        rgb = np.empty((len(rows),) + self.rgb.shape[1:], dtype=np.uint8)
        depth = np.empty((len(rows),) + self.depth.shape[1:], dtype=np.int32)
        rgb[order] = self.rgb[rows[order]]
        depth[order] = self.depth[rows[order]]
        rgb[mirror] = rgb[mirror][:, :, ::-1]  # along W, image and depth together
        depth[mirror] = depth[mirror][:, :, ::-1]
        return {"rgb": torch.from_numpy(rgb), "depth": torch.from_numpy(depth), "image": torch.from_numpy(rows)}


def _keep(batch):
    return batch


class DepthDataModule(pl.LightningDataModule):
    """The training / validation / test images of one input cache (split by :func:`split_images`)."""

    def __init__(self, rgb: np.ndarray, depth: np.ndarray, rows: dict[str, np.ndarray], config: DepthConfig):
        super().__init__()
        self.config = config
        self.images = {s: DepthImages(rgb, depth, r) for s, r in rows.items()}

    def _loader(self, split: str, train: bool):
        c = self.config
        batches = EpochBatches(len(self.images[split]), c.batch_size if train else c.eval_batch_size, shuffle=train,
                               seed=c.seed, mirror=train and c.hflip)
        return torch.utils.data.DataLoader(self.images[split], batch_sampler=batches, collate_fn=_keep, num_workers=0)

    def train_dataloader(self):
        return self._loader("train", True)

    def val_dataloader(self):
        return self._loader("val", False)


def batch_targets(batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A :class:`DepthImages` batch (on device) -> (rgb (B, 3, H, W) normalised, depth (B, H, W) metres,
    valid (B, H, W) bool: depth > 0)."""
    depth_mm = batch["depth"]
    return normalise_rgb(batch["rgb"]), depth_mm.float() / 1000.0, depth_mm > 0


# ------------------------------------------------------------------------------------------------ recipe


class DepthRecipe(pl.LightningModule):
    """Eigen et al.'s scale-invariant loss on log depth (valid pixels), AdamW, geometric learning-rate decay;
    validation: the same loss and the depth metrics of the clipped prediction."""

    def __init__(self, net: DepthNet, config: DepthConfig):
        super().__init__()
        self.net, self.config = net, config
        self.val_metrics: dict[str, float] = {}
        self._val = DepthMetricSums()
        self._val_loss: list[tuple[float, int]] = []  # (batch loss, images) per validation batch

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.net(rgb)  # (B, H, W) log metres

    def training_step(self, batch, batch_idx):
        rgb, depth, valid = batch_targets(batch)
        loss = scale_invariant_loss(self(rgb), depth, valid, self.config.si_lambda)
        self.log("train/loss", loss, on_step=True, on_epoch=False, prog_bar=True, batch_size=len(rgb))
        return loss

    def validation_step(self, batch, batch_idx):
        rgb, depth, valid = batch_targets(batch)
        log_pred = self(rgb)
        self._val_loss.append((float(scale_invariant_loss(log_pred, depth, valid, self.config.si_lambda)), len(rgb)))
        self._val.update(log_pred.exp().clamp(DEPTH_MIN_M, DEPTH_MAX_M).float().cpu().numpy(), depth.cpu().numpy(),
                         valid.cpu().numpy())

    def on_validation_epoch_end(self) -> None:
        if not self._val_loss:
            return
        metrics = self._val.result()
        loss = sum(v * n for v, n in self._val_loss) / sum(n for _, n in self._val_loss)  # image-weighted mean
        self.val_metrics = {"val/loss": loss,
                            **{f"val/{k}": metrics[k] for k in METRIC_KEYS}}
        self._val, self._val_loss = DepthMetricSums(), []
        self.log_dict(self.val_metrics)

    def configure_optimizers(self):
        c = self.config
        opt = torch.optim.AdamW(self.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        ratio, steps = c.lr_final / c.lr, max(1, c.max_steps)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: ratio ** (min(s, steps) / steps))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}


class LossCurve(pl.Callback):
    """The training loss curve into MLflow: the mean of every ``every`` steps' losses at the window's last step,
    with the learning rate; the validation numbers after each validation."""

    def __init__(self, tracker, every: int):
        self.tracker, self.every = tracker, every
        self._window: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        self._window.append(float(loss))
        step = trainer.global_step
        if step % self.every == 0 or step >= trainer.max_steps:
            self.tracker.log_metrics({"train/loss": float(np.mean(self._window)),
                                      "lr": trainer.optimizers[0].param_groups[0]["lr"]}, step=step)
            self._window = []

    def on_validation_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking and pl_module.val_metrics:
            self.tracker.log_metrics(pl_module.val_metrics, step=trainer.global_step)


# ------------------------------------------------------------------------------------------- predictions


@torch.no_grad()
def predict_depth_m(net: DepthNet, rgb: np.ndarray, batch_size: int = 64, device=None) -> np.ndarray:
    """(N, H, W, 3) uint8 images (a memmap is fine) -> (N, H, W) float32 metres, clipped to
    [DEPTH_MIN_M, DEPTH_MAX_M], batch by batch in eval mode."""
    device = torch.device(device) if device is not None else next(net.parameters()).device
    was_training = net.training
    net.eval()
    out = np.empty(rgb.shape[:3], dtype=np.float32)
    for i in range(0, len(rgb), batch_size):
        x = torch.from_numpy(np.ascontiguousarray(rgb[i:i + batch_size])).to(device)
        out[i:i + batch_size] = net.predict_m(normalise_rgb(x)).float().cpu().numpy()
    net.train(was_training)
    return out


def save_depth_checkpoint(path, net: DepthNet, config: DepthConfig, checksum: str, run_id: str | None = None) -> Path:
    """The weights-only checkpoint (module docstring), written atomically; ``run_id``: the depth run's."""

    state = {"format": CHECKPOINT_FORMAT, "config": config.to_dict(), "dataset_checksum": checksum,
             "input_size": list(config.size), "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}}
    if run_id is not None:
        state["run_id"] = str(run_id)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
    return Path(path)


def load_depth_checkpoint(path) -> tuple[DepthNet, dict]:
    """A ``depth.ckpt`` -> (DepthNet in eval mode on the CPU, the checkpoint's other fields); CheckpointError
    naming the file if it is missing, unreadable, carries code, or is not a depth checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: depth checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - zip, pickle, torch: all "not a weights-only checkpoint"
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path}: not a readable weights-only depth checkpoint ({first[:200]})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT or "state_dict" not in ckpt:
        raise CheckpointError(f"{path}: not a depth checkpoint written by `forscene-bench depth train`")
    config = DepthConfig.from_dict(ckpt.get("config", {}), f"{path}: config")
    net = DepthNet(pretrained="none", width=config.decoder_width)
    try:
        net.load_state_dict(ckpt["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the depth network ({str(e)[:200]})") from None
    return net.eval(), {k: v for k, v in ckpt.items() if k != "state_dict"}


def depth_figure(rgb: np.ndarray, true_m: np.ndarray, pred_m: np.ndarray, titles: list[str], out) -> Path:
    """One row per image: the image, its true depth, its predicted depth (one colour scale per row, 0 m to the
    row's largest depth; invalid true depth black), written atomically as PNG."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    n = len(rgb)
    fig, axes = plt.subplots(n, 3, figsize=(7.5, 2.5 * n + 0.4), squeeze=False)
    cmap = plt.get_cmap("viridis").with_extremes(bad="black")  # invalid (masked) true depth in black
    for i in range(n):
        top = float(max(true_m[i].max(), pred_m[i].max(), 1e-3))
        axes[i, 0].imshow(rgb[i])
        axes[i, 1].imshow(np.ma.masked_where(true_m[i] <= 0, true_m[i]), cmap=cmap, vmin=0.0, vmax=top)
        im = axes[i, 2].imshow(pred_m[i], cmap=cmap, vmin=0.0, vmax=top)
        fig.colorbar(im, ax=axes[i, 2], fraction=0.046, pad=0.04, label="m")
        axes[i, 0].set_ylabel(titles[i], fontsize=7)
        for j, name in enumerate(("image", "true depth", "predicted depth")):
            axes[i, j].set_xticks([])
            axes[i, j].set_yticks([])
            if i == 0:
                axes[i, j].set_title(name, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return out


# ---------------------------------------------------------------------------------------------- the run


@dataclass
class DepthResult:
    run_id: str
    run_dir: Path
    tracking_uri: str
    config: DepthConfig
    metrics: dict  # test metrics of the network (depth_metrics keys)
    floor: dict  # test metrics of the median-depth floor
    global_step: int
    wall_s: float
    checkpoint: Path


def _provenance(config: DepthConfig, manifest: dict, data: Path, run_dir: Path) -> dict:
    return {"dataset.format_version": manifest["format_version"], "dataset.path": str(data.resolve()),
            "dataset.source": manifest.get("source", ""), "package.version": __version__,
            "git.commit": str(git_commit()), "forscene.run_dir": str(run_dir.resolve()), **hardware()}


def train_depth(config: DepthConfig, *, tracking_uri: str | None = None, runs_dir="runs", progress: bool = True,
                callbacks=(), trainer_overrides: dict | None = None) -> DepthResult:
    """Train, test and track one depth run (module docstring). ``callbacks`` / ``trainer_overrides`` go to the
    Lightning Trainer."""
    t0 = time.perf_counter()

    quiet_backends()
    check_depth_config(config)
    runs_dir = Path(runs_dir)
    uri = resolve_tracking_uri(tracking_uri, runs_dir)
    check_tracking_uri(uri, runs_dir)
    data = Path(config.data) if config.data is not None else DEFAULT_DATA
    manifest = verify_dataset(data) if config.verify else load_manifest(data)
    checksum = manifest["checksum"]
    table = load_pushes(data)
    images = split_images(table, {p: i for i, p in enumerate(sorted(set(table["rgb_path"])))})
    for split in ("train", "test"):  # before the input cache is built: a refused dataset is left as it was
        if len(images[split]) == 0:
            raise DatasetError(f"{data}: no {split} images (the depth network is trained on the train split's images "
                               "and tested on the test split's)")
    cache = InputCache(data, config.size).ensure(table, checksum)
    rows = split_images(table, cache.image_index)
    if uri.startswith("sqlite:///"):
        Path(uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
    tracker = Tracker(uri, experiment=DEPTH_EXPERIMENT)
    run_id = tracker.start(run_name=f"depth-{config.profile}-s{config.seed}",
                           tags={"forscene.kind": "depth", "forscene.model": ARCH, "forscene.profile": config.profile,
                                 "seed": config.seed, "dataset.checksum": checksum})
    config.data = str(data)
    run_dir = runs_dir / run_id
    log(f"MLflow run {run_id} ({uri}, experiment {DEPTH_EXPERIMENT}); run folder {run_dir}")
    status = "FAILED"
    try:
        import yaml

        run_dir.mkdir(parents=True, exist_ok=True)
        write_text(run_dir / "config.yaml", yaml.safe_dump(config.to_dict(), sort_keys=False))
        pl.seed_everything(config.seed, workers=True, verbose=False)
        if config.threads:
            torch.set_num_threads(config.threads)
        net = DepthNet(config.pretrained, config.decoder_width)
        train_depth_mm = np.asarray(cache.depth[rows["train"]])  # (N_train, H, W) uint16
        median_m = float(np.median(train_depth_mm[train_depth_mm > 0])) / 1000.0
        net.set_log_depth_bias(np.log(median_m))
        n_params = sum(p.numel() for p in net.parameters())
        tracker.log_params({**{k: str(v) for k, v in config.to_dict().items()},
                            **{f"n_{s}_images": len(r) for s, r in rows.items()}, "n_parameters": n_params})
        tracker.set_tags(_provenance(config, manifest, data, run_dir))
        tracker.log_artifact(run_dir / "config.yaml")

        recipe = DepthRecipe(net, config)
        dm = DepthDataModule(cache.rgb, cache.depth, rows, config)
        from benchmark.train.progress import progress_callbacks

        bar, progress_cbs = progress_callbacks(progress)
        has_val = len(rows["val"]) > 0
        trainer = pl.Trainer(**{
            "max_steps": config.max_steps, "max_epochs": -1, "accelerator": config.accelerator, "devices": 1,
            "precision": config.precision, "logger": False, "enable_checkpointing": False,
            "enable_progress_bar": bar, "enable_model_summary": False, "num_sanity_val_steps": 0,
            "check_val_every_n_epoch": config.val_every_n_epochs, "limit_val_batches": None if has_val else 0,
            "deterministic": "warn", "default_root_dir": str(run_dir),
            "callbacks": [*progress_cbs, LossCurve(tracker, config.log_every_n_steps), *callbacks],
            **(trainer_overrides or {})})
        log(f"training the depth network ({n_params:,} parameters) for {config.max_steps} steps on "
            f"{len(rows['train'])} training images at {config.size[0]}x{config.size[1]} "
            f"(scale-invariant loss, lambda {config.si_lambda:g}; median training depth {median_m:.2f} m)")
        trainer.fit(recipe, datamodule=dm)
        step = int(trainer.global_step)
        ckpt = save_depth_checkpoint(run_dir / "checkpoints" / CHECKPOINT_NAME, net, config, checksum, run_id)

        test = rows["test"]
        model_sums, floor_sums = DepthMetricSums(), DepthMetricSums()
        floor_m = float(np.clip(median_m, DEPTH_MIN_M, DEPTH_MAX_M))
        for i in range(0, len(test), config.eval_batch_size):  # batch by batch: a large test split never in memory
            part = test[i:i + config.eval_batch_size]
            true_m = np.asarray(cache.depth[part]).astype(np.float32) / 1000.0  # (B, H, W), 0: invalid
            model_sums.update(predict_depth_m(net, cache.rgb[part], config.eval_batch_size), true_m)
            floor_sums.update(np.full_like(true_m, floor_m), true_m)
        metrics, floor = model_sums.result(), floor_sums.result()
        tracker.log_metrics({f"test/{k}": v for k, v in metrics.items()}, step=step)
        tracker.log_metrics({f"floor/median/{k}": v for k, v in floor.items()}, step=step)
        metrics_path = write_json(run_dir / "metrics" / "test_depth_metrics.json",
                                  {"model": metrics, "floor_median": floor, "median_training_depth_m": median_m,
                                   "evaluated": "test images, pixels with true depth > 0, pooled; predictions "
                                                f"clipped to [{DEPTH_MIN_M}, {DEPTH_MAX_M}] m"})
        artifacts = [(ckpt, "checkpoints"), (metrics_path, "metrics")]
        if config.figure_images:
            pick = test[np.linspace(0, len(test) - 1, min(config.figure_images, len(test))).round().astype(int)]
            names = {i: p for p, i in cache.image_index.items()}
            rgb = np.asarray(cache.rgb[pick])
            fig = depth_figure(rgb, np.asarray(cache.depth[pick]).astype(np.float32) / 1000.0,
                               predict_depth_m(net, rgb, config.eval_batch_size),
                               [Path(names[int(i)]).parent.name for i in pick], run_dir / "figures" / "depth_test.png")
            artifacts.append((fig, "figures"))
        for path, folder in artifacts:
            tracker.log_artifact(path, folder)
        wall = time.perf_counter() - t0
        tracker.log_metrics({"global_step": step, "wall_s": wall}, step=step)
        status = "FINISHED"
        return DepthResult(run_id, run_dir, uri, config, metrics, floor, step, wall, ckpt)
    except (KeyboardInterrupt, Interrupted):
        status = "KILLED"
        raise
    finally:
        tracker.end(status)
