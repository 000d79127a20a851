"""Batches: the raw batch a loader delivers, its mirror image, and the model inputs made from it on device.

A raw batch (dict of CPU tensors, built only by :func:`raw_batch`, for a split's rows by
:class:`benchmark.inputs.datamodule.PushSplit` and for one ``predict`` query by :func:`query_batch`):
``rgb`` (B, H, W, 3) uint8 at the model input size, ``depth`` (B, H, W) int32 mm (with depth only), ``box``
(B, 4) float32 source pixels, ``impact`` (B, 2) float32 (u, v) source pixels, ``azimuth`` (degrees) and
``impulse`` (|J|, N s) (B,) float32, ``src_hw`` (B, 2) int64 (each row's own source size), and where known ``labels``
(B, 6) int64, ``velocities`` (B, 6, 3) float32 (the six sampled centre-of-mass velocities, m/s, world frame:
the push table's ``velocities`` column, what the regression baseline is trained on) and ``row`` (B,) int64
(the row in the split's table), ``category`` (B,) int64 (the pushed object's index in
``benchmark.scenes.categories.PUSHED_CATEGORIES``, -1 for another name: a training target of auxiliary tasks,
never a model input).

:func:`make_model_inputs` turns it into what a model sees (paper, "Model architecture"; docs/conventions.md,
"Force image"):

* ``image`` (B, 4|5, H, W) float32: RGB normalised with the ImageNet mean / std, then the mask channel M (the
  query object's 2D box, Gaussian-blurred, sigma ``force_image.MASK_SIGMA_PX`` = 10 px at source resolution,
  values in [0, 1]), then for the ``_depth`` models the depth channel ``(clip(d, 0, 8 m) / 8 m - 0.5) / 0.25``
  with invalid depth (0) kept at 0 m;
* ``force_image`` (B, 3, H, W) float32 in [0, 1]: the Gaussian blob (sigma 5 px at source resolution) at the
  impact pixel, coloured by the force colour wheel (``benchmark.inputs.force_image``).

* ``force_vector`` (B, 9) float32: the same push as numbers, for models that read the force directly (the
  paper's four read only the force image): ``cos phi, sin phi``, the impulse on the force image's log scale
  ``(saturation - S_MIN) / (1 - S_MIN)`` in [0, 1], the impact pixel ``(u + 0.5) / W - 0.5, (v + 0.5) / H - 0.5``
  and the box ``x0 / W - 0.5, y0 / H - 0.5, x1 / W - 0.5, y1 / H - 0.5`` (W, H: the row's source size).

Force images and masks are made for the whole batch at once on the batch's device, after transfer, so they
cost neither disk nor loader time.
"""

from __future__ import annotations

import numpy as np
import torch

from benchmark.inputs.cache import resize_depth, resize_rgb
from benchmark.inputs.force_image import (
    FORCE_SIGMA_PX,
    SATURATION_MIN,
    box_masks_torch,
    force_images_torch,
    impulse_saturation,
)
from benchmark.labels.directions import STOP

IMAGENET_MEAN = (0.485, 0.456, 0.406)  # RGB normalisation of the image tower input (torchvision's)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEPTH_MAX_M = 8.0  # depth is clamped at 8 m (docs/conventions.md, "SUN RGB-D on disk") before scaling to [0, 1]
DEPTH_CENTRE, DEPTH_SCALE = 0.5, 0.25  # depth channel = (d / 8 m - centre) / scale


