"""Verify a dataset folder against its manifest: the checksum recomputed from the files.

The manifest's ``checksum`` (:func:`benchmark.data.format.dataset_checksum`) covers every shard file through
the sha256 its ``metadata.json`` records, and the push table. :func:`verify_dataset` hashes every listed file
again and compares: a file edited, truncated or deleted after the build raises :class:`DatasetError` naming
it. Files the build did not list (a training input cache, for example) are not looked at.

Fast path: after a successful check the stamp of every file (size, modification and status-change times in
ns, inode) and its sha256 are kept in ``<dataset>/.verified.json``, with the manifest checksum they belong to
and the time the check began. The next check (``full=False``) re-hashes only the files whose stamp changed, and
those whose stamp was within ``RACY_NS`` of that check's start: a write in the same clock tick as the check
could have left the stamp as it was (git's "racily clean" files). The status-change time cannot be set back
with ``touch`` or ``os.utime``, so an edit that restores a file's size and modification time is still seen;
a copied dataset (new inodes) is hashed again once. The cache is trusted as it is: whoever can rewrite it can
make the fast path accept an edit; ``full=True`` re-hashes everything. A cache of another build (checksum) or
of an older version of this module is ignored. Datasets built before the manifest recorded ``scene_ids`` and
``table_sha256`` are verified too (their shards in sorted order; a changed table is then named with the
shards' records as the alternative).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from benchmark.data.format import (OUTCOME_COLUMNS, dataset_checksum, dataset_id, load_manifest, read_shard_metadata,
                                   sha256_file, shard_content_digest, table_content_digest)
from benchmark.errors import DatasetError
from benchmark.files.atomic import write_json

CACHE_NAME = ".verified.json"
REBUILD = "rebuild it with `forscene-bench data build` (same --seed and --scenes), or pass --no-verify to skip"


RACY_NS = 2_000_000_000  # a stamp this close to the check that took it is not trusted (FAT's 2 s clock tick)


def _stamp(st: os.stat_result) -> list[int]:
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


class _Hashes:
    """sha256 of dataset files, reusing the cached value where the file's stamp is unchanged (and not racy)."""

    def __init__(self, root: Path, checksum: str, use_cache: bool):
        self.root, self.checksum = root, checksum
        self.started_ns = time.time_ns()
        self.old: dict = {}
        self.trusted_before = 0  # stamps with both times before this (ns) are trusted
        if use_cache:
            try:
                cache = json.loads((root / CACHE_NAME).read_text())
                if cache.get("checksum") == checksum and isinstance(cache.get("started_ns"), int):
                    self.old = cache.get("files", {})
                    self.trusted_before = cache["started_ns"] - RACY_NS
            except (OSError, ValueError, AttributeError):
                self.old = {}
        self.new: dict = {}

    def __call__(self, rel: str) -> str:
        path = self.root / rel
        try:
            st = path.stat()
        except FileNotFoundError:
            raise DatasetError(f"{path}: missing (deleted after the build); {REBUILD}") from None
        key = _stamp(st)
        cached = self.old.get(rel)
        fresh = isinstance(cached, list) and len(cached) == len(key) + 1 and cached[:-1] == key \
            and max(st.st_mtime_ns, st.st_ctime_ns) < self.trusted_before
        digest = cached[-1] if fresh else sha256_file(path)
        self.new[rel] = [*key, digest]
        return digest

    def save(self) -> None:
        try:
            write_json(self.root / CACHE_NAME, {"checksum": self.checksum, "started_ns": self.started_ns,
                                                "stamp": ["size", "mtime_ns", "ctime_ns", "inode", "sha256"],
                                                "files": self.new}, indent=None)
        except OSError:  # a read-only dataset: verifying still works, only slower next time
            pass


