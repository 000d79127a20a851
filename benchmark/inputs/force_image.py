"""Input encodings: the force image (force tower input) and the mask channel M (image tower input).

Force image (paper, "Force representation"; docs/conventions.md, "Force image"): a Gaussian blob centred at
the impact pixel, sigma = ``FORCE_SIGMA_PX`` = 5 px at the *source* image's resolution, coloured by a colour
wheel in HSV:

* hue        = the force's azimuth phi in degrees (0 along +x world, 90 along +y, counter-clockwise);
* saturation = the push's impulse magnitude |J| on a log scale (:func:`impulse_saturation`):
  ``s = S_MIN + (1 - S_MIN) * log(|J| / J_MIN) / log(J_MAX / J_MIN)``, clipped to [S_MIN, 1], with
  ``[J_MIN, J_MAX] = IMPULSE_RANGE_NS`` = [0.04, 3.6] N s (the generator's range: unit impulses 0.04-1.2 N s
  times levels 1-3) and ``S_MIN = 0.2`` (so the weakest push still shows its hue). Two pushes that differ only
  in magnitude give different force images (the paper: each point of the wheel is "a unique direction and
  magnitude"); ``level / n_levels`` would hide the per-push unit impulse, which decides how far an object goes;
* value      = the blob (peak 1 at the impact pixel).

HSV -> RGB is linear in the value, so the image is ``colour(hue, sat)[c] * gy[y] * gx[x]``: an outer product
of two 1-D Gaussians times a colour, vectorised over the batch (no per-pixel loop).

Mask M (paper, "Model architecture"): the binary image of the query object's 2D box blurred by a Gaussian
kernel. We fix the kernel as an isotropic Gaussian with sigma = ``MASK_SIGMA_PX`` = 10 px at the source
resolution (about 1.4% of a 730 px wide Kinect v2 frame; the paper gives no value). The blurred box is
separable too: the blur of a 1-D interval is a difference of two error functions, evaluated exactly at the
output pixel centres.

Rendering at a smaller output size ``(out_h, out_w)`` than the source ``(src_h, src_w)`` scales centres,
box edges and sigmas per axis (``sigma_x = 5 * out_w / src_w``, ``sigma_y = 5 * out_h / src_h``), i.e. we
render the source-resolution image and resample it, without building it. Coordinates: pixel ``i`` covers
``[i, i + 1)``, so its centre is ``i + 0.5``; an impact pixel ``(u, v)`` (column, row) at the source maps to
the continuous output position ``((u + 0.5) * out_w / src_w - 0.5, ...)`` in output pixel indices, the same
convention as ``cv2.resize`` / ``torch.nn.functional.interpolate(align_corners=False)``. Box corners
``(x0, y0, x1, y1)`` are continuous edges in source pixels (x1, y1 exclusive).

numpy functions return float32 ``(N, C, h, w)``; the ``*_torch`` twins take tensors and build on their
device (for on-the-fly use in a data loader or on the GPU).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erf

FORCE_SIGMA_PX = 5.0  # force blob standard deviation, px at source resolution (paper: "5 pixels")
MASK_SIGMA_PX = 10.0  # mask blur standard deviation, px at source resolution (our choice; paper silent)
IMPULSE_RANGE_NS = (0.04, 3.6)  # |J| mapped to saturation S_MIN .. 1 on a log scale, N s (the generator's range)
SATURATION_MIN = 0.2  # saturation of the weakest impulse (a hue must stay visible)


def impulse_saturation(impulse_ns):
    """|J| (N s; numpy array, tensor or scalar) -> the force image's saturation in [SATURATION_MIN, 1]."""
    lo, hi = IMPULSE_RANGE_NS
    scale = 1.0 / math.log(hi / lo)
    if hasattr(impulse_ns, "clamp"):  # torch
        t = (impulse_ns.clamp_min(1e-12) / lo).log() * scale
        return SATURATION_MIN + (1.0 - SATURATION_MIN) * t.clamp(0.0, 1.0)
    t = np.log(np.maximum(np.asarray(impulse_ns, dtype=np.float64), 1e-12) / lo) * scale
    return SATURATION_MIN + (1.0 - SATURATION_MIN) * np.clip(t, 0.0, 1.0)


# ----------------------------------------------------------------------------------------------- colour


