"""`radar-mjx generate --scene`: a scene file with an imported catalog entry end to end on the cpu
engine (demo of the nearest shape, cross-shape retargeting, replay), and bad scene files refused."""

import os

import pytest
from catalog_entries import can_entry

from radar_mjx import cli
from radar_mjx.commands.replay import replay_episode
from radar_mjx.datasets.episode import read_episode

from factory_common import assert_consistent, manifest

SCENE = """
[scene]
id = "can_bin"
spawn_order = ["bin", "can"]

[[object]]
name = "can"
catalog = "can"          # an imported entry: tests/catalog_entries.py writes it to ./objects/can
color = "red"
x_m = [0.38, 0.60]
y_m = [-0.26, -0.02]

[[object]]
name = "bin"
kind = "container"
x_m = [0.46, 0.56]
y_m = [0.10, 0.28]
yaw_deg = [-45, 45]

[[task]]
forward = ["pick_place(can, bin)"]
"""


@pytest.mark.slow
def test_scene_with_an_imported_object_runs_end_to_end(tmp_path, monkeypatch):
    """2 worlds of a can (a catalog entry no demo was recorded on) put into the container: the cup's demo
    is retrieved by shape and imitated; episodes carry the scene; stored successes hold; replay agrees."""
    can_entry(tmp_path / "objects")
    path = tmp_path / "can_bin.toml"
    path.write_text(SCENE)
    out = str(tmp_path / "run")
    assert cli.main(["generate", "--scene", str(path), "--worlds", "2", "--engine", "cpu", "--episodes", "2",
                     "--duration-s", "0", "--max-control-steps", "1600", "--no-progress", "--out", out]) == 0
    assert_consistent(out)
    rows = manifest(out)
    assert len(rows) >= 2 and {r["task"] for r in rows} == {"can_bin"}
    assert all(r["ground_truth"] for r in rows if r["verdict"])          # no stored false success
    ep = read_episode(os.path.join(out, rows[0]["file"]))
    assert ep.meta["scene"] == SCENE and [o["kind"] for o in ep.meta["objects"]] == ["catalog", "container"]
    assert "mesh" in ep.scene_xml and "file=" not in ep.scene_xml
    monkeypatch.setenv("RADAR_MJX_OBJECTS", str(tmp_path / "objects"))   # replay finds the entry by name
    r = replay_episode(os.path.join(out, rows[0]["file"]))
    assert r["ok"] and r["predicate_same"] and r["max_pos_dev_m"] == 0.0


@pytest.mark.parametrize("text,words", [
    (SCENE.replace('kind = "container"', 'kind = "bucket"'), "object[1].kind: unknown kind 'bucket'"),
    (SCENE.replace('catalog = "can"', 'catalog = "teapot"'), "object[0].catalog: no catalog object 'teapot'"),
    (SCENE.replace('"pick_place(can, bin)"', '"stack(can, bin)"'), "task[0].forward: step 0 stack(can, bin)"),
])
def test_bad_scene_files_exit_2_naming_the_field_and_write_nothing(tmp_path, capsys, text, words):
    can_entry(tmp_path / "objects")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "run"
    rc = cli.main(["generate", "--scene", str(path), "--worlds", "2", "--episodes", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists()
    assert len(err.splitlines()) == 1 and f"{path}:" in err and words in err


def test_scene_and_task_exclude_each_other(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SCENE)
    assert cli.main(["generate", "--scene", str(path), "--task", "push_block", "--out", str(tmp_path / "r")]) == 2
    assert "--scene and --task" in capsys.readouterr().err
