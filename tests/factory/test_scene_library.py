"""A library of one's own for a scene's articulation: `library record --scene` demonstrates its atomic
tasks with the scripted experts (the shipped demos copied in first), retrieval by shape then picks
them, and `generate --library` runs the factory on that library; misuse exits 2 writing nothing."""

import json
import os

import pytest

from radar_mjx import cli
from radar_mjx.datasets.library import DEFAULT_ROOT, Library
from radar_mjx.envs import scene_file, shapes
from radar_mjx.envs.tasks import Subtask
from radar_mjx.planner.oracle import dest_kind

SCENE = "examples/scenes/drawer_and_block.toml"


@pytest.mark.slow
def test_record_the_drawer_then_retrieve_and_generate_with_it(tmp_path, capsys):
    root = str(tmp_path / "lib")
    assert cli.main(["library", "record", "--scene", SCENE, "--root", root, "--task", "open_lid.cabinet",
                     "--demos-per-variant", "1"]) == 0
    lib, shipped = Library.load(root), Library.load(DEFAULT_ROOT)
    new = [d for d in lib.list() if d.id not in {s.id for s in shipped.list()}]
    assert len(lib) == len(shipped) + len(new)
    assert sorted(d.skill for d in new) == ["close_lid", "open_lid"]      # the forward and its LIFO reverse
    base = scene_file.load(SCENE).base
    for skill in ("open_lid", "close_lid"):     # the drawer's own demo is the nearest shape, not the box lid's
        sub = Subtask(skill, "cabinet")
        best = lib.nearest(skill, dest_kind(base.objects, sub), shapes.object_descriptor(base.object("cabinet")), k=1)[0]
        assert best.id in {d.id for d in new}, (skill, best.id)
    capsys.readouterr()
    out = str(tmp_path / "run")
    assert cli.main(["generate", "--scene", SCENE, "--library", root, "--worlds", "1", "--episodes", "0",
                     "--duration-s", "0", "--max-control-steps", "8", "--no-progress", "--no-report", "--out", out]) == 0
    assert json.load(open(os.path.join(out, "summary.json")))["library"] == os.path.abspath(root)


def test_library_and_record_misuse_exit_2_and_write_nothing(tmp_path, capsys):
    root = tmp_path / "lib"
    cases = [
        (["library", "record", "--scene", SCENE], "needs --root"),
        (["library", "record", "--scene", SCENE, "--root", str(root), "--task", "pour.cabinet"], "not an atomic task"),
        (["library", "record", "--task", "open_lid.cabinet", "--root", str(root)], "needs --scene"),
        (["library", "list", "--scene", SCENE], "options of `library record`"),
        (["generate", "--library", str(root), "--worlds", "1", "--task", "push_block", "--out", str(tmp_path / "r")],
         "no affordance library"),
    ]
    for args, msg in cases:
        assert cli.main(args) == 2, args
        assert msg in capsys.readouterr().err, args
    assert not root.exists() and not (tmp_path / "r").exists()
