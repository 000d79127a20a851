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
