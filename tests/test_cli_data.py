"""Bad input to the data commands: one clear message naming the file and the field, exit code 2, nothing written."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from benchmark.cli import main

FIGURE2 = json.loads((Path(__file__).parent / "scenes" / "figure2.json").read_text())


def _write(tmp_path, scene) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    return path


def _simulate(path, *extra, force="0.5,0,0"):
    return main(["simulate", "--scene", str(path), "--object", "4", "--point=-0.4,1.2,0.2", "--force", force, *extra])


def _mutate(fn):
    scene = copy.deepcopy(FIGURE2)
    fn(scene)
    return scene


BAD_SCENES = {
    "missing field": (_mutate(lambda s: s["objects"][3].pop("half_extents")), "objects[3].half_extents", "missing"),
    "missing camera K": (_mutate(lambda s: s["camera"].pop("K")), "camera.K", "missing"),
    "NaN size": (_mutate(lambda s: s["objects"][3].__setitem__("half_extents", [0.2, float("nan"), 0.2])),
                 "objects[3].half_extents[1]", "finite"),
    "negative size": (_mutate(lambda s: s["objects"][3].__setitem__("half_extents", [0.2, -0.2, 0.2])),
                      "objects[3].half_extents[1]", "> 0"),
    "unknown category": (_mutate(lambda s: s["objects"][3].__setitem__("category", "spaceship")),
                         "objects[3].category", "spaceship"),
    "duplicate id": (_mutate(lambda s: s["objects"][0].__setitem__("id", 4)), "objects[3].id", "duplicate"),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_bad_scene_json(case, tmp_path, capsys):
    scene, field, problem = BAD_SCENES[case]
    path = _write(tmp_path, scene)
    assert _simulate(path) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert captured.out == ""  # nothing printed as a result
    assert len(err.splitlines()) == 1, err
    assert str(path) in err and f"'{field}'" in err and problem in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]  # nothing written


def test_invalid_json_names_the_line(tmp_path, capsys):
    path = tmp_path / "scene.json"
    path.write_text('{"scene_id": "x",\n "camera": }')
    assert _simulate(path) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "line 2" in err


def test_object_id_not_in_scene(tmp_path, capsys):
    path = _write(tmp_path, FIGURE2)
    code = main(["simulate", "--scene", str(path), "--object", "99", "--point", "0,0,0", "--force", "1,0,0"])
    assert code == 2
    err = capsys.readouterr().err
    assert "no object with id 99" in err and "figure2" in err and "1, 2, 3" in err


@pytest.mark.parametrize("force", ["1,0", "a,b,c", "1,,0", "1,0,0,0", "nan,0,0"])
def test_malformed_force_string(force, tmp_path, capsys):
    path = _write(tmp_path, FIGURE2)
    assert _simulate(path, force=force) == 2
    err = capsys.readouterr().err
    assert "--force" in err and repr(force) in err


def test_build_refuses_a_folder_of_another_format_version(tmp_path, capsys):
    out = tmp_path / "old"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"format_version": "forscene-dataset/0", "counts": {}}))
    before = (out / "manifest.json").read_bytes()
    assert main(["data", "build", "--scenes", "3", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(out / "manifest.json") in err and "format_version" in err and "forscene-dataset/0" in err
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json"] and (out / "manifest.json").read_bytes() == before


def test_info_and_show_on_a_missing_folder(tmp_path, capsys):
    assert main(["data", "info", str(tmp_path / "nope")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
    assert main(["data", "show", str(tmp_path / "nope"), "--sample", "0", "--out", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()


def test_build_info_show_end_to_end(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["data", "build", "--scenes", "3", "--workers", "1", "--out", str(out), "--quiet"]) == 0
    assert "3 scenes" in capsys.readouterr().out
    assert main(["data", "info", str(out)]) == 0
    info = capsys.readouterr().out
    assert "sequence length" in info and "pushes by category" in info and "distinct sequence patterns" in info
    import cv2
    import pandas as pd

    push_id = pd.read_parquet(out / "pushes.parquet")["push_id"].iloc[0]
    assert main(["data", "show", str(out), "--sample", push_id, "--out", str(tmp_path / "s.png")]) == 0
    picture = cv2.imread(str(tmp_path / "s.png"))[:, :, ::-1]  # RGB
    assert picture.shape == (480 + 58, 640 + 480, 3)  # the image and the zoomed object side by side, a caption
    caption = picture[480:]
    assert (caption > 200).all(axis=2).mean() > 0.9  # a white strip with text: nothing of the drawing runs into it
    r, g, b = (picture[:480, :640, i].astype(int) for i in range(3))
    assert ((r > 200) & (g < 60) & (b > 170)).sum() > 20  # the force arrow in magenta
    assert main(["data", "show", str(out), "--sample", "no/such/push", "--out", str(tmp_path / "t.png")]) == 2
    assert "no/such/push" in capsys.readouterr().err


@pytest.mark.parametrize("scenes", ["1", "2"])
def test_build_refuses_fewer_scenes_than_splits(tmp_path, capsys, scenes):
    out = tmp_path / "ds"
    assert main(["data", "build", "--scenes", scenes, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--scenes {scenes}" in err[0] and "3 scenes or more" in err[0]
    assert not out.exists()


# ------------------------------------------------------------------------- simulate --data DIR --push ID

STOP = 17  # the label of a step without motion (docs/dataset.md)


def _simulate_stored(capsys, data, push_id, *extra):
    code = main(["simulate", "--data", str(data), "--push", push_id, *extra])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _stored_rows(data):
    """A few pushes of every split, moving and not, as the build wrote them (read with pandas, not the suite)."""
    import pandas as pd

    table = pd.read_parquet(data / "pushes.parquet")
    picks = [group.sort_values("seq_len").iloc[[0, -1]] for _, group in table.groupby("split")]
    picks.append(table[table["touched_object"] | table["touched_wall"]].head(2))  # the scene decided them
    return pd.concat(picks).drop_duplicates("push_id")


def test_a_stored_push_re_simulates_to_its_stored_label(tiny_dataset, capsys):
    rows = _stored_rows(tiny_dataset)
    assert rows["seq_len"].max() > 1 and rows["seq_len"].min() == 1 and len(rows) >= 6
    for _, row in rows.iterrows():
        code, out, err = _simulate_stored(capsys, tiny_dataset, row["push_id"])
        assert code == 0, err
        result = json.loads(out)
        stored = [int(row[f"label_{t}"]) for t in range(6)]
        assert result["push_id"] == row["push_id"] and result["scene"] == row["scene_id"]
        assert result["labels"] == stored and result["stored_labels"] == stored and result["agrees"] is True
        assert result["ticks"] == result["stored_ticks"] == int(row["ticks"])
        events = result["events"]
        assert (events["moved"], events["touched_wall"], events["fell"], events["toppled"]) == \
            (bool(row["moved"]), bool(row["touched_wall"]), bool(row["fell"]), bool(row["toppled"]))
        assert ",".join(map(str, events["touched_objects"])) == row["touched_objects"]
        assert result["free_space_labels"] == [int(row[f"free_label_{t}"]) for t in range(6)]


def test_a_stored_push_is_re_simulated_with_the_physics_of_its_manifest(tiny_dataset, tmp_path, capsys):
    """A copy whose manifest says every box weighs 1000 kg: the stored impulses (at most 3.6 N s) then move nothing
    faster than 3.6 mm/s, under the 5 cm/s stop speed, so the re-run stops at once and disagrees with the label."""
    import shutil

    row = _stored_rows(tiny_dataset).sort_values("seq_len").iloc[-1]
    copy = tmp_path / "heavy"
    (copy / "scenes" / row["scene_id"]).mkdir(parents=True)
    shutil.copy2(tiny_dataset / "pushes.parquet", copy / "pushes.parquet")
    shutil.copy2(tiny_dataset / "scenes" / row["scene_id"] / "scene.json", copy / "scenes" / row["scene_id"])
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    manifest["build"]["physics"]["mass"] = 1000.0
    (copy / "manifest.json").write_text(json.dumps(manifest))
    code, out, err = _simulate_stored(capsys, copy, row["push_id"])
    assert code == 0, err
    result = json.loads(out)
    assert result["labels"] == [STOP] * 6 and result["agrees"] is False
    assert result["stored_labels"] == [int(row[f"label_{t}"]) for t in range(6)] != [STOP] * 6


def test_an_unknown_push_id_is_named_with_its_dataset(tiny_dataset, capsys):
    code, out, err = _simulate_stored(capsys, tiny_dataset, "proc-999999/1/0/1")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "'proc-999999/1/0/1'" in err and str(tiny_dataset) in err


@pytest.mark.parametrize("argv, names", [
    (["--data", "D"], ["--push"]),
    (["--push", "p/1/0/1"], ["--data"]),
    (["--data", "D", "--push", "p/1/0/1", "--scene", "s.json", "--object", "3"], ["--data", "--scene", "--object"]),
    (["--scene", "s.json", "--object", "3"], ["--point", "--force", "--data"]),
])
def test_simulate_takes_one_form_or_the_other(argv, names, capsys):
    assert main(["simulate", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(n in err[0] for n in names), err
