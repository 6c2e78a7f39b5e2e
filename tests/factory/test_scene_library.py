"""A library of one's own for a scene's articulation: `library record --scene` demonstrates its atomic
tasks with the scripted experts (the shipped demos copied in first), retrieval by shape then picks
them, and `generate --library` runs the factory on that library; misuse exits 2 writing nothing."""

import json
import os

import mujoco
import numpy as np
import pytest

from radar_mjx import cli, evaluate
from radar_mjx.datasets.library import DEFAULT_ROOT, Library
from radar_mjx.envs import predicates, scene, scene_file, shapes, spawn
from radar_mjx.envs.tasks import Subtask
from radar_mjx.library_record import goal_held_at_start
from radar_mjx.envs.tasks import dest_kind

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


def _drawer_q(lib: Library, demo_id: str) -> np.ndarray:
    """The drawer's slide (m, 0 = shut) over a demo, from its tracked body poses."""
    ep = lib.episode(demo_id)
    names = list(ep.body_names)
    cab, box = names.index("cabinet"), names.index("cabinet_drawer_box")
    w, x, y, z = ep.body_quat[0, cab]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return -(ep.body_pos[:, box, :2] - ep.body_pos[:, cab, :2]) @ np.array([np.cos(yaw), np.sin(yaw)])


def test_a_subtask_whose_goal_holds_when_it_begins_is_no_demo():
    """goal_held_at_start on two worlds of the drawer scene, one shut, one pulled out: closing holds at
    the start only where the drawer is already shut, opening nowhere."""
    sc = scene_file.load(SCENE)
    task = {t.id: t for t in sc.proposals}["close_lid.cabinet"]
    m, info, _ = scene.build_scene(task.objects)
    qpos, mpos, mquat = spawn.initial_state(task, info, spawn.sample_layouts(task, spawn.world_keys(0, 2)))
    sds = []
    for w, q in enumerate((0.0, 0.12)):
        d = mujoco.MjData(m)
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[w], mpos[w], mquat[w]
        d.qpos[info.hinge_qadr["cabinet"]] = q
        mujoco.mj_forward(m, d)
        sds.append(d.sensordata.copy())
    rec = {"sensordata": np.stack([sds, sds]), "subtask": np.array([0, 0])}     # [T=2, W=2, ns]
    init = np.stack(sds)
    assert goal_held_at_start(task, info, rec, "forward", 0, 0, init)           # shut: nothing to close
    assert not goal_held_at_start(task, info, rec, "forward", 0, 1, init)       # pulled out
    assert not goal_held_at_start(task, info, rec, "reverse", 0, 0, init)       # the reverse opens it


@pytest.mark.slow
def test_the_drawer_closes_shut_after_opening_with_a_recorded_library(tmp_path, capsys):
    """Recording every drawer task of the scene (its drawer starts shut) keeps no close in which nothing
    moves: that demo, first by id among equal shapes, was imitated on an open drawer and closed nothing
    (the hand pinched air 10 cm from the handle, the drawer stayed 10-12 cm out). Every recorded demo
    moves the drawer its full travel, the close ends shut, and the retargeted open and its LIFO close on
    a seeded world end within the entry's 1 cm of shut."""
    root = str(tmp_path / "lib")
    assert cli.main(["library", "record", "--scene", SCENE, "--root", root, "--task",
                     "open_lid.cabinet,close_lid.cabinet", "--demos-per-variant", "1"]) == 0
    assert "skipped close_lid-close_lid.cabinet-forward0-s100w0" in capsys.readouterr().out
    lib, shipped = Library.load(root), Library.load(DEFAULT_ROOT)
    new = [d.id for d in lib.list() if d.id not in {s.id for s in shipped.list()}]
    assert sorted(new) == ["close_lid-open_lid.cabinet-reverse0-s100w0", "open_lid-close_lid.cabinet-reverse0-s100w0",
                           "open_lid-open_lid.cabinet-forward0-s100w0"]
    for demo_id in new:
        q = _drawer_q(lib, demo_id)
        assert abs(q[-1] - q[0]) > 0.11, (demo_id, q[0], q[-1])
    assert abs(_drawer_q(lib, "close_lid-open_lid.cabinet-reverse0-s100w0")[-1]) < 0.002
    sc = scene_file.load(SCENE)
    task = {t.id: t for t in sc.proposals}["open_lid.cabinet"]
    res = evaluate.run_executor(task, worlds=1, seed=0, library=lib, reverse=True, record=True)
    _, info, _ = scene.build_scene(task.objects)
    q_end = predicates.readout(info, res.trace[-1][1]).lid[:, info.object_index("cabinet")]
    assert res.demos[1] == "close_lid-open_lid.cabinet-reverse0-s100w0"
    assert res.forward.all() and res.reverse.all() and abs(q_end[0]) <= 0.01, (res.summary(), q_end)
