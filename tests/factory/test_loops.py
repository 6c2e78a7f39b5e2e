"""Factory loops: a forward plan that starts away from home goes home first, and a scene that
keeps failing its forward plans is respawned with the arm back home."""

import dataclasses
import os

import numpy as np
import pytest
from factory_common import manifest

from radar_mjx import cli, config, factory, fsm, task_group
from radar_mjx.datasets.episode import read_episode
from radar_mjx.envs import scene


@pytest.fixture(scope="module")
def looped(tmp_path_factory):
    """2 worlds of container_block until each has looped B -> C -> B at least once."""
    out = str(tmp_path_factory.mktemp("loops") / "run")
    assert cli.main(["generate", "--worlds", "2", "--task", "container_block", "--episodes", "8",
                     "--duration-s", "0", "--max-control-steps", "12000", "--no-progress", "--out", out]) == 0
    return out


@pytest.mark.slow
def test_loop_forward_starts_with_the_homing_motion(looped):
    rows = [r for r in manifest(looped) if r["kind"] == "forward" and r["loop_index"] >= 1]
    assert rows, "no forward episode of a second loop was stored"
    q_home = np.asarray(scene.Q_HOME)
    for r in rows:
        ep = read_episode(os.path.join(looped, r["file"]))
        arm = ep.joint_pos[:, :7]
        # The reverse left the arm away from home; homing ends at step HOME_STEPS with the arm home
        # (up to tracking lag) and the gripper commanded open throughout.
        assert np.abs(arm[0] - q_home).max() > task_group.HOME_TOL_RAD
        end = task_group.HOME_STEPS          # joint_pos[end - 1]: after the last homing command
        assert np.abs(arm[end - 1] - q_home).max() < 0.05, np.abs(arm[end - 1] - q_home).max()
        assert np.all(ep.grip_cmd[:end] == 1.0)
        # ... and it lifts before it moves: the hand's height rises over the lift phase.
        z = ep.ee_pose[:, 2, 3]
        assert z[task_group.HOME_LIFT_STEPS] > z[0] + 0.5 * task_group.HOME_LIFT_M


@pytest.mark.slow
def test_first_forward_from_home_does_not_home(looped):
    rows = [r for r in manifest(looped) if r["kind"] == "forward" and r["loop_index"] == 0]
    ep = read_episode(os.path.join(looped, rows[0]["file"]))
    # From home the executor starts at once: the arm is moving toward its first target within a chunk.
    assert np.abs(ep.joint_pos[0, :7] - np.asarray(scene.Q_HOME)).max() < task_group.HOME_TOL_RAD
    assert np.abs(ep.joint_pos[task_group.HOME_STEPS, :7] - np.asarray(scene.Q_HOME)).max() > 0.05


def test_scene_failing_forward_twice_is_respawned_with_arm_home(tmp_path):
    """An executor that cannot grasp (its demos' gripper never closes) fails every forward with
    the scene left as it was: after MAX_FORWARD_FAILURES failures in a row the world is
    respawned, the cause counted, and its held arm command is home again."""
    cfg = config.FactoryConfig(worlds=2, task="container_block", episodes=0, duration_s=0, max_control_steps=12000,
                                progress=False,
                                out=str(tmp_path / "fail"))
    cfg.validate()
    fac = factory.Factory(cfg, config.prepare_run_dir(cfg))
    for g in fac.groups:   # every demo's gripper stays open
        def no_grasp(library, ids, task, sub, real=g.executor.context, **kw):
            row = real(library, ids, task, sub, **kw)
            return dataclasses.replace(row, ctx=dataclasses.replace(row.ctx, grip=np.ones_like(row.ctx.grip)))
        g.executor.context = no_grasp
    seen = []
    real = fac._route

    def route(g, s, events):
        before = g.resets.copy()
        n_before = fac.counts.respawn_causes["forward_failed"]
        real(g, s, events)
        for wi in np.nonzero(g.resets > before)[0]:
            seen.append((int(np.asarray(s.streaks.fail_streak)[wi]), np.asarray(s.c.q_cmd)[wi].copy()))
        if fac.counts.respawn_causes["forward_failed"] > n_before:
            fac.stop = True     # seen what this test is about: end the run

    fac._route = route
    s = fac.run()
    assert s["episodes_stored"] == 0
    assert s["respawn_causes"]["forward_failed"] >= 1 and s["respawn_causes"]["physics"] == 0
    assert s["forward_attempts"] >= fsm.MAX_FORWARD_FAILURES and s["forward_success"] == 0.0
    assert seen and all(streak == 0 for streak, _ in seen)
    for _, q in seen:
        np.testing.assert_allclose(q, scene.Q_HOME, atol=1e-6)
