"""Predicted depth as an input source: which depth run a CNN-RNN run reads, and its cache of predictions.

Run-config keys (``benchmark.inputs.config``): ``depth`` = ``sensor`` (the dataset's rendered or sensor depth,
the quick profile's default) | ``predicted`` (the paper profile's: the paper's "+ Depth" rows read depth
estimated from the single image); ``depth_model`` = a depth run id, or null for the newest FINISHED depth run on
the same dataset. Only the ``_depth`` models read depth; the keys change nothing for the others.

:func:`resolve_depth_run` finds the run (``forscene-bench depth train`` records its runs in the MLflow
experiment ``forscene-bench-depth``, tagged with the dataset checksum) and refuses, with a :class:`ConfigError`
saying what to do, when there is none for this dataset, when the run named was trained on another dataset, or
when it did not finish. It is called before a CNN-RNN run is created, so the run's params record the resolved
``depth_model``.

:class:`PredictedDepthCache` holds the network's prediction for every image of the dataset, at the CNN-RNN's
input size, as the input cache holds the sensor depth: ``<cache root>/predicted-depth/<depth run id>/<H>x<W>/``
with ``depth.npy`` (N_images, H, W) uint16 millimetres (the same scale as ``InputCache.depth``; predictions
clipped to [0.1, 8] m, so no pixel is invalid) and ``index.json`` (format, depth run id, dataset checksum, the
image order of the input cache, the network's input size). The network sees each image at its own input size
(read from the input cache at that size); the prediction is resized to the target size with
``cv2.INTER_LINEAR`` when the two differ (a dense prediction has no invalid pixels to keep apart). Built once,
in a temporary folder renamed into place (``files.atomic.atomic_folder``); rebuilt when the index names another
dataset checksum, run or image order, or the array is corrupt. :func:`with_predicted_depth` gives the data
module an input cache whose ``depth`` is the prediction.

One image (``forscene-bench predict`` of a ``depth=predicted`` network): :func:`network_depth_model` loads the
depth network its run config names (``depth_model``; the checkpoint found by :func:`locate_depth_checkpoint`,
or given), and :meth:`DepthModel.depth_mm` predicts the query image as the cache predicts a dataset image
(resized to the network's input as the input cache resizes it, then :func:`predicted_mm`, the one rule both
use). A depth checkpoint records its ``run_id``; one of another run is refused.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmark.console import log
from benchmark.errors import CheckpointError, ConfigError, DatasetError
from benchmark.files.atomic import atomic_folder, clean_stale_temporaries, safe_component, write_json
from benchmark.inputs.cache import InputCache, resize_rgb
from benchmark.inputs.config import as_size

PREDICTED_FORMAT = "forscene-predicted-depth/1"
DEPTH_SOURCES = ("sensor", "predicted")
TRAIN_HINT = "forscene-bench depth train --data DIR"


_log = log


@dataclass(frozen=True)
class DepthRun:
    """A resolved depth run: its id, the dataset checksum it was trained on, its weights-only checkpoint."""

    run_id: str
    dataset_checksum: str
    checkpoint: Path

    def predicted_cache(self, input_cache, dataset_dir, root=None):
        """:func:`with_predicted_depth` of this run: what the data module reads in place of the sensor depth."""
        return with_predicted_depth(input_cache, self, dataset_dir, root)


def _checkpoint_of(client, run) -> Path:
    """The run's ``checkpoints/depth.ckpt``: in its run folder (tag ``forscene.run_dir``), else downloaded from
    its MLflow artifacts."""
    from benchmark.depth.train import CHECKPOINT_NAME

    run_dir = run.data.tags.get("forscene.run_dir")
    if run_dir and (Path(run_dir) / "checkpoints" / CHECKPOINT_NAME).is_file():
        return Path(run_dir) / "checkpoints" / CHECKPOINT_NAME
    import tempfile

    try:
        local = client.download_artifacts(run.info.run_id, f"checkpoints/{CHECKPOINT_NAME}", tempfile.mkdtemp())
    except Exception as e:  # noqa: BLE001 - MLflow raises many kinds
        raise ConfigError(f"depth_model {run.info.run_id}: its checkpoint is neither in {run_dir} nor in its MLflow "
                          f"artifacts ({str(e).splitlines()[0][:120]}); train another with `{TRAIN_HINT}`") from None
    return Path(local)


def resolve_depth_run(tracking_uri: str, checksum: str, run_id: str | None = None) -> DepthRun:
    """The depth run for a dataset of ``checksum``: ``run_id`` if given (checked), else the newest FINISHED depth
    run tagged with that checksum. ConfigError: none exists, the run is unknown, not a depth run, unfinished, or
    trained on another dataset."""
    from mlflow.tracking import MlflowClient

    from benchmark.depth.train import DEPTH_EXPERIMENT

    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(DEPTH_EXPERIMENT)
    if run_id is not None:
        run_id = str(run_id)
        try:
            run = client.get_run(run_id)
        except Exception:  # noqa: BLE001 - MLflow's "not found" differs by store
            raise ConfigError(f"depth_model {run_id}: no such run in {tracking_uri}; train one with "
                              f"`{TRAIN_HINT}` or leave depth_model unset for the newest") from None
        if run.data.tags.get("forscene.kind") != "depth":
            raise ConfigError(f"depth_model {run_id}: not a depth run (`{TRAIN_HINT}` makes one)")
        trained_on = run.data.tags.get("dataset.checksum", "?")
        if trained_on != checksum:
            raise ConfigError(f"depth_model {run_id} was trained on another dataset (checksum {trained_on[:12]}, this "
                              f"dataset {checksum[:12]}); train one on this dataset with `{TRAIN_HINT}`")
        if run.info.status != "FINISHED":
            raise ConfigError(f"depth_model {run_id}: the run is {run.info.status}, not FINISHED; train one with "
                              f"`{TRAIN_HINT}`")
    else:
        runs = [] if exp is None else client.search_runs(
            [exp.experiment_id], filter_string=f"tags.`forscene.kind` = 'depth' and tags.`dataset.checksum` = "
                                               f"'{checksum}' and attributes.status = 'FINISHED'",
            order_by=["attributes.start_time DESC"], max_results=1)
        if not runs:
            raise ConfigError(f"depth=predicted: no finished depth run on this dataset (checksum {checksum[:12]}) in "
                              f"{tracking_uri}; train one first: `{TRAIN_HINT}` (or use depth=sensor)")
        run = runs[0]
    return DepthRun(run.info.run_id, checksum, _checkpoint_of(client, run))


def predicted_mm(net, rgb: np.ndarray, size, batch_size: int = 64, device=None) -> np.ndarray:
    """The one rule from images to predicted depth, for the cache and for a ``predict`` query: (B, h', w', 3)
    uint8 images at the depth network's input size -> (B, H, W) uint16 mm at ``size`` (the network's metres,
    clipped to [0.1, 8] m, resized with ``cv2.INTER_LINEAR`` when (h', w') differs, rounded to mm)."""
    from benchmark.depth.train import predict_depth_m

    h, w = as_size(size)
    pred = predict_depth_m(net, rgb, batch_size, device)  # (B, h', w') metres, clipped
    if pred.shape[1:] != (h, w):
        import cv2

        pred = np.stack([cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR) for p in pred])
    return np.clip(np.round(pred * 1000.0), 1, 65535).astype(np.uint16)


class PredictedDepthCache:
    """The predicted depth of every image of one dataset at one size, by one depth run (module docstring).

    ``PredictedDepthCache(dataset_dir, size, depth_run, root).ensure(input_cache)`` -> (N_images, H, W) uint16
    memmap in ``input_cache``'s image order. ``root`` defaults to ``<dataset>/cache`` (the input cache's)."""

    def __init__(self, dataset_dir, size, depth_run: DepthRun, root=None):
        self.dataset_dir = Path(dataset_dir)
        self.size = as_size(size)
        self.run = depth_run
        self.root = Path(root) if root is not None else self.dataset_dir / "cache"
        self.folder = self.root / "predicted-depth" / safe_component(depth_run.run_id, "depth_model", ConfigError)
        self.path = self.folder / f"{self.size[0]}x{self.size[1]}"

    def _index(self) -> dict | None:
        try:
            index = json.loads((self.path / "index.json").read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        return index if isinstance(index, dict) else None

    def _open(self, images: list[str]) -> np.ndarray | None:
        """The built array if the index matches (format, run, checksum, images) and the array is whole; else None."""
        index = self._index()
        if not index or index.get("format") != PREDICTED_FORMAT or index.get("depth_run") != self.run.run_id \
                or index.get("dataset_checksum") != self.run.dataset_checksum or index.get("images") != images:
            return None
        try:
            depth = np.load(self.path / "depth.npy", mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError):
            return None
        if depth.dtype != np.uint16 or depth.shape != (len(images), *self.size):
            return None
        return depth

    def ensure(self, input_cache, workers: int | None = None) -> np.ndarray:
        """Build if missing, stale or corrupt, then open: (N_images, H, W) uint16 mm in ``input_cache``'s order
        (``input_cache``: the opened InputCache of this dataset at this size)."""

        images = sorted(input_cache.image_index, key=input_cache.image_index.get)  # the input cache's row order
        depth = self._open(images)
        if depth is not None:
            return depth
        clean_stale_temporaries(self.folder)
        import torch

        from benchmark.depth.train import load_depth_checkpoint

        net, meta = load_depth_checkpoint(self.run.checkpoint)
        if meta.get("dataset_checksum") != self.run.dataset_checksum:
            raise ConfigError(f"{self.run.checkpoint}: the depth checkpoint was trained on another dataset "
                              f"(checksum {str(meta.get('dataset_checksum'))[:12]}, this dataset "
                              f"{self.run.dataset_checksum[:12]}); train one with `{TRAIN_HINT}`")
        _check_recorded_run(meta, self.run.run_id, self.run.checkpoint)
        model_size = tuple(int(v) for v in meta.get("input_size", self.size))
        source = input_cache if model_size == tuple(self.size) else InputCache(
            self.dataset_dir, model_size, input_cache.root, workers).ensure(checksum=self.run.dataset_checksum)
        missing = sorted(set(images) - set(source.image_index))
        if missing:
            raise DatasetError(f"{source.path}: input cache lacks {len(missing)} images, e.g. {missing[:3]}")
        rows = np.array([source.image_index[p] for p in images], dtype=np.int64)
        device = "cuda" if torch.cuda.is_available() else "cpu"
        net = net.to(device)
        h, w = self.size
        _log(f"predicting depth with depth run {self.run.run_id} for {len(images)} images at "
            f"{model_size[0]}x{model_size[1]} -> {self.path}")
        with atomic_folder(self.path, overwrite=True) as tmp:
            out = np.lib.format.open_memmap(tmp / "depth.npy", mode="w+", dtype=np.uint16, shape=(len(images), h, w))
            batch = 64
            for i in range(0, len(rows), batch):
                part = rows[i:i + batch]
                order = np.argsort(part)
                rgb = np.empty((len(part), *source.rgb.shape[1:]), dtype=np.uint8)
                rgb[order] = source.rgb[part[order]]
                out[i:i + len(part)] = predicted_mm(net, rgb, (h, w), batch, device)  # (B, H, W) uint16 mm
            out.flush()
            del out  # closed before the folder is renamed
            write_json(tmp / "index.json", {
                "format": PREDICTED_FORMAT, "depth_run": self.run.run_id, "dataset_checksum": self.run.dataset_checksum,
                "checkpoint": str(self.run.checkpoint), "model_input_size": list(model_size), "size": [h, w],
                "depth_unit": "mm", "resize": "cv2.INTER_LINEAR" if model_size != (h, w) else "none",
                "images": images})
        depth = self._open(images)
        if depth is None:
            raise DatasetError(f"{self.path}: the predicted-depth cache just written does not read back; delete it")
        return depth


def with_predicted_depth(input_cache, depth_run: DepthRun, dataset_dir, root=None):
    """A shallow copy of the opened ``input_cache`` whose ``depth`` is ``depth_run``'s prediction (built once);
    the data module's splits read it exactly as they read sensor depth."""
    depth = PredictedDepthCache(dataset_dir, input_cache.size, depth_run, root if root is not None
                                else input_cache.root).ensure(input_cache)
    view = copy.copy(input_cache)
    view.depth = depth
    view.depth_source = f"predicted:{depth_run.run_id}"
    return view


