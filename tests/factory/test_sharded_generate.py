"""`generate --devices all` on 2 virtual CPU devices: the world axis (carry, FSM, executor state)
is sharded over both, and the run stores the same episodes as on one device: the same outcomes,
FSM paths and lengths, and trajectories equal to float precision. (Not bit-identical: the sharded
program is a different XLA compile, and with one world per device its float rounding differs at
1e-7, which the closed loop carries to ~1e-4 m in the EE pose over an episode.)"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from factory_common import ARGS, manifest

from radar_mjx.datasets.episode import read_episode


@pytest.mark.slow
def test_generate_sharded_over_two_devices_equals_the_one_device_run(run_a, tmp_path):
    out = str(tmp_path / "sharded")
    code = textwrap.dedent(f"""
        import json, sys
        import jax
        from radar_mjx import cli, task_group
        seen = []
        tick = task_group.TaskGroup.tick
        def spy(self, c, *args):
            seen.append(sorted({{len(x.sharding.device_set) for x in jax.tree.leaves((c, ))
                                if hasattr(x, "sharding") and x.ndim and x.shape[0] == self.w}}))
            return tick(self, c, *args)
        task_group.TaskGroup.tick = spy
        rc = cli.main(["generate", *{ARGS!r}, "--devices", "all", "--out", {out!r}])
        seen_sharded, seen[:] = list(seen), []
        rc1 = cli.main(["generate", *{ARGS!r}, "--devices", "1", "--out", {out + "_one"!r}])
        print(json.dumps({{"rc": rc, "rc1": rc1, "devices": len(jax.devices()), "seen": seen_sharded[:3] + seen_sharded[-2:],
                           "seen_one": seen[:2]}}))
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-4000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["rc"] == 0 and res["rc1"] == 0 and res["devices"] == 2
    assert res["seen"] and all(s == [2] for s in res["seen"]), res      # every world leaf on both devices
    assert res["seen_one"] and all(s == [1] for s in res["seen_one"]), res
    outcome = ("task", "world", "kind", "fsm_path", "verdict", "ground_truth", "num_steps", "episode_index",
               "loop_index", "skills", "message_counts")
    rows, rows_one = manifest(out), manifest(out + "_one")
    assert rows and [{k: r[k] for k in outcome} for r in rows] == [{k: r[k] for k in outcome} for r in rows_one]
    assert [{k: r[k] for k in outcome} for r in rows] == [{k: r[k] for k in outcome} for r in manifest(run_a)]
    for r, r1 in zip(rows, rows_one):
        a, b = read_episode(os.path.join(out, r["file"])), read_episode(os.path.join(out + "_one", r1["file"]))
        assert np.abs(a.ee_pose - b.ee_pose).max() < 1e-3 and np.abs(a.body_pos - b.body_pos).max() < 1e-3
    with open(os.path.join(out, "summary.json")) as f:
        assert json.load(f)["devices"] == ["cpu:0", "cpu:1"]


def test_devices_that_do_not_split_the_worlds_exit_2(tmp_path, capsys):
    from radar_mjx import cli

    out = tmp_path / "x"
    assert cli.main(["generate", "--worlds", "3", "--task", "push_block", "--devices", "0", "--out", str(out)]) == 2
    assert "--devices" in capsys.readouterr().err
    assert cli.main(["generate", "--worlds", "3", "--task", "push_block", "--devices", "9", "--out", str(out)]) == 2
    assert "local device" in capsys.readouterr().err and not out.exists()
