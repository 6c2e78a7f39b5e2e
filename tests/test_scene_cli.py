"""Every command that reads a scene refuses one that cannot work: exit 2, one line naming the objects and
the problem, and nothing written (no run folder, image or library)."""

import os

import pytest

from radar_mjx import cli

SAME_SPOT = """
[scene]
id = "same_spot"

[[object]]
name = "cube"
kind = "cube"
x_m = [0.5, 0.5]
y_m = [0.1, 0.1]

[[object]]
name = "nut"
kind = "cube"
color = "blue"
x_m = [0.5, 0.5]
y_m = [0.1, 0.1]

[[object]]
name = "bin"
kind = "container"
y_m = [-0.28, -0.15]
"""


@pytest.mark.parametrize("command", [
    "tasks --scene {scene}",
    "render --scene {scene} --out {work}/scene.png",
    "generate --scene {scene} --worlds 4 --episodes 4 --engine cpu --out {work}/run",
    "generate --scene {scene} --worlds 4 --episodes 4 --engine cpu",           # default: ./runs/<date>-<time>
    "library record --scene {scene} --root {work}/lib --task pick_place.cube.bin",
], ids=["tasks", "render", "generate", "generate-default-out", "library-record"])
def test_two_objects_at_one_spot_exit_2_naming_both_and_write_nothing(tmp_path, capsys, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    scene = tmp_path / "my.toml"
    scene.write_text(SAME_SPOT)
    rc = cli.main(command.format(scene=scene, work=tmp_path).split())
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("radar-mjx")]
    assert rc == 2 and len(lines) == 1, lines
    assert "my.toml:15: object[1].x_m: fixed placements of 'cube'" in lines[0] and "and 'nut'" in lines[0]
    assert "overlap by" in lines[0]
    assert sorted(os.listdir(tmp_path)) == ["my.toml"]