# ------------------------------------------------------------------------------ one image (``predict``)


def _check_recorded_run(meta: dict, run_id: str, checkpoint) -> None:
    """CheckpointError when the depth checkpoint names another run than ``run_id`` (checkpoints written before
    ``run_id`` was recorded are taken as they are)."""
    recorded = meta.get("run_id")
    if recorded is not None and str(recorded) != str(run_id):
        raise CheckpointError(f"{checkpoint}: a checkpoint of depth run {recorded}, not of depth_model {run_id}")


@dataclass
class DepthModel:
    """A depth run's network, loaded to predict the depth of one image at a time (``forscene-bench predict``)."""

    run_id: str
    checkpoint: Path
    net: object  # benchmark.depth.model.DepthNet, eval mode, CPU
    input_size: tuple[int, int]  # the network's input (H, W): the input cache size it was trained at
    dataset_checksum: str | None

    def depth_mm(self, rgb: np.ndarray, size) -> np.ndarray:
        """(h, w, 3) uint8 source image -> (H, W) uint16 mm at ``size``: the number the predicted-depth cache holds
        for that image (resized to the network's input as the input cache resizes it, ``cv2.INTER_AREA``,
        predicted, then :func:`predicted_mm`)."""

        return predicted_mm(self.net, resize_rgb(rgb, self.input_size)[None], size)[0]


