"""Small readers of SUN RGB-D files: lenient JSON, text matrices, image headers, the depth PNG codec.

Every failure raises :class:`SkipScene` with a short reason (counted in the build report) and a detail
naming the file. Image headers are read with Pillow (``benchmark.files.images.image_header``), pixels
decoded with ``benchmark.files.images``.
"""

from __future__ import annotations

import json
import math
import re
from functools import partial
from pathlib import Path

import numpy as np

from benchmark.errors import DatasetError, SunRgbdError
from benchmark.files.images import image_header, read_depth

DEPTH_CLAMP_M = 8.0  # SUN RGB-D toolbox: depth beyond 8 m is set to 8 m
_MODES = {"L": "8-bit grey", "RGB": "RGB", "P": "palette", "LA": "grey+alpha", "RGBA": "RGBA", "1": "1-bit",
          "I": "32-bit grey"}


class SkipScene(SunRgbdError):
    """One scene folder cannot be read. ``reason`` is the short key counted in the build report."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{detail} (skipped: {reason})")
        self.reason = reason
        self.detail = detail


def skip(reason: str):
    """An ``error=`` argument for ``benchmark.files.images``: a one-message constructor of SkipScene(reason)."""
    return partial(SkipScene, reason)


def read_json_lenient(path: Path) -> tuple[object, bool]:
    """Parse a JSON file; on failure try simple repairs of known defects of real annotation files.

    Repairs: a stray backslash before a closing quote (``"wall\\"}``, as some SUN RGB-D files have), trailing
    commas, a byte-order mark. Returns ``(value, repaired)``; raises SkipScene('invalid JSON') otherwise.
    """
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SkipScene("unreadable file", f"{path}: cannot read ({e.strerror})") from None
    text = raw.decode("utf-8", errors="replace")
    try:
        return json.loads(text), False
    except json.JSONDecodeError as e:
        first = e
    fixed = text.lstrip("\ufeff")
    fixed = re.sub(r'\\"(?=\s*[,}\]])', '"', fixed)
    fixed = re.sub(r",(\s*[}\]])", r"\1", fixed)
    try:
        return json.loads(fixed), True
    except json.JSONDecodeError:
        raise SkipScene("invalid JSON", f"{path}: invalid JSON at line {first.lineno} column {first.colno}: "
                                        f"{first.msg} (not repairable)") from None


def read_matrix(path: Path, rows: int, cols: int, what: str) -> np.ndarray:
    """A whitespace-separated ``rows x cols`` matrix (row-major); SkipScene names the file otherwise."""
    try:
        values = [float(x) for x in path.read_text().split()]
    except OSError as e:
        raise SkipScene(f"unreadable {what}", f"{path}: cannot read ({e.strerror})") from None
    except ValueError:
        raise SkipScene(f"bad {what}", f"{path}: expected {rows * cols} numbers") from None
    if len(values) != rows * cols or not all(math.isfinite(v) for v in values):
        raise SkipScene(f"bad {what}", f"{path}: expected {rows * cols} finite numbers, got {len(values)}")
    return np.array(values).reshape(rows, cols)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file from its header, without decoding the pixels."""
    try:
        width, height, _ = image_header(path)
    except DatasetError as e:
        raise SkipScene("unreadable image", str(e)) from None
    return width, height


def check_depth_png(path: Path) -> tuple[int, int]:
    """The size of a SUN RGB-D depth PNG; SkipScene('depth PNG not 16-bit') if it is not 16-bit grey."""
    try:
        width, height, mode = image_header(path)
    except DatasetError as e:
        raise SkipScene("unreadable depth", str(e)) from None
    if not mode.startswith("I;16"):
        raise SkipScene("depth PNG not 16-bit", f"{path}: depth PNG must be 16-bit grey, got "
                                                f"{_MODES.get(mode, f'mode {mode}')}")
    return width, height


def decode_depth(path: Path) -> np.ndarray:
    """SUN RGB-D depth PNG -> float32 metres: rotate right by 3 bits, millimetres, 0 invalid, clamp at 8 m."""
    check_depth_png(path)
    raw = read_depth(path, error=skip("depth PNG not 16-bit"))
    mm = (raw >> 3) | (raw << 13)  # uint16 rotate right by 3
    return np.minimum(mm.astype(np.float32) / 1000.0, DEPTH_CLAMP_M)


def encode_depth(depth_m: np.ndarray) -> np.ndarray:
    """float metres -> the SUN RGB-D uint16 encoding (millimetres rotated left by 3 bits); 0 stays invalid."""
    mm = np.clip(np.round(np.nan_to_num(np.asarray(depth_m, np.float64)) * 1000.0), 0, 65535).astype(np.uint16)
    return (mm << 3) | (mm >> 13)
