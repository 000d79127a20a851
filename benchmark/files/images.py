"""Image files: one decoder and one encoder for every stage (OpenCV), header reads without decoding (Pillow).

Arrays are RGB (never OpenCV's BGR) outside this module: ``read_rgb`` gives (H, W, 3) uint8 RGB, ``read_depth``
(H, W) uint16 as stored (millimetres for the dataset's ``depth.png``; SUN RGB-D's own encoding is decoded by
``benchmark.scenes.sunrgbd``). Every failure is ``DatasetError`` (or ``error=`` another ForSceneError type)
naming the file. Writes are atomic (``benchmark.files.atomic``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from benchmark.errors import DatasetError
from benchmark.files.atomic import write_bytes


def _read_bytes(path: Path, error: type[Exception]) -> np.ndarray:
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except (FileNotFoundError, IsADirectoryError):
        raise error(f"{path}: image file missing") from None
    except OSError as e:
        raise error(f"{path}: unreadable image file ({e.strerror})") from None
    if not data.size:
        raise error(f"{path}: empty image file")
    return data


def decode_rgb(data, where: str = "image", error: type[Exception] = DatasetError) -> np.ndarray:
    """Encoded image bytes (PNG / JPEG) -> (H, W, 3) uint8 RGB; ``error`` naming ``where`` otherwise."""
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if len(data) else None
    if image is None:
        raise error(f"{where}: cannot decode image (corrupt file or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_rgb(path: str | os.PathLike, error: type[Exception] = DatasetError) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB."""
    path = Path(path)
    return decode_rgb(_read_bytes(path, error), str(path), error)


def read_depth(path: str | os.PathLike, error: type[Exception] = DatasetError) -> np.ndarray:
    """A single-channel 16-bit PNG as (H, W) uint16, values as stored."""
    import cv2

    path = Path(path)
    depth = cv2.imdecode(_read_bytes(path, error), cv2.IMREAD_UNCHANGED)
    if depth is None or depth.ndim != 2 or depth.dtype != np.uint16:
        raise error(f"{path}: cannot decode a single-channel uint16 depth PNG (corrupt file?)")
    return depth


def encode_png(image: np.ndarray, compression: int | None = None) -> bytes:
    """(H, W, 3) uint8 RGB, or (H, W) uint8 / uint16 grey -> PNG bytes (``compression``: zlib level 0-9,
    OpenCV's default when None; it changes the bytes, never the pixels)."""
    import cv2

    return _encode(".png", image, [] if compression is None else [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])


def encode_jpeg(image: np.ndarray, quality: int = 95) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes."""
    import cv2

    return _encode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])


def _encode(ext: str, image: np.ndarray, params: list[int]) -> bytes:
    import cv2

    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(ext, image, params)
    if not ok:
        raise ValueError(f"cannot encode a {image.dtype} array of shape {image.shape} as {ext}")
    return buf.tobytes()


def write_png(path: str | os.PathLike, image: np.ndarray, compression: int | None = None) -> Path:
    """Write ``image`` (see :func:`encode_png`) as a PNG file, atomically."""
    return write_bytes(path, encode_png(image, compression))


def read_pixels(path: str | os.PathLike, error: type[Exception] = DatasetError) -> np.ndarray:
    """Any image file decoded as stored (channels and bit depth unchanged; colour images in OpenCV's BGR)."""
    import cv2

    path = Path(path)
    pixels = cv2.imdecode(_read_bytes(path, error), cv2.IMREAD_UNCHANGED)
    if pixels is None:
        raise error(f"{path}: cannot decode the image (corrupt file?)")
    return pixels


def image_header(path: str | os.PathLike, error: type[Exception] = DatasetError) -> tuple[int, int, str]:
    """(width, height, Pillow mode) from the file's header, without decoding the pixels ("I;16" = 16-bit grey)."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height), str(im.mode)
    except FileNotFoundError:
        raise error(f"{path}: image file missing") from None
    except (UnidentifiedImageError, OSError) as e:
        raise error(f"{path}: not a readable image ({e})") from None