def load_depth_model(run_id: str, checkpoint) -> DepthModel:
    """The depth network of ``run_id`` from its ``depth.ckpt``; CheckpointError naming the file if it is missing,
    unreadable, or another run's."""
    from benchmark.depth.train import load_depth_checkpoint

    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise CheckpointError(f"depth_model {run_id}: its depth checkpoint {checkpoint} is missing (the network was "
                              f"trained on that depth run's predictions and reads them)")
    net, meta = load_depth_checkpoint(checkpoint)
    _check_recorded_run(meta, run_id, checkpoint)
    size = tuple(int(v) for v in meta["input_size"])
    return DepthModel(str(run_id), checkpoint, net, size, meta.get("dataset_checksum"))


def _sqlite_file(uri: str) -> Path | None:
    return Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None


def locate_depth_checkpoint(run_id: str, *, runs_dirs=(), tracking_uri: str | None = None) -> Path:
    """The ``depth.ckpt`` of depth run ``run_id``: ``<runs dir>/<run_id>/checkpoints/depth.ckpt`` in the first of
    ``runs_dirs`` that has it (where ``depth train`` writes it), else the run's own (its ``forscene.run_dir`` tag,
    or its MLflow artifact) in the store ``tracking_uri`` when that store exists (a SQLite file that is not there
    is not created). CheckpointError naming every place looked at otherwise."""
    from benchmark.depth.train import CHECKPOINT_NAME

    safe_component(run_id, "depth_model", ConfigError)
    looked = []
    for folder in runs_dirs:
        path = Path(folder) / run_id / "checkpoints" / CHECKPOINT_NAME
        if path.is_file():
            return path
        looked.append(str(path))
    if tracking_uri:
        db = _sqlite_file(tracking_uri)
        if db is not None and not db.is_file():
            looked.append(f"the tracking store {tracking_uri} (no such file)")
        else:
            from mlflow.tracking import MlflowClient

            client = MlflowClient(tracking_uri=tracking_uri)
            try:
                run = client.get_run(run_id)
            except Exception:  # noqa: BLE001 - MLflow's "not found" differs by store
                looked.append(f"the tracking store {tracking_uri} (no such run)")
            else:
                try:
                    return _checkpoint_of(client, run)
                except ConfigError as e:
                    looked.append(f"the tracking store {tracking_uri} ({e})")
    raise CheckpointError(f"depth_model {run_id}: the depth run's checkpoint ({CHECKPOINT_NAME}) is missing: looked in "
                          f"{'; '.join(looked) or 'nowhere'}")


def network_depth_model(config, *, checkpoint=None, runs_dirs=(), tracking_uri: str | None = None) -> DepthModel:
    """The depth network a network's run read with ``depth=predicted`` (``config``: its run config, which records
    the resolved ``depth_model``): ``checkpoint`` if given, else :func:`locate_depth_checkpoint`."""
    run_id = getattr(config, "depth_model", None)
    if run_id is None:
        raise CheckpointError(f"the {config.model} network was trained with depth=predicted but its config names no "
                              "depth_model (the depth run whose predictions it read)")
    run_id = str(run_id)
    if checkpoint is None:
        checkpoint = locate_depth_checkpoint(run_id, runs_dirs=runs_dirs, tracking_uri=tracking_uri)
    return load_depth_model(run_id, checkpoint)
