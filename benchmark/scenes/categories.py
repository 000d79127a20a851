"""Object categories: the paper's 50 pushed categories, the static ones, and SUN RGB-D name normalisation."""

from __future__ import annotations

import re

# The 50 most frequent rigid categories of SUN RGB-D the paper pushes (appendix; underscore names as in the
# released code). Order is fixed: it is the category index used in tables.
PUSHED_CATEGORIES: tuple[str, ...] = (
    "chair", "table", "desk", "pillow", "sofa_chair", "sofa", "bed", "box", "garbage_bin", "shelf",
    "lamp", "cabinet", "computer", "monitor", "drawer", "endtable", "night_stand", "bookshelf", "dresser",
    "keyboard", "picture", "coffee_table", "whiteboard", "toilet", "paper", "tv", "ottoman", "fridge",
    "printer", "bench", "bottle", "laptop", "book", "bag", "stove", "papers", "cup", "back_pack",
    "dresser_mirror", "tray", "bowl", "mouse", "telephone", "mug", "cart", "speaker", "scanner",
    "suits_case", "flower_vase", "coffee_maker",
)
PUSHED = frozenset(PUSHED_CATEGORIES)

# Categories the released code treats as immovable whatever the annotation says.
STATIC_CATEGORIES = frozenset({"whiteboard", "toilet"})

# Layout and fixtures of procedural rooms that are never pushed (static obstacles).
FIXTURE_CATEGORIES: tuple[str, ...] = ("floor", "wall", "counter", "door", "window", "radiator", "column")

_FIXTURES = frozenset(FIXTURE_CATEGORIES)
_TRAILING_DIGITS = re.compile(r"\d+$")


def normalise_name(raw: str) -> str:
    """SUN RGB-D name normalisation (docs/conventions.md, "SUN RGB-D on disk"): lower case, cut at ':', spaces
    to '_', strip trailing digits.

    >>> normalise_name("Sofa Chair:2")
    'sofa_chair'
    >>> normalise_name("chair3")
    'chair'
    """
    name = raw.strip().lower().split(":", 1)[0].strip()
    name = re.sub(r"\s+", "_", name)
    name = _TRAILING_DIGITS.sub("", name).rstrip("_")
    return name


def is_static(category: str, flagged: bool = False) -> bool:
    """True when an object may not move: flagged static, a static category, or a room fixture (a counter)."""
    return flagged or category in STATIC_CATEGORIES or category in _FIXTURES

# Every category a scene may name: the pushed ones, fixtures, and common SUN RGB-D obstacles. SUN RGB-D
# scenes add their own (~1,000) names when read; a hand-written scene JSON must use one of these.
EXTRA_OBSTACLE_CATEGORIES: tuple[str, ...] = (
    "counter", "sink", "bathtub", "curtain", "door", "window", "radiator", "column", "plant", "rug",
    "towel", "blinds", "mirror", "clothes", "heavy_box",
)
KNOWN_CATEGORIES = frozenset(PUSHED_CATEGORIES) | frozenset(FIXTURE_CATEGORIES) | frozenset(EXTRA_OBSTACLE_CATEGORIES)
