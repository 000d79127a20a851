"""Furniture priors of the procedural rooms: sizes, fixtures and placement roles of each category (data only).

Read by :mod:`benchmark.scenes.procedural`; every one of the paper's 50 pushed categories has a size prior.
"""

from __future__ import annotations

from benchmark.scenes.categories import PUSHED_CATEGORIES

# Half-extents (x along the wall / the object's width, y its depth, z its height), metres, before jitter.
# Every one of the paper's 50 pushed categories has an entry, plus the static fixtures procedural rooms use.
SIZE_PRIORS: dict[str, tuple[float, float, float]] = {
    "chair": (0.24, 0.25, 0.45),
    "table": (0.60, 0.40, 0.37),
    "desk": (0.60, 0.35, 0.37),
    "pillow": (0.25, 0.17, 0.07),
    "sofa_chair": (0.42, 0.42, 0.40),
    "sofa": (1.00, 0.45, 0.42),
    "bed": (0.75, 1.00, 0.28),
    "box": (0.20, 0.15, 0.15),
    "garbage_bin": (0.15, 0.15, 0.20),
    "shelf": (0.40, 0.18, 0.50),
    "lamp": (0.12, 0.12, 0.25),
    "cabinet": (0.45, 0.25, 0.45),
    "computer": (0.10, 0.23, 0.22),
    "monitor": (0.27, 0.09, 0.20),
    "drawer": (0.25, 0.25, 0.30),
    "endtable": (0.28, 0.28, 0.28),
    "night_stand": (0.24, 0.20, 0.28),
    "bookshelf": (0.45, 0.16, 0.90),
    "dresser": (0.60, 0.25, 0.45),
    "keyboard": (0.22, 0.07, 0.015),
    "picture": (0.18, 0.02, 0.14),
    "coffee_table": (0.50, 0.30, 0.22),
    "whiteboard": (0.80, 0.04, 0.65),
    "toilet": (0.20, 0.33, 0.38),
    "paper": (0.105, 0.15, 0.003),
    "tv": (0.45, 0.06, 0.28),
    "ottoman": (0.25, 0.25, 0.20),
    "fridge": (0.35, 0.33, 0.85),
    "printer": (0.22, 0.20, 0.12),
    "bench": (0.60, 0.20, 0.23),
    "bottle": (0.035, 0.035, 0.12),
    "laptop": (0.17, 0.12, 0.015),
    "book": (0.10, 0.14, 0.02),
    "bag": (0.20, 0.10, 0.15),
    "stove": (0.30, 0.30, 0.45),
    "papers": (0.11, 0.15, 0.01),
    "cup": (0.04, 0.04, 0.05),
    "back_pack": (0.16, 0.10, 0.22),
    "dresser_mirror": (0.40, 0.03, 0.40),
    "tray": (0.20, 0.15, 0.02),
    "bowl": (0.08, 0.08, 0.04),
    "mouse": (0.03, 0.05, 0.018),
    "telephone": (0.10, 0.10, 0.04),
    "mug": (0.045, 0.045, 0.05),
    "cart": (0.40, 0.25, 0.40),
    "speaker": (0.10, 0.10, 0.15),
    "scanner": (0.22, 0.15, 0.05),
    "suits_case": (0.25, 0.12, 0.33),
    "flower_vase": (0.06, 0.06, 0.15),
    "coffee_maker": (0.10, 0.13, 0.17),
    # static fixtures (never pushed); a column's height is set to the ceiling
    "counter": (0.90, 0.30, 0.45),
    "radiator": (0.50, 0.06, 0.30),
    "column": (0.20, 0.20, 1.30),
}
FIXTURES = frozenset({"counter", "radiator", "column"})
assert set(PUSHED_CATEGORIES) <= set(SIZE_PRIORS), set(PUSHED_CATEGORIES) - set(SIZE_PRIORS)

