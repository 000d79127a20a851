"""The official split: ``allsplit.mat`` (``alltest`` -> test, ``trainvalsplit.train`` / ``.val`` -> train / val).

Paths in the file are normalised (trailing slashes and prefixes up to the ``SUNRGBD`` folder dropped) and a
scene folder is matched by the longest suffix of its path listed in the file.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmark.errors import SunRgbdError

SENSOR_FOLDERS = ("kv1", "kv2", "realsense", "xtion")
DEFAULT_SPLIT_FILE = Path("SUNRGBDtoolbox") / "traintestSUNRGBD" / "allsplit.mat"


def normalise_split_path(path: str) -> str:
    """'/n/fs/sun3d/data/SUNRGBD/kv1/b3dodata/img_0063/' -> 'kv1/b3dodata/img_0063'."""
    parts = [p for p in str(path).strip().replace("\\", "/").split("/") if p not in ("", ".")]
    lower = [p.lower() for p in parts]
    if "sunrgbd" in lower:
        parts = parts[len(lower) - 1 - lower[::-1].index("sunrgbd") + 1:]
    else:
        for i, p in enumerate(lower):
            if p in SENSOR_FOLDERS:
                parts = parts[i:]
                break
    return "/".join(parts)


def _strings(x):
    if isinstance(x, str):
        yield x
    elif isinstance(x, np.ndarray):
        if x.dtype.kind in "US":
            for s in x.ravel():
                yield str(s)
        elif x.dtype.names:
            for n in x.dtype.names:
                yield from _strings(x[n])
        else:
            for e in x.ravel():
                yield from _strings(e)


@dataclass
class SplitFile:
    path: str
    splits: dict[str, str]  # normalised scene path -> train | val | test

    def counts(self) -> dict[str, int]:
        return dict(sorted(Counter(self.splits.values()).items()))

    def split_of_folder(self, folder: Path) -> str | None:
        """The split of a scene folder, matched by the longest suffix of its path listed in the file."""
        parts = Path(folder).resolve().parts
        for i in range(len(parts)):
            s = self.splits.get("/".join(parts[i:]))
            if s is not None:
                return s
        return None


def read_split_file(path: str | os.PathLike) -> SplitFile:
    """Parse ``allsplit.mat``: alltest -> test, trainvalsplit.train / .val -> train / val (alltrain rest: train)."""
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise SunRgbdError(f"{path}: no such split file (SUNRGBDtoolbox/traintestSUNRGBD/allsplit.mat)")
    try:
        m = scipy.io.loadmat(str(path))
    except Exception as e:  # scipy raises several types for a file that is not MATLAB v5
        raise SunRgbdError(f"{path}: not a readable MATLAB split file ({e})") from None
    for key in ("alltrain", "alltest"):
        if key not in m:
            raise SunRgbdError(f"{path}: field '{key}' missing (expected alltrain, alltest, trainvalsplit)")
    splits: dict[str, str] = {}
    for p in _strings(m["alltrain"]):
        splits[normalise_split_path(p)] = "train"
    tv = m.get("trainvalsplit")
    if tv is not None and tv.dtype.names:
        for name in ("train", "val"):
            if name in tv.dtype.names:
                for p in _strings(tv[name]):
                    splits[normalise_split_path(p)] = name
    for p in _strings(m["alltest"]):
        key = normalise_split_path(p)
        if splits.get(key, "test") != "test":
            raise SunRgbdError(f"{path}: {p!r} is listed in both alltrain and alltest")
        splits[key] = "test"
    return SplitFile(str(path), splits)
