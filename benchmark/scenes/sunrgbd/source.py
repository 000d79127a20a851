"""SUN RGB-D scene folders under a root as a :class:`benchmark.sources.SceneSource`."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np

from benchmark.errors import SunRgbdError
from benchmark.scenes.categories import PUSHED, is_static
from benchmark.scenes.geometry import WALL_THICKNESS
from benchmark.scenes.model import SceneImages
from benchmark.scenes.splits import hash_split
from benchmark.scenes.sunrgbd.files import SkipScene
from benchmark.scenes.sunrgbd.reader import SunRgbdScene, find_scene_folders, load_images, read_scene
from benchmark.scenes.sunrgbd.split import DEFAULT_SPLIT_FILE, read_split_file
from benchmark.scenes.sunrgbd.support import SupportConfig

READER_VERSION = "sunrgbd-reader/1"
ID_SEPARATOR = "__"  # scene id = the folder's path under the root with '/' -> '__'


class SunRgbdSource:
    """SUN RGB-D scene folders under ``root`` as a :class:`benchmark.sources.SceneSource`.

    ``split_file``: allsplit.mat; default: ``<root>/SUNRGBDtoolbox/traintestSUNRGBD/allsplit.mat`` or the same
    beside the root, if present; else the hash split. ``limit``: use at most this many readable scenes (in
    sorted folder order). Scene folders are found when the source is made (SunRgbdError naming the root if
    there is none); annotations are read (to skip bad scenes and count) in the main process when
    ``scene_ids()`` is first called; ``load`` reads the scene again with its images, in the worker.
    ``wall_thickness``: the build's ``PhysicsConfig.wall_thickness``, used by the support policy
    (``benchmark.data.build.build_dataset`` refuses a source whose value differs from its config's).
    """

    name = "sunrgbd"

    def __init__(self, root: str | os.PathLike, split_file: str | os.PathLike | None = None,
                 limit: int | None = None, support: SupportConfig = SupportConfig(),
                 wall_thickness: float = WALL_THICKNESS):
        self.root = Path(root).resolve()
        if not self.root.is_dir():
            raise SunRgbdError(f"{root}: no such SUN RGB-D root folder")
        if limit is not None and limit < 1:
            raise SunRgbdError(f"limit: must be a positive number of scenes, got {limit}")
        self.limit = limit
        self.support = support
        self.wall_thickness = wall_thickness  # the build's PhysicsConfig.wall_thickness (the builder checks)
        if split_file is None:
            for cand in (self.root / DEFAULT_SPLIT_FILE, self.root.parent / DEFAULT_SPLIT_FILE):
                if cand.is_file():
                    split_file = cand
                    break
        self.split = read_split_file(split_file) if split_file is not None else None
        self._found = find_scene_folders(self.root)  # fails early, naming the root, if there is none
        self._folders: dict[str, Path] | None = None  # scene id -> folder of the readable scenes
        self._splits: dict[str, str] = {}
        self._report: dict | None = None

    def params(self) -> dict:
        return {
            "root": str(self.root),
            "scenes": self.limit,
            "split_file": self.split.path if self.split else None,
            "split_rule": ("official allsplit.mat (alltest -> test, trainvalsplit train/val); unlisted scenes: "
                           "hash of (seed, scene_id) in proportions 2666:2619:5050") if self.split else
                          "hash of (seed, scene_id) in proportions 2666:2619:5050 (no split file)",
            "support": self.support.to_dict(),
            "reader": READER_VERSION,
        }

    def scene_id_of(self, folder: Path) -> str:
        rel = Path(folder).resolve().relative_to(self.root)
        return ID_SEPARATOR.join(rel.parts) if rel.parts else Path(folder).name

    def _scan(self) -> None:
        folders = self._found
        ok: dict[str, Path] = {}
        skipped: list[dict] = []
        reasons, dropped, categories, pushable, support, types = (Counter() for _ in range(6))
        repaired: list[str] = []
        split_counts, unlisted = Counter(), 0
        examined = 0
        for folder in folders:
            if self.limit is not None and len(ok) >= self.limit:
                break
            examined += 1
            sid = self.scene_id_of(folder)
            rel = str(folder.relative_to(self.root)) or "."
            try:
                rec = read_scene(folder, sid, self.support, self.wall_thickness)
            except SkipScene as e:
                reasons[e.reason] += 1
                skipped.append({"scene": rel, "reason": e.reason, "detail": e.detail})
                continue
            ok[sid] = folder
            dropped.update(rec.dropped)
            repaired.extend(rec.repaired)
            support.update(rec.support)
            types[rec.scene_type or "?"] += 1
            for o in rec.scene.objects:
                categories[o.category] += 1
                if o.category in PUSHED and not is_static(o.category, o.static):
                    pushable[o.category] += 1
            s = self.split.split_of_folder(folder) if self.split else None
            if s is None:
                unlisted += 1
            else:
                self._splits[sid] = s
            split_counts[s or "hash"] += 1
        self._folders = ok
        self._report = {
            "root": str(self.root),
            "scenes_found": len(folders),
            "scenes_examined": examined,
            "scenes_read": len(ok),
            "scenes_skipped": len(skipped),
            "skipped_by_reason": dict(sorted(reasons.items())),
            "skipped": skipped[:200],
            "json_repaired": repaired[:200],
            "json_repaired_count": len(repaired),
            "objects": int(sum(categories.values())),
            "objects_by_category": dict(categories.most_common()),
            "pushable_objects_by_category": dict(pushable.most_common()),
            "object_entries_dropped": dict(sorted(dropped.items())),
            "support": dict(sorted(support.items())),
            "scene_types": dict(types.most_common()),
            "split": {
                "file": self.split.path if self.split else None,
                "scenes_by_split": dict(sorted(split_counts.items())),  # 'hash': not listed / no file
                "not_in_split_file": unlisted if self.split else None,
            },
            "limit": self.limit,
        }

    def scene_ids(self) -> list[str]:
        if self._folders is None:
            self._scan()
        return list(self._folders)

    def report(self) -> dict:
        if self._report is None:
            self._scan()
        return self._report

    def folder_of(self, scene_id: str) -> Path:
        if self._folders is None:
            self._scan()
        try:
            return self._folders[scene_id]
        except KeyError:
            raise SunRgbdError(f"{self.root}: no readable scene with id {scene_id!r}") from None

    def read(self, scene_id: str) -> SunRgbdScene:
        return read_scene(self.folder_of(scene_id), scene_id, self.support, self.wall_thickness)

    def load(self, scene_id: str, rng: np.random.Generator) -> SceneImages:
        return load_images(self.read(scene_id))

    def split_of(self, scene_id: str, seed: int) -> str:
        if self._folders is None:
            self._scan()
        return self._splits.get(scene_id) or hash_split(scene_id, seed)