def wheel_colour(azimuth_deg, saturation) -> np.ndarray:
    """RGB at value 1 of the colour wheel, ``(N, 3)`` float32: hue = azimuth (degrees), given saturation
    (``matplotlib.colors.hsv_to_rgb``)."""
    from matplotlib.colors import hsv_to_rgb

    hue = np.mod(np.atleast_1d(np.asarray(azimuth_deg, dtype=np.float64)), 360.0) / 360.0  # (N,) in [0, 1)
    sat = np.clip(np.atleast_1d(np.asarray(saturation, dtype=np.float64)), 0.0, 1.0)
    hue, sat = np.broadcast_arrays(hue, sat)
    hsv = np.stack([hue, sat, np.ones_like(hue)], axis=-1)  # (N, 3)
    return hsv_to_rgb(hsv).astype(np.float32)


def rgb_to_hsv(rgb) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of the colour wheel: ``rgb`` (..., 3) in [0, 1] -> (hue degrees in [0, 360), saturation, value)
    (``matplotlib.colors.rgb_to_hsv``; grey has hue 0)."""
    from matplotlib.colors import rgb_to_hsv as mpl_rgb_to_hsv

    hsv = mpl_rgb_to_hsv(np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0))
    return np.mod(hsv[..., 0] * 360.0, 360.0), hsv[..., 1], hsv[..., 2]


def azimuth_from_colour(rgb) -> np.ndarray:
    """The force azimuth (degrees, [0, 360)) that a force-image colour ``rgb`` (..., 3) encodes."""
    return rgb_to_hsv(rgb)[0]


# ------------------------------------------------------------------------------------------ numpy images


def _batch(*arrays) -> list[np.ndarray]:
    """Broadcast scalars / (N,) arrays to a common (N,) float64 shape."""
    return [a.astype(np.float64) for a in np.broadcast_arrays(*[np.atleast_1d(np.asarray(a)) for a in arrays])]


def _scales(src_size, out_size) -> tuple[int, int, float, float]:
    src_h, src_w = src_size
    out_h, out_w = src_size if out_size is None else out_size
    return int(out_h), int(out_w), out_h / src_h, out_w / src_w


def force_images(
    u, v, azimuth_deg, saturation, src_size, out_size=None, sigma_px: float = FORCE_SIGMA_PX
) -> np.ndarray:
    """Force images ``(N, 3, h, w)`` float32 RGB in [0, 1].

    ``u, v``: impact pixel column and row at the source resolution, ``(N,)`` or scalars; ``azimuth_deg``: the
    force's azimuth phi; ``saturation``: the magnitude (:func:`impulse_saturation` of |J|); ``src_size = (H, W)``
    of the source image; ``out_size = (h, w)`` the rendered size (default: the source size); ``sigma_px`` at
    source resolution.
    """
    u, v, az, sat = _batch(u, v, azimuth_deg, saturation)
    out_h, out_w, sy, sx = _scales(src_size, out_size)
    cx, cy = (u + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5  # (N,) centre in output pixel indices
    gx = np.exp(-0.5 * ((np.arange(out_w)[None, :] - cx[:, None]) / (sigma_px * sx)) ** 2)  # (N, w)
    gy = np.exp(-0.5 * ((np.arange(out_h)[None, :] - cy[:, None]) / (sigma_px * sy)) ** 2)  # (N, h)
    colour = wheel_colour(az, sat)  # (N, 3)
    blob = gy[:, :, None].astype(np.float32) * gx[:, None, :].astype(np.float32)  # (N, h, w), peak 1
    return colour[:, :, None, None] * blob[:, None, :, :]  # (N, 3, h, w)


def _blurred_interval(centres: np.ndarray, lo: np.ndarray, hi: np.ndarray, sigma: float) -> np.ndarray:
    """The indicator of [lo, hi) convolved with N(0, sigma^2), sampled at ``centres``: (N, n)."""
    c, lo, hi = centres[None, :], lo[:, None], hi[:, None]
    if sigma <= 0:
        return ((c >= lo) & (c < hi)).astype(np.float64)
    z = 1.0 / (sigma * math.sqrt(2.0))
    return 0.5 * (erf((c - lo) * z) - erf((c - hi) * z))


def box_masks(boxes_xyxy, src_size, out_size=None, blur_sigma_px: float = MASK_SIGMA_PX) -> np.ndarray:
    """Mask channel M ``(N, 1, h, w)`` float32 in [0, 1]: the blurred binary image of each 2D box.

    ``boxes_xyxy``: ``(N, 4)`` (x0, y0, x1, y1) in source pixels; ``blur_sigma_px`` at source resolution
    (0 gives the hard binary box, sampled at pixel centres).
    """
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    out_h, out_w, sy, sx = _scales(src_size, out_size)
    centres_x, centres_y = np.arange(out_w) + 0.5, np.arange(out_h) + 0.5  # output pixel centres
    mx = _blurred_interval(centres_x, boxes[:, 0] * sx, boxes[:, 2] * sx, blur_sigma_px * sx)  # (N, w)
    my = _blurred_interval(centres_y, boxes[:, 1] * sy, boxes[:, 3] * sy, blur_sigma_px * sy)  # (N, h)
    mask = my[:, :, None].astype(np.float32) * mx[:, None, :].astype(np.float32)  # (N, h, w)
    return np.clip(mask, 0.0, 1.0)[:, None, :, :]


# ------------------------------------------------------------------------------------------ torch twins


def _tbatch(device, *values):
    import torch

    ts = [torch.as_tensor(x, dtype=torch.float32, device=device).reshape(-1) for x in values]
    return torch.broadcast_tensors(*ts)


def wheel_colour_torch(azimuth_deg, saturation):
    """Torch twin of :func:`wheel_colour`: ``(N, 3)`` float32 on the inputs' device (the standard HSV -> RGB at
    value 1: channel n is ``1 - s * clip(min(k, 4 - k), 0, 1)`` with ``k = (n + hue / 60) mod 6``, n = 5, 3, 1
    for R, G, B; tests check it against matplotlib's)."""
    import torch

    h = torch.remainder(azimuth_deg, 360.0) / 60.0
    n = torch.tensor([5.0, 3.0, 1.0], device=h.device)
    k = torch.remainder(n[None, :] + h[:, None], 6.0)  # (N, 3)
    return 1.0 - saturation.clamp(0, 1)[:, None] * torch.minimum(k, 4.0 - k).clamp(0, 1)


