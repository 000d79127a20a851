"""Every stored label is reproduced by a fresh ``forscene-bench simulate`` of the stored scene JSON.

The builder simulates a scene in memory; ``simulate`` reads the scene JSON the builder stored. The two agree
only if the JSON holds the simulated scene exactly (it once rounded every coordinate to 1e-9 m, and about one
push in ten then moved differently) and the simulator's settled state does not depend on earlier pushes.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import few_outcomes

from benchmark.cli.app import main
from benchmark.data.build import BuildConfig, build_dataset, scene_rng
from benchmark.data.format import LABEL_COLUMNS, load_pushes
from benchmark.scenes.model import load_scene
from benchmark.sources import ProceduralSource

SCENES = 4
SAMPLE = 24


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "ds"
    build_dataset(ProceduralSource(scenes=SCENES), out, BuildConfig(seed=0, outcomes=few_outcomes()), workers=1,
                  progress=False)
    return out, load_pushes(out)


def test_scene_json_holds_the_simulated_scene_exactly(dataset):
    out, _ = dataset
    source = ProceduralSource(scenes=SCENES)
    for sid in source.scene_ids():
        simulated = source.load(sid, scene_rng(0, sid).spawn(2)[0]).scene  # as the builder makes it
        stored = load_scene(out / "scenes" / sid / "scene.json")
        for a, b in zip(simulated.objects, stored.objects, strict=True):
            assert np.array_equal(a.box.center, b.box.center) and np.array_equal(a.box.half_extents, b.box.half_extents)
            assert a.box.yaw == b.box.yaw
        for a, b in zip(simulated.layout.walls, stored.layout.walls, strict=True):
            assert np.array_equal(a, b)
        assert simulated.layout.ceiling_z == stored.layout.ceiling_z


def test_a_fresh_simulate_reproduces_every_sampled_label_sequence(dataset, capsys):
    out, table = dataset
    rng = np.random.default_rng(0)
    rows = table.iloc[np.sort(rng.choice(len(table), min(SAMPLE, len(table)), replace=False))]
    assert rows["seq_len"].max() > 1, "the sample should hold moving pushes"
    mismatches = []
    for _, r in rows.iterrows():
        point = ",".join(repr(float(r[c])) for c in ("impact_x", "impact_y", "impact_z"))
        force = ",".join(repr(float(r[c])) for c in ("force_x", "force_y", "force_z"))
        code = main(["simulate", "--scene", str(out / "scenes" / r["scene_id"] / "scene.json"),
                     "--object", str(int(r["object_id"])), f"--point={point}", f"--force={force}", "--level", "1"])
        assert code == 0
        result = json.loads(capsys.readouterr().out)
        stored = [int(r[c]) for c in LABEL_COLUMNS]
        if result["labels"] != stored or result["ticks"] != int(r["ticks"]):
            mismatches.append((r["push_id"], stored, result["labels"], int(r["ticks"]), result["ticks"]))
    assert not mismatches, f"{len(mismatches)} of {len(rows)} pushes not reproduced: {mismatches[:3]}"