def verify_dataset(path: str | os.PathLike, full: bool = False) -> dict:
    """Recompute ``path``'s checksum from its files and return its manifest; DatasetError naming the changed file.

    ``full=False`` trusts the cached hash of a file whose stamp (size, times, inode) is unchanged since the last
    check and was not taken in the same moment as a write (see the module docstring); ``full=True`` hashes every
    file."""
    root = Path(path)
    manifest = load_manifest(root)
    hashes = _Hashes(root, str(manifest.get("checksum")), use_cache=not full)
    scenes_dir = root / "scenes"
    ids = manifest.get("scene_ids")
    if ids is None:  # an older manifest: the builder gathered the shards in scene-id order
        ids = sorted(p.name for p in scenes_dir.iterdir() if p.is_dir() and not p.name.startswith(".")) \
            if scenes_dir.is_dir() else []
    expected = manifest.get("counts", {}).get("scenes")
    if expected is not None and len(ids) != expected:
        raise DatasetError(f"{scenes_dir}: {len(ids)} shards, the manifest counts {expected}; {REBUILD}")
    shards = []
    for sid in ids:
        meta = read_shard_metadata(scenes_dir / sid)
        if meta is None or not isinstance(meta.get("files"), dict):
            raise DatasetError(f"{scenes_dir / sid / 'metadata.json'}: missing or unreadable; {REBUILD}")
        for name, recorded in sorted(meta["files"].items()):
            rel = f"scenes/{sid}/{name}"
            if hashes(rel) != recorded:
                raise DatasetError(f"{root / rel}: edited after the build (its sha256 differs from the one in "
                                   f"{scenes_dir / sid / 'metadata.json'}); {REBUILD}")
        shards.append((sid, meta["files"]))
    table = hashes("pushes.parquet")
    recorded_table = manifest.get("table_sha256")
    if recorded_table is not None and table != recorded_table:
        raise DatasetError(f"{root / 'pushes.parquet'}: edited after the build (its sha256 differs from the "
                           f"manifest's table_sha256); {REBUILD}")
    outcomes = None
    if manifest.get("outcomes_sha256") is not None:
        outcomes = hashes("outcomes.parquet")
        if outcomes != manifest["outcomes_sha256"]:
            raise DatasetError(f"{root / 'outcomes.parquet'}: edited after the build (its sha256 differs from the "
                               f"manifest's outcomes_sha256); {REBUILD}")
    if dataset_checksum(shards, table, outcomes) != manifest.get("checksum"):
        suspects = "a shard's metadata.json or the manifest's checksum" if recorded_table is not None else \
            "pushes.parquet or a shard's metadata.json"
        raise DatasetError(f"{root / 'manifest.json'}: field 'checksum' does not match the files ({suspects} was "
                           f"edited after the build); {REBUILD}")
    if full and manifest.get("dataset_id") is not None:
        check_dataset_id(root, manifest, ids)
    hashes.save()
    return manifest


def recompute_dataset_id(path: str | os.PathLike, manifest: dict | None = None, ids: list[str] | None = None) -> str:
    """The dataset ID recomputed from the files' content (decodes every image: about a minute per thousand
    scenes); ``ids``: the shards in order (default: the manifest's ``scene_ids``)."""
    import pandas as pd

    root = Path(path)
    manifest = load_manifest(root) if manifest is None else manifest
    contents = []
    for sid in manifest["scene_ids"] if ids is None else ids:
        meta = read_shard_metadata(root / "scenes" / sid) or {}
        copied = tuple(meta.get("copied", ()))
        contents.append((sid, shard_content_digest(root / "scenes" / sid, copied)))
    return dataset_id(contents, table_content_digest(pd.read_parquet(root / "pushes.parquet")),
                      table_content_digest(pd.read_parquet(root / "outcomes.parquet"), OUTCOME_COLUMNS))


def check_dataset_id(path: str | os.PathLike, manifest: dict, ids: list[str] | None = None) -> None:
    """DatasetError unless the content gives the manifest's dataset ID."""
    got = recompute_dataset_id(path, manifest, ids)
    if got != manifest["dataset_id"]:
        raise DatasetError(f"{Path(path) / 'manifest.json'}: field 'dataset_id' is {manifest['dataset_id'][:12]}, the "
                           f"files' content gives {got[:12]}; {REBUILD}")
