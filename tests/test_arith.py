"""The build's two arithmetics (benchmark.arith): numpy's, and a fixed order of separately rounded IEEE operations.

Expected values are worked out by hand from IEEE double rounding (53-bit significands), not by the code."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from benchmark import arith
from benchmark.data.build import BuildConfig, build_config_of, build_digest
from benchmark.errors import DatasetError
from benchmark.sources import ProceduralSource

EPS30 = 2.0 ** -30


def test_outside_any_context_the_arithmetic_is_numpys():
    assert arith.mode() == "numpy" and not arith.fixed()
    a, b = np.arange(9.0).reshape(3, 3) / 7, np.arange(3.0) + 0.1
    assert np.array_equal(arith.matmul(a, b), a @ b)
    assert arith.norm(b) == float(np.linalg.norm(b))


def test_the_context_sets_and_restores_the_mode():
    with arith.arithmetic("fixed"):
        assert arith.fixed()
        with arith.arithmetic("numpy"):
            assert arith.mode() == "numpy"
        assert arith.fixed()
    assert arith.mode() == "numpy"
    with pytest.raises(RuntimeError), arith.arithmetic("fixed"):
        raise RuntimeError("inside")
    assert arith.mode() == "numpy"  # restored by an exception too


def test_the_mode_is_per_thread():
    seen = []
    with arith.arithmetic("fixed"):
        t = threading.Thread(target=lambda: seen.append(arith.mode()))
        t.start()
        t.join()
    assert seen == ["numpy"]


def test_an_unknown_mode_is_refused_by_name():
    with pytest.raises(ValueError, match="'fast'"):
        with arith.arithmetic("fast"):
            pass
    with pytest.raises(ValueError, match="BuildConfig.arithmetic.*'fma'"):
        BuildConfig(arithmetic="fma")


def test_fixed_products_round_each_multiplication_on_its_own():
    # (1 + 2^-30)(1 - 2^-30) = 1 - 2^-60 exactly, which rounds to 1.0; minus 1 then gives 0. A fused
    # multiply-add keeps the product exact and gives -2^-60.
    a = np.array([1 + EPS30, 1.0])
    b = np.array([1 - EPS30, -1.0])
    assert arith.fixed_matmul(a, b) == 0.0


def test_fixed_products_sum_in_index_order():
    # 1e16 + 1 rounds back to 1e16 (the spacing of doubles there is 2), so ((1e16 + 1) - 1e16) = 0; any other
    # order that adds the 1 last gives 1.
    a = np.array([1e16, 1.0, -1e16])
    ones = np.ones(3)
    assert arith.fixed_matmul(a, ones) == 0.0
    assert arith.fixed_matmul(a[[0, 2, 1]], ones) == 1.0


def test_fixed_products_of_every_shape_agree_with_hand_sums():
    A = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])  # small integers: every order gives the exact value
    B = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    v = np.array([1.0, -1.0, 2.0])
    assert arith.fixed_matmul(A, B).tolist() == [[4.0, 7.0], [10.0, 16.0]]
    assert arith.fixed_matmul(A, v).tolist() == [5.0, 11.0]
    assert arith.fixed_matmul(v, B).tolist() == [3.0, 0.0]
    assert arith.fixed_matmul(np.stack([A, 2 * A]), B).shape == (2, 2, 2)
    assert arith.fixed_matmul(A.astype(np.float32), B.astype(np.float32)).dtype == np.float32
    with pytest.raises(ValueError, match=r"\(2, 3\) and \(2,\)"):
        arith.fixed_matmul(A, np.ones(2))


def test_fixed_lengths_and_angles():
    with arith.arithmetic("fixed"):
        assert arith.norm([3.0, 4.0, 12.0]) == 13.0
        assert arith.row_norms(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, -2.0]])).tolist() == [[5.0], [2.0]]
        assert arith.arccos_deg(np.array([1.0, 0.0, -1.0])).tolist() == [0.0, 90.0, 180.0]
        assert arith.matmul(np.array([1 + EPS30, 1.0]), np.array([1 - EPS30, -1.0])) == 0.0


def test_the_default_arithmetic_keeps_the_build_digest_of_earlier_builds():
    """``arithmetic`` is absent from a default build's settings, so a build made before it existed keeps its
    digest (and resumes); a fixed build records it and has another digest."""
    source = ProceduralSource(scenes=3)
    default, fixed = BuildConfig(), BuildConfig(arithmetic="fixed")
    assert "arithmetic" not in default.to_dict() and fixed.to_dict()["arithmetic"] == "fixed"
    assert build_digest(source, default) != build_digest(source, fixed)
    manifest = {"build": json.loads(json.dumps(fixed.to_dict()))}
    assert build_config_of(manifest, "m.json").arithmetic == "fixed"
    assert build_config_of({"build": default.to_dict()}, "m.json").arithmetic == "numpy"
    bad = {"build": {**default.to_dict(), "arithmetic": "fast"}}
    with pytest.raises(DatasetError, match=r"m.json: field 'build.arithmetic'.*'fast'"):
        build_config_of(bad, "m.json")


def test_the_build_command_offers_every_mode_with_numpy_the_default():
    from benchmark.cli.data import ARITHMETIC_MODES

    assert set(ARITHMETIC_MODES) == set(arith.MODES) and ARITHMETIC_MODES[0] == arith.DEFAULT


@pytest.fixture(scope="module")
def fixed_build(tmp_path_factory):
    """A 3-scene build with the fixed arithmetic (a few seconds)."""
    from benchmark.data.build import OutcomeConfig, build_dataset

    out = tmp_path_factory.mktemp("fixed") / "data"
    build_dataset(ProceduralSource(scenes=3), out, BuildConfig(seed=0, outcomes=OutcomeConfig(samples=2),
                                                               arithmetic="fixed"), workers=1, progress=False)
    return out


def test_a_fixed_build_records_its_arithmetic_and_data_info_names_it(fixed_build, capsys):
    from benchmark import cli

    manifest = json.loads((fixed_build / "manifest.json").read_text())
    assert manifest["build"]["arithmetic"] == "fixed"
    assert cli.main(["data", "info", str(fixed_build), "--no-verify"]) == 0
    assert "fixed arithmetic" in capsys.readouterr().out.splitlines()[0]


def test_a_re_simulated_push_of_a_fixed_build_repeats_its_label(fixed_build):
    """``simulate --push`` computes in the dataset's arithmetic: every stored push of the first test scene
    comes out with its stored label (outside the context, the push would be simulated with numpy's)."""
    import pandas as pd

    from benchmark.cli.data import _stored_push, simulate_push
    from benchmark.data.format import LABEL_COLUMNS

    table = pd.read_parquet(fixed_build / "pushes.parquet")
    rows = table[table["scene_id"] == table.loc[table["split"] == "test", "scene_id"].iloc[0]]
    assert len(rows) > 0
    for push_id in rows["push_id"]:
        manifest, row, scene = _stored_push(fixed_build, push_id)
        config = build_config_of(manifest, "manifest.json")
        assert config.arithmetic == "fixed"
        got = simulate_push(scene, int(row["object_id"]), row[["impact_x", "impact_y", "impact_z"]].tolist(),
                            row[["force_x", "force_y", "force_z"]].to_numpy(float), config)
        assert got["labels"] == [int(row[c]) for c in LABEL_COLUMNS], push_id
        assert arith.mode() == "numpy"  # the context ends with the call