def raw_batch(rgb, box, impact, azimuth, impulse, src_hw, depth=None, labels=None, rows=None,
              mirror=None, velocities=None, category=None) -> dict[str, torch.Tensor]:
    """Arrays of B pushes (numpy, any numeric dtype) -> the raw batch of the module docstring.

    ``rgb`` (B, H, W, 3) uint8 and ``depth`` (B, H, W) uint16 mm are already at the model input size;
    ``mirror`` (B,) bool: rows to mirror left-right (:func:`mirror_`), None: none; ``velocities`` (B, 6, 3) m/s;
    ``category`` (B,) the pushed object's index in ``PUSHED_CATEGORIES`` (-1: unknown), a training target only.
    """
    batch = {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb, dtype=np.uint8)),
        "box": torch.from_numpy(np.asarray(box, dtype=np.float32).reshape(-1, 4)),
        "impact": torch.from_numpy(np.asarray(impact, dtype=np.float32).reshape(-1, 2)),
        "azimuth": torch.from_numpy(np.asarray(azimuth, dtype=np.float32).reshape(-1)),
        "impulse": torch.from_numpy(np.asarray(impulse, dtype=np.float32).reshape(-1)),
        "src_hw": torch.from_numpy(np.asarray(src_hw, dtype=np.int64).reshape(-1, 2)),
    }
    if labels is not None:
        batch["labels"] = torch.from_numpy(np.asarray(labels, dtype=np.int64))
    if rows is not None:
        batch["row"] = torch.from_numpy(np.asarray(rows, dtype=np.int64))
    if category is not None:
        batch["category"] = torch.from_numpy(np.asarray(category, dtype=np.int64).reshape(-1))
    if velocities is not None:
        batch["velocities"] = torch.from_numpy(np.array(velocities, dtype=np.float32).reshape(len(batch["box"]), -1, 3))
    if depth is not None:
        batch["depth"] = torch.from_numpy(np.asarray(depth).astype(np.int32))  # torch has no uint16 arithmetic
    if mirror is not None:
        mirror_(batch, torch.from_numpy(np.asarray(mirror, dtype=bool)))
    return batch


def query_batch(rgb: np.ndarray, box, point, azimuth: float, impulse: float, size,
                depth: np.ndarray | None = None) -> dict[str, torch.Tensor]:
    """One query (``predict``) at source resolution -> a raw batch of one row, resized as the cache does."""
    src_h, src_w = rgb.shape[:2]
    return raw_batch(resize_rgb(rgb, size)[None], [box], [point], [azimuth], [impulse], [[src_h, src_w]],
                     depth=None if depth is None else resize_depth(depth, size)[None])


# direction class -> its mirror image under x -> -x: azimuth phi -> 180 - phi (0 right <-> 4 left, 2 away and
# 6 toward stay), the same for the downward ring, down and stop stay
MIRRORED_CLASS = np.array([(4 - k) % 8 for k in range(8)] + [8 + (4 - k) % 8 for k in range(8)] + [16, STOP])


def mirror_(batch: dict[str, torch.Tensor], flip: torch.Tensor) -> None:
    """Mirror the rows ``flip`` (B,) bool of a raw batch left-right, in place: the image (and depth), the box,
    the impact pixel, the force azimuth (phi -> 180 - phi), the labels and the velocities (x -> -x).

    The mirrored push is the same physics seen in a mirror: with a camera whose principal point is centred
    (the procedural renderer's; SUN RGB-D's nearly) the image of the world reflected in the camera's x = 0
    plane is the image flipped, and rigid-body physics under gravity along -z is symmetric under x -> -x.
    """
    if not bool(flip.any()):
        return
    width = batch["src_hw"][flip, 1].to(torch.float32)  # (F,) source widths
    batch["rgb"][flip] = batch["rgb"][flip].flip(2)  # (F, H, W, 3) along W
    if "depth" in batch:
        batch["depth"][flip] = batch["depth"][flip].flip(2)
    box = batch["box"][flip]
    batch["box"][flip] = torch.stack([width - box[:, 2], box[:, 1], width - box[:, 0], box[:, 3]], dim=1)
    batch["impact"][flip, 0] = width - 1 - batch["impact"][flip, 0]  # pixel u -> W - 1 - u
    batch["azimuth"][flip] = torch.remainder(180.0 - batch["azimuth"][flip], 360.0)
    if "labels" in batch:
        batch["labels"][flip] = torch.from_numpy(MIRRORED_CLASS)[batch["labels"][flip]]
    if "velocities" in batch:
        batch["velocities"][flip, :, 0] = -batch["velocities"][flip, :, 0]  # (F, 6) x components


def mirrored_model_inputs(raw: dict[str, torch.Tensor], depth: bool, force_sigma_min_px: float = 0.0
                          ) -> dict[str, torch.Tensor]:
    """The model inputs (``image``, ``force_image``, ``force_vector``) of every push of the raw batch ``raw`` seen in
    a mirror (:func:`mirror_` on a copy; ``raw`` is left as it is): what ``eval_mirror`` evaluates beside the push."""
    keys = ("rgb", "depth", "box", "impact", "azimuth", "impulse", "src_hw")
    flipped = {k: raw[k].clone() for k in keys if k in raw}
    mirror_(flipped, torch.ones(len(flipped["rgb"]), dtype=torch.bool, device=flipped["rgb"].device))
    out = make_model_inputs(flipped, depth, force_sigma_min_px)
    return {k: out[k] for k in ("image", "force_image", "force_vector")}


