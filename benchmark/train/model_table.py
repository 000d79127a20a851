"""The zoo's table for ``forscene-bench models``: every registered model's kind, inputs, channels and description,
and each network's trainable parameters as each shipped profile (``configs/*.yaml``) builds it.

Making it means importing the zoo, which imports torch (about 1 s and 300 MB), and building every network, so
``models`` reads a committed snapshot instead, ``benchmark/train/model_table.json``, written by

    python -m benchmark.train.model_table

The snapshot is used only while its ``fingerprint`` is that of the files it is made from (:func:`source_files`):
every module of the packages the ``forscene_bench.models`` entry points name (the zoo, an outside plugin's too),
the shipped profiles, the registry and this module. A model added or edited, a plugin installed or a profile
changed gives another fingerprint: the table is then made afresh, once, and kept in the user cache
(``$FORSCENE_CACHE/models``, else ``$XDG_CACHE_HOME/forscene-bench/models``, else ``~/.cache/...``), so the
next call is fast again. A change elsewhere that changes a count (say, how ``benchmark.train.config`` merges a
profile's ``model_kwargs``) is not seen at run time: ``tests/test_model_table.py`` catches it, as it checks that
the committed snapshot is current and that its counts are those of freshly built networks.

Fast path imports: the standard library and ``benchmark.registry`` (which imports nothing heavy).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from benchmark.files.atomic import write_json
from benchmark.files.user_cache import user_cache_dir
from benchmark.registry import PLUGIN_GROUP, any_registered, list_models, model_info
from benchmark.train.config import resolve_config

TABLE = Path(__file__).with_name("model_table.json")
BENCHMARK = Path(__file__).resolve().parents[1]
OWN_SOURCES = ("registry.py", "train/model_table.py")  # under benchmark/: the contract and the table itself


def profiles_folder() -> Path:
    """The shipped profiles' folder (``benchmark.profiles``: the repository's ``configs/``)."""
    from importlib.resources import files

    return Path(str(files("benchmark.profiles")))


def shipped_profiles() -> list[str]:
    """The names of the shipped profiles, sorted (``paper``, ``quick``)."""
    return sorted(p.stem for p in profiles_folder().glob("*.yaml"))


def _plugin_files(value: str) -> list[tuple[str, Path]]:
    """(label, path) of every module file of the top-level package an entry point's value names (found, not
    imported)."""
    from importlib.util import find_spec

    top = value.split(":")[0].split(".")[0].strip()
    spec = find_spec(top)
    if spec is None:
        return [(f"{top}: not found", Path(os.devnull))]
    if not spec.submodule_search_locations:
        return [(f"{top}.py", Path(spec.origin))]
    return [(f"{top}/{p.relative_to(root).as_posix()}", p) for root in map(Path, spec.submodule_search_locations)
            for p in sorted(root.rglob("*.py")) if "__pycache__" not in p.parts]


def plugin_entry_points() -> list[str]:
    """The ``forscene_bench.models`` entry points as ``name = value``, sorted, each once (a wheel on the path
    beside an editable install lists ``baselines`` twice; the registry imports it once)."""
    from importlib.metadata import entry_points

    return sorted({f"{ep.name} = {ep.value}" for ep in entry_points(group=PLUGIN_GROUP)})


def source_files() -> list[tuple[str, Path]]:
    """(label, path) of every file the table is made from: the plugins' modules, the shipped profiles and
    ``OWN_SOURCES``."""
    files = [(f"benchmark/{name}", BENCHMARK / name) for name in OWN_SOURCES]
    files += [(f"profiles/{p.name}", p) for p in sorted(profiles_folder().glob("*.yaml"))]
    for ep in plugin_entry_points():
        files += _plugin_files(ep.split(" = ", 1)[1])
    return sorted(set(files))


def fingerprint() -> str:
    """16 hex digits naming the sources of the table: the entry points, then each file's label and bytes."""
    h = hashlib.sha256("\n".join(plugin_entry_points()).encode())
    for label, path in source_files():
        h.update(b"\0" + label.encode() + b"\0")
        h.update(path.read_bytes() if path.is_file() else b"(missing)")
    return h.hexdigest()[:16]


# ------------------------------------------------------------------------------------------- making it


def profile_parameters(name: str, profile: str) -> int:
    """The trainable parameters of ``name`` as ``profile`` builds it, counted on torch's meta device (no memory,
    no initialisation: the paper's 131M-parameter AlexNet pair in milliseconds)."""
    import torch

    from benchmark.train.recipe import build_model

    with torch.device("meta"):
        model = build_model(resolve_config(name, profile), pretrained="none")
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def model_row(name: str, profiles: list[str]) -> dict:
    """One model's entry of the table (imports the zoo; counts a network's parameters at each of ``profiles``)."""

    info = model_info(name, count=False)
    contract = info["input_contract"]
    row = {"kind": info["kind"], "inputs": contract["inputs"], "image_channels": contract["image_channels"],
           "force_image_channels": contract["force_image_channels"], "reads": info["reads"],
           "description": info["description"]}
    if info["kind"] == "network":
        row["parameters"] = {p: profile_parameters(name, p) for p in profiles}
    return row


def make_table(profiles: list[str] | None = None) -> dict:
    """The table of every registered model at ``profiles`` (default: every shipped profile), with the fingerprint
    of its sources."""

    profiles = shipped_profiles() if profiles is None else list(profiles)
    return {"fingerprint": fingerprint(), "profiles": profiles,
            "models": {name: model_row(name, profiles) for name in list_models()}}


# ------------------------------------------------------------------------------------------- reading it


def cache_file(fp: str) -> Path:
    """The user cache's copy of the table of fingerprint ``fp``."""
    return user_cache_dir("models") / f"{fp}.json"


def _read(path: Path, fp: str, profile: str) -> dict | None:
    """The table in ``path`` if it is one of fingerprint ``fp`` holding ``profile``; None otherwise."""
    try:
        table = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(table, dict) or table.get("fingerprint") != fp or profile not in table.get("profiles", ()):
        return None
    return table


def _remember(table: dict) -> None:
    """Keep ``table`` in the user cache; a cache that cannot be written is skipped (it only saves time)."""

    try:
        write_json(cache_file(table["fingerprint"]), table)
    except OSError:
        pass


def zoo_table(profile: str) -> dict:
    """The table holding ``profile``: the committed snapshot or the user cache's copy while its fingerprint is
    current (nothing heavy imported), else made afresh (a shipped profile's table is then cached).

    A process that has registered models already (imported the zoo, or registered its own) gets a fresh table:
    what it registered is listed even when no file changed."""

    if any_registered():
        return make_table([profile])
    fp = fingerprint()
    for path in (TABLE, cache_file(fp)):
        table = _read(path, fp, profile)
        if table is not None:
            return table
    if profile not in shipped_profiles():  # a YAML file: counted for this call only
        return make_table([profile])
    table = make_table()
    _remember(table)
    return table


def write_table(path: Path = TABLE) -> dict:
    """Make the table of every shipped profile and write it to ``path`` (the committed snapshot)."""

    table = make_table()
    write_json(path, table)
    return table


if __name__ == "__main__":
    made = write_table()
    print(f"wrote {TABLE}: {len(made['models'])} models, profiles {', '.join(made['profiles'])}, "
          f"fingerprint {made['fingerprint']}")
