"""Splits: which of train / val / test a scene belongs to, a pure function of its id and the seed."""

from __future__ import annotations

import hashlib

# The paper's split proportions (SUN RGB-D images): train : val : test = 2666 : 2619 : 5050.
SPLIT_COUNTS = {"train": 2666, "val": 2619, "test": 5050}
# Procedural rooms (format 2): 60 : 15 : 25. SUN RGB-D keeps 26 % for training because its official split does;
# a generated dataset need not, and the paper itself trained on train + val (30,655 of 65k sequences).
PROCEDURAL_SPLIT_SHARES = {"train": 0.60, "val": 0.15, "test": 0.25}


def stable_hash(text: str) -> int:
    """A 63-bit integer from a string, the same on every machine and Python run (unlike ``hash``)."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def hash_split(scene_id: str, seed: int, shares: dict | None = None) -> str:
    """train / val / test in the proportions ``shares`` (default: the paper's, ``SPLIT_COUNTS``), a pure
    function of the scene id and the seed. Re-generating or extending a dataset never moves a scene between
    splits."""
    shares = SPLIT_COUNTS if shares is None else shares
    total = float(sum(shares.values()))
    u = stable_hash(f"split:{seed}:{scene_id}") / float(1 << 63)
    if u < shares["train"] / total:
        return "train"
    if u < (shares["train"] + shares["val"]) / total:
        return "val"
    return "test"