def force_images_torch(
    u, v, azimuth_deg, saturation, src_size, out_size=None, sigma_px: float = FORCE_SIGMA_PX, device=None
):
    """Torch twin of :func:`force_images`: ``(N, 3, h, w)`` float32 on ``device`` (default: ``u``'s)."""
    import torch

    device = device if device is not None else getattr(u, "device", "cpu")
    u, v, az, sat = _tbatch(device, u, v, azimuth_deg, saturation)
    out_h, out_w, sy, sx = _scales(src_size, out_size)
    cx, cy = (u + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5
    xs = torch.arange(out_w, device=device, dtype=torch.float32)
    ys = torch.arange(out_h, device=device, dtype=torch.float32)
    gx = torch.exp(-0.5 * ((xs[None, :] - cx[:, None]) / (sigma_px * sx)) ** 2)  # (N, w)
    gy = torch.exp(-0.5 * ((ys[None, :] - cy[:, None]) / (sigma_px * sy)) ** 2)  # (N, h)
    colour = wheel_colour_torch(az, sat)  # (N, 3)
    return colour[:, :, None, None] * (gy[:, None, :, None] * gx[:, None, None, :])  # (N, 3, h, w)


def box_masks_torch(boxes_xyxy, src_size, out_size=None, blur_sigma_px: float = MASK_SIGMA_PX, device=None):
    """Torch twin of :func:`box_masks`: ``(N, 1, h, w)`` float32 on ``device`` (default: the boxes')."""
    import torch

    device = device if device is not None else getattr(boxes_xyxy, "device", "cpu")
    boxes = torch.as_tensor(boxes_xyxy, dtype=torch.float32, device=device).reshape(-1, 4)
    out_h, out_w, sy, sx = _scales(src_size, out_size)

    def interval(n, lo, hi, sigma):  # (N, n)
        c = torch.arange(n, device=device, dtype=torch.float32)[None, :] + 0.5
        if sigma <= 0:
            return ((c >= lo[:, None]) & (c < hi[:, None])).float()
        z = 1.0 / (sigma * math.sqrt(2.0))
        return 0.5 * (torch.erf((c - lo[:, None]) * z) - torch.erf((c - hi[:, None]) * z))

    mx = interval(out_w, boxes[:, 0] * sx, boxes[:, 2] * sx, blur_sigma_px * sx)
    my = interval(out_h, boxes[:, 1] * sy, boxes[:, 3] * sy, blur_sigma_px * sy)
    return (my[:, :, None] * mx[:, None, :]).clamp(0, 1)[:, None]  # (N, 1, h, w)
