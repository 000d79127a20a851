"""``forscene-bench models`` reads the committed zoo table (``benchmark/train/model_table.json``) without importing
torch; the table must be current and hold the parameter counts of freshly built networks at every shipped profile,
and a stale one is made afresh (then cached) instead of being shown."""

from __future__ import annotations

import functools
import json
import os
import re
import subprocess
import sys

import pytest

from benchmark.registry import list_models, model_entry
from benchmark.train import model_table

PROFILES = ("quick", "paper")
REGENERATE = "out of date: run `python -m benchmark.train.model_table` and commit benchmark/train/model_table.json"


@functools.cache
def fresh_count(name: str, profile: str) -> int:
    """Trainable parameters of ``name`` built from the registry with the profile's model_kwargs (on the meta
    device: the shapes are those of a real build)."""
    import torch

    from benchmark.registry import create_model
    from benchmark.train.config import resolve_config

    with torch.device("meta"):
        model = create_model(name, **resolve_config(name, profile).model_kwargs)
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def committed() -> dict:
    return json.loads(model_table.TABLE.read_text())


def models_in_subprocess(env_cache, *argv, before: str = "pass") -> tuple[str, bool]:
    """(stdout of ``models ARGV`` in a fresh interpreter, whether torch got imported); ``before``: code run first."""
    code = (f"import sys; from benchmark.cli import main; {before}; rc = main({list(argv)!r}); "
            "print('torch imported:', 'torch' in sys.modules); sys.exit(rc)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "FORSCENE_CACHE": str(env_cache)})
    assert proc.returncode == 0, proc.stderr[-2000:]
    out, last = proc.stdout.rstrip().rsplit("\n", 1)
    return out, last == "torch imported: True"


def printed_parameters(out: str) -> dict[str, str]:
    """{network: its parameters cell} of a ``models`` listing."""
    return {m.group(1): m.group(2) for m in re.finditer(r"^(\S+)\s+network\s.*?\s(\d+\.\dM)\s", out, re.M)}


def test_the_committed_table_is_current():
    assert committed()["fingerprint"] == model_table.fingerprint(), f"benchmark/train/model_table.json is {REGENERATE}"
    assert committed()["profiles"] == sorted(PROFILES)


@pytest.mark.parametrize("profile", PROFILES)
def test_the_committed_counts_are_those_of_freshly_built_networks(profile):
    table = committed()["models"]
    assert sorted(table) == list_models(), f"the models of benchmark/train/model_table.json are {REGENERATE}"
    for name in list_models("network"):
        assert table[name]["parameters"][profile] == fresh_count(name, profile), (name, profile, REGENERATE)


def test_the_committed_contracts_are_the_registrys():
    for name, row in committed()["models"].items():
        entry = model_entry(name)
        assert (row["kind"], row["description"], row["inputs"], row["reads"]) == \
            (entry.kind, entry.description, list(entry.inputs), entry.reads), (name, REGENERATE)
        assert (row["image_channels"], row["force_image_channels"]) == (entry.image_channels, entry.force_channels)


@pytest.mark.parametrize("profile", PROFILES)
def test_models_lists_the_profiles_counts_without_importing_torch(profile, tmp_path):
    out, torch_imported = models_in_subprocess(tmp_path / "empty-cache", "models", "--profile", profile)
    assert not torch_imported
    assert f"parameters ({profile})" in out
    expected = {name: f"{fresh_count(name, profile) / 1e6:.1f}M" for name in list_models("network")}
    assert printed_parameters(out) == expected
    assert not (tmp_path / "empty-cache").exists()  # the committed table answered; nothing cached


def test_a_stale_table_is_made_afresh_once_then_read_from_the_cache(tmp_path):
    stale = tmp_path / "stale.json"
    stale.write_text(json.dumps({**committed(), "fingerprint": "0" * 16,
                                 "models": {"alexnet": {**committed()["models"]["alexnet"], "parameters":
                                                        {"quick": 1, "paper": 1}}}}))
    point_at_stale = f"import benchmark.train.model_table as t; t.TABLE = __import__('pathlib').Path({str(stale)!r})"
    cache = tmp_path / "cache"
    first, torch_imported = models_in_subprocess(cache, "models", before=point_at_stale)
    assert torch_imported  # made afresh: the zoo imported, every network built
    assert printed_parameters(first)["alexnet"] == f"{fresh_count('alexnet', 'quick') / 1e6:.1f}M"  # not the stale 1
    assert sorted(p.name for p in (cache / "models").iterdir()) == [f"{model_table.fingerprint()}.json"]
    again, torch_imported = models_in_subprocess(cache, "models", before=point_at_stale)
    assert not torch_imported and again == first


def test_a_model_registered_in_the_process_is_listed(monkeypatch, capsys):
    import torch

    from benchmark import cli, registry

    class ForceOnly(torch.nn.Module):  # 9 x 2 + 2 = 20 parameters
        def __init__(self, **profile_kwargs):
            super().__init__()
            self.fc = torch.nn.Linear(9, 2)

        def forward(self, batch):
            return self.fc(batch["force_vector"])

    list_models()  # the zoo registered first
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # restored after the test
    monkeypatch.setattr(registry, "_PARAM_COUNTS", dict(registry._PARAM_COUNTS))
    registry.register_model("test_only_net", description="a test network",
                            input_contract=("rgb", "force_vector"))(ForceOnly)
    assert cli.main(["models"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("test_only_net"))
    assert row.split()[:5] == ["test_only_net", "network", "rgb", "+", "force_vector"]
    assert " 3+0 " in row and " 0.0M " in row and row.endswith("a test network")
    assert model_table.make_table(["quick"])["models"]["test_only_net"]["parameters"] == {"quick": 20}