# Pieces that line the walls, with relative frequencies.
WALL_PIECES: dict[str, float] = {
    "desk": 2.0, "table": 1.0, "cabinet": 1.5, "shelf": 1.0, "bookshelf": 1.0, "dresser": 1.0, "bed": 1.5,
    "sofa": 0.8, "night_stand": 0.8, "drawer": 0.8, "chair": 0.8, "sofa_chair": 0.6, "endtable": 0.5,
    "garbage_bin": 0.8, "box": 0.6, "bench": 0.4, "fridge": 0.4, "stove": 0.3, "whiteboard": 0.3, "toilet": 0.2,
    "cart": 0.3, "computer": 0.3, "speaker": 0.3, "suits_case": 0.3, "back_pack": 0.3, "bag": 0.3,
    "printer": 0.2, "ottoman": 0.2, "coffee_table": 0.2,
}
WALL_FIXTURES: dict[str, float] = {"counter": 1.0, "radiator": 1.0, "column": 0.5}
ONCE_PER_ROOM = frozenset({"bed", "sofa", "fridge", "stove", "toilet", "whiteboard"})
# A companion placed right after a piece: (category, where) with where "side" (next along the wall) or
# "front" (in front of it, facing it).
FOLLOWERS: dict[str, tuple[tuple[str, str], ...]] = {
    "bed": (("night_stand", "side"),),
    "desk": (("chair", "front"), ("garbage_bin", "side"), ("computer", "side")),
    "table": (("chair", "front"),),
    "sofa": (("coffee_table", "front"), ("endtable", "side")),
    "dresser": (("night_stand", "side"),),
    "counter": (("stove", "side"), ("fridge", "side")),
    "shelf": (("bookshelf", "side"),),
}
# Free-standing pieces in the room's interior.
FREE_PIECES: dict[str, float] = {
    "chair": 2.0, "table": 1.0, "coffee_table": 1.0, "ottoman": 1.0, "box": 1.0, "garbage_bin": 0.8,
    "cart": 0.6, "bag": 0.6, "suits_case": 0.6, "back_pack": 0.6, "sofa_chair": 0.8, "bench": 0.4,
    "endtable": 0.5,
}
# What rests on top of what, with relative frequencies.
SUPPORT_MENU: dict[str, dict[str, float]] = {
    "desk": {"monitor": 2, "keyboard": 1.5, "mouse": 1.5, "laptop": 1.5, "lamp": 1, "cup": 1, "mug": 1,
             "book": 1, "papers": 1, "paper": 1, "telephone": 0.8, "printer": 0.5, "speaker": 0.5,
             "bottle": 0.8, "computer": 0.4, "scanner": 0.3},
    "table": {"cup": 1, "mug": 1, "bowl": 1, "bottle": 1, "tray": 0.8, "flower_vase": 0.8, "book": 1,
              "laptop": 0.8, "papers": 0.8, "paper": 0.6, "lamp": 0.4, "telephone": 0.4, "coffee_maker": 0.3},
    "coffee_table": {"tray": 1, "book": 1, "cup": 1, "mug": 1, "bowl": 0.8, "flower_vase": 0.8, "papers": 0.6},
    "endtable": {"lamp": 1.5, "book": 1, "telephone": 0.8, "cup": 0.6, "flower_vase": 0.6},
    "night_stand": {"lamp": 2, "book": 1, "telephone": 0.8, "cup": 0.6, "bottle": 0.6, "flower_vase": 0.4},
    "dresser": {"lamp": 1, "tv": 0.8, "dresser_mirror": 1, "box": 0.8, "picture": 1, "flower_vase": 0.8,
                "book": 0.6, "bottle": 0.6},
    "cabinet": {"tv": 1, "printer": 0.8, "coffee_maker": 0.6, "box": 0.8, "lamp": 0.6, "speaker": 0.6,
                "flower_vase": 0.6, "picture": 0.6, "scanner": 0.4},
    "drawer": {"lamp": 1, "box": 1, "book": 1, "picture": 0.6, "telephone": 0.4},
    "shelf": {"book": 2, "box": 1, "picture": 1, "flower_vase": 0.6, "speaker": 0.5, "bottle": 0.5},
    "bookshelf": {"book": 2, "box": 1, "picture": 1, "flower_vase": 0.5},
    "bed": {"pillow": 3, "book": 0.6, "laptop": 0.6, "bag": 0.5, "back_pack": 0.4},
    "sofa": {"pillow": 3, "book": 0.3, "bag": 0.3},
    "counter": {"coffee_maker": 1, "bowl": 1, "cup": 1, "mug": 1, "bottle": 1, "tray": 0.8, "flower_vase": 0.5},
    "bench": {"bag": 1, "back_pack": 1, "box": 0.6, "book": 0.5},
    "cart": {"printer": 1, "box": 1, "scanner": 0.5},
}
# Small objects that face the room (small yaw jitter) and sit towards the back of a wall supporter.
FACING = frozenset({"monitor", "tv", "dresser_mirror", "picture", "speaker", "pillow", "printer", "scanner",
                    "coffee_maker"})