# ------------------------------------------------------------------------------------ batch -> model input


def force_sigma_source_px(src_hw: tuple[int, int], out_hw: tuple[int, int], min_out_px: float = 0.0) -> float:
    """The force blob's sigma in source pixels: the 5 px of docs/conventions.md, "Force image", widened if asked
    so that it is at least ``min_out_px`` output pixels along both axes (0: never widened)."""
    scale = max(src_hw[0] / out_hw[0], src_hw[1] / out_hw[1])  # source px per output px, coarser axis
    return max(FORCE_SIGMA_PX, min_out_px * scale)


def force_vector(raw: dict[str, torch.Tensor]) -> torch.Tensor:
    """The push as numbers (module docstring, ``force_vector``): (B, 9) float32 on the raw batch's device."""

    phi = torch.deg2rad(raw["azimuth"].float())
    t = (impulse_saturation(raw["impulse"].float()) - SATURATION_MIN) / (1.0 - SATURATION_MIN)
    hw = raw["src_hw"].float()  # (B, 2) H, W
    h, w = hw[:, 0], hw[:, 1]
    u = (raw["impact"][:, 0] + 0.5) / w - 0.5
    v = (raw["impact"][:, 1] + 0.5) / h - 0.5
    box = raw["box"] / torch.stack([w, h, w, h], dim=1) - 0.5
    return torch.cat([torch.stack([phi.cos(), phi.sin(), t, u, v], dim=1), box], dim=1).float()


def make_model_inputs(raw: dict[str, torch.Tensor], depth: bool, force_sigma_min_px: float = 0.0) -> dict[str, torch.Tensor]:
    """A raw batch (see :class:`PushSplit`) -> the model batch, on the raw batch's device, vectorised.

    Returns ``image`` (B, 4|5, H, W), ``force_image`` (B, 3, H, W), and passes ``labels`` / ``velocities`` /
    ``row`` through.
    Force images and masks are rendered per distinct source size in the batch (one group when all images
    share a sensor). ``force_sigma_min_px``: the smallest blob sigma in *output* pixels (see
    :func:`force_sigma_source_px`); 0 keeps the 5 source pixels of docs/conventions.md, "Force image", at every
    input size.
    """
    rgb = raw["rgb"]  # (B, H, W, 3) uint8
    device = rgb.device
    b, h, w = rgb.shape[:3]
    mean = torch.tensor(IMAGENET_MEAN, device=device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=device).view(1, 3, 1, 1)
    x = (rgb.permute(0, 3, 1, 2).float() / 255.0 - mean) / std  # (B, 3, H, W)
    mask = torch.empty(b, 1, h, w, device=device)
    force = torch.empty(b, 3, h, w, device=device)
    src_hw = raw["src_hw"]
    sizes = torch.unique(src_hw, dim=0)
    for size in sizes:
        sel = (src_hw == size).all(dim=1) if len(sizes) > 1 else slice(None)
        src = (int(size[0]), int(size[1]))
        mask[sel] = box_masks_torch(raw["box"][sel], src, (h, w), device=device)
        impact = raw["impact"][sel]
        sigma = force_sigma_source_px(src, (h, w), force_sigma_min_px)
        force[sel] = force_images_torch(impact[:, 0], impact[:, 1], raw["azimuth"][sel],
                                        impulse_saturation(raw["impulse"][sel]), src, (h, w), sigma_px=sigma,
                                        device=device)
    channels = [x, mask]
    if depth:
        d = raw["depth"].float().div(1000.0).clamp(0.0, DEPTH_MAX_M) / DEPTH_MAX_M  # (B, H, W) in [0, 1]
        channels.append(((d - DEPTH_CENTRE) / DEPTH_SCALE).unsqueeze(1))
    out = {"image": torch.cat(channels, dim=1), "force_image": force,  # (B, C, H, W), (B, 3, H, W)
           "force_vector": force_vector(raw)}  # (B, 9)
    for key in ("labels", "velocities", "row", "category"):
        if key in raw:
            out[key] = raw[key]
    return out


