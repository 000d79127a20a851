"""Splits: which of train / val / test a scene belongs to, a pure function of its id and the seed."""

from __future__ import annotations

import hashlib

import numpy as np

# The paper's split proportions (SUN RGB-D images): train : val : test = 2666 : 2619 : 5050.
SPLIT_COUNTS = {"train": 2666, "val": 2619, "test": 5050}
# Procedural rooms (format 3): blocks of 10 consecutive scenes, 5 train : 1 val : 4 test each. The test split is
# large so that a score resolves one point (10,000 test pushes in the standard dataset); the paper's own split is
# test-heavy too (SUN RGB-D: 5050 of 10335 images). Format 2 used a hash of the id in shares 60 : 15 : 25.
PROCEDURAL_BLOCK = {"train": 5, "val": 1, "test": 4}
PROCEDURAL_SPLIT_SHARES = {k: v / sum(PROCEDURAL_BLOCK.values()) for k, v in PROCEDURAL_BLOCK.items()}


def stable_hash(text: str) -> int:
    """A 63-bit integer from a string, the same on every machine and Python run (unlike ``hash``)."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def hash_split(scene_id: str, seed: int, shares: dict | None = None) -> str:
    """train / val / test in the proportions ``shares`` (default: the paper's, ``SPLIT_COUNTS``), a pure
    function of the scene id and the seed. Re-generating or extending a dataset never moves a scene between
    splits. (SUN RGB-D scenes outside the official split file.)"""
    shares = SPLIT_COUNTS if shares is None else shares
    total = float(sum(shares.values()))
    u = stable_hash(f"split:{seed}:{scene_id}") / float(1 << 63)
    if u < shares["train"] / total:
        return "train"
    if u < (shares["train"] + shares["val"]) / total:
        return "val"
    return "test"


def block_pattern(block: int, seed: int, counts: dict | None = None) -> list[str]:
    """The splits of the scenes of block ``block`` (scene indices ``block * size`` ... ``+ size - 1``).

    Every block holds exactly ``counts`` of each split (default ``PROCEDURAL_BLOCK``), and its first three
    scenes are one train, one val and one test scene (in a seeded order), the rest a seeded permutation of what
    remains; so any dataset of 3 or more scenes has every split, and any whole number of blocks has the shares
    exactly. The pattern depends only on (seed, block): extending a dataset never moves a scene."""
    counts = PROCEDURAL_BLOCK if counts is None else counts
    names = [n for n in ("train", "val", "test") if counts.get(n, 0) > 0]
    rng = np.random.default_rng(np.random.SeedSequence([stable_hash(f"split-block:{seed}"), block]))
    head = [names[i] for i in rng.permutation(len(names))]
    rest = [n for n in names for _ in range(counts[n] - 1)]
    return head + [rest[i] for i in rng.permutation(len(rest))]


def block_split(index: int, seed: int, counts: dict | None = None) -> str:
    """The split of scene number ``index`` (0-based) under :func:`block_pattern`."""
    counts = PROCEDURAL_BLOCK if counts is None else counts
    size = sum(counts.values())
    return block_pattern(index // size, seed, counts)[index % size]
