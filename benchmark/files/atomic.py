"""Atomic writes: a reader sees the old file (or folder) or the new one, never half of one.

Every file the suite writes goes through here: written under a temporary name in the target's own folder
(same file system, so the final ``os.replace`` is atomic), then renamed into place. A process killed midway
leaves at most a hidden temporary (``.<name>.tmp-<pid>-<random>``), which :func:`clean_stale_temporaries`
removes on the next run.

    write_bytes(path, data)             write_text(path, text)           write_json(path, obj)
    with atomic_path(path) as tmp: ...  # any writer that takes a path (parquet, torch.save, savefig)
    with atomic_folder(path, overwrite=False) as tmp: ...  # a whole folder, renamed into place at the end

Where a name comes from a file (a scene id, a source), :func:`safe_component` refuses what is not one plain
folder name and :func:`path_inside` refuses a path that leaves the folder the user named; before a command writes
anything, :func:`check_output_folder` checks that its output folder is (or can be made) a writable folder.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

from benchmark.errors import ForSceneError, UserError

TMP_MARK = ".tmp-"  # every temporary name holds this (and starts with a dot)


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success it replaces ``path``, on error it is removed.

    The temporary keeps ``path``'s suffix (``.png``, ``.parquet``), so writers that choose a format from the
    name still work."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path).with_suffix(path.suffix) if path.suffix else _tmp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | os.PathLike, obj, indent: int | None = 1) -> Path:
    return write_text(path, json.dumps(obj, indent=indent) + "\n")


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yields an empty temporary folder beside ``path``; on success it becomes ``path``.

    An existing ``path`` is replaced only with ``overwrite=True`` (FileExistsError otherwise, checked before
    anything is written); it is moved aside first and deleted only once the new folder is in place. On error
    the temporary folder is removed and ``path`` is untouched."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    tmp.mkdir()
    try:
        yield tmp
        if path.exists():
            if not overwrite:
                raise FileExistsError(f"{path}: appeared while it was being written")
            old = _tmp_name(path)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def pid_alive(pid: int) -> bool:
    """Process ``pid`` exists (signal 0 reaches it, or it belongs to another user)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove temporaries in ``folder`` (not recursive) left by processes that no longer run; returns them."""
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        if not (p.name.startswith(".") and TMP_MARK in p.name):
            continue
        try:
            pid = int(p.name.split(TMP_MARK, 1)[1].split("-", 1)[0])
        except ValueError:
            continue
        if pid != os.getpid() and not pid_alive(pid):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            removed.append(p)
    return removed


# ---- names from files, output folders ----------------------------------------------------------------------
def safe_component(name, what: str, error: type[ForSceneError] = UserError) -> str:
    """``name`` if it is one plain file or folder name; ``error`` naming ``what`` otherwise.

    Refused: empty, ``.`` / ``..``, a separator (``/`` or ``\\``), a NUL, a leading dot (hidden: our temporaries
    start with one), and names over 255 bytes. Nothing is rewritten: a refused name is the user's to fix."""
    text = name if isinstance(name, str) else None
    problem = None
    if text is None:
        problem = "is not a string"
    elif not text or text in (".", ".."):
        problem = "is empty, '.' or '..'"
    elif "/" in text or "\\" in text or "\0" in text:
        problem = "holds a path separator or NUL"
    elif text.startswith("."):
        problem = "starts with a dot"
    elif len(text.encode("utf-8", "surrogatepass")) > 255:
        problem = "is longer than 255 bytes"
    if problem:
        raise error(f"{what} {name!r} {problem}: it must be one plain folder name (it names a folder to write)")
    return text


def path_inside(root: str | os.PathLike, relative: str | os.PathLike, what: str,
                error: type[ForSceneError] = UserError) -> Path:
    """``root / relative``, refused (``error`` naming ``what``) if it is absolute or resolves outside ``root``
    (``..``, or a symbolic link inside ``root`` that points out of it)."""
    root, relative = Path(root), Path(relative)
    if relative.is_absolute() or ".." in relative.parts:
        raise error(f"{what} {str(relative)!r}: an absolute path or '..' would write outside {root}")
    target = root / relative
    base = root.resolve()
    if not target.resolve().is_relative_to(base):
        raise error(f"{what} {str(relative)!r}: {target} resolves to {target.resolve()}, outside {base}")
    return target


def check_output_folder(path: str | os.PathLike, what: str, error: type[ForSceneError] = UserError) -> Path:
    """``error`` naming ``what`` unless ``path`` is a folder we can write in, or does not exist yet and can be
    created (its nearest existing parent is a writable folder). Probes by creating and removing a temporary file,
    so read-only mounts and ACLs count; creates nothing that stays."""
    import tempfile

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise error(f"{what} {path}: exists and is not a folder")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise error(f"{what} {path}: {probe} is not a folder, so {path} cannot be created")
    try:
        fd, name = tempfile.mkstemp(prefix=f".probe{TMP_MARK}{os.getpid()}-", dir=probe)
    except OSError as e:
        where = "" if probe == path else f" (its parent {probe} is where it would be created)"
        raise error(f"{what} {path}: not writable{where}: {e.strerror or e}") from None
    os.close(fd)
    os.unlink(name)
    return path
