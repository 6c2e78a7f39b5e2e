"""The learnability benchmark's family (policy/families.py) and a smoke run of
benchmarks/policy_learn.py --quick (structure and baselines, not whether learning succeeds)."""

import importlib.util
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import config, families, geometry as geo, meshes

SCRIPT = Path(__file__).parents[2] / "benchmarks" / "policy_learn.py"


def _inst_layout(fc):
    bank_np = meshes.get(None)
    bank = {"extents": jnp.asarray(bank_np["extents"], jnp.float32)}
    pool = families.pools(bank_np, fc)
    a = families.sample_instance(jax.random.PRNGKey(1), bank, pool, fc)
    b = families.sample_instance(jax.random.PRNGKey(2), bank, pool, fc, like=a)
    lay = families.sample_layout(jax.random.PRNGKey(3), fc)
    return a, b, lay


def test_place_plan_reaches_the_instance_pose_in_the_goal_frame():
    """At the release the EE sits at the instance's pose in the goal's frame (whatever the layout),
    the part lies where it was carried, and every step moves <= 1 cm / 3 deg."""
    cfg, fc = config.tiny(), families.PlaceConfig()
    a, b, lay = _inst_layout(fc)
    assert np.array_equal(a["ids"], b["ids"]) and np.allclose(a["T_EP"], b["T_EP"])
    pl = families.plan(a, lay, cfg, fc)
    T, g, objs = jax.vmap(lambda t: families.state_at(pl, a, lay, t))(jnp.arange(fc.t_max))
    L = int(pl["length"])
    assert L <= fc.t_max and g[0] == -1 and g[L - 1] == 1
    rel = int(np.argmax(np.asarray(g) > 0))              # first open step = the release
    np.testing.assert_allclose(geo.relative(lay["goal"], T[rel]), a["T_GE"], atol=1e-5)
    np.testing.assert_allclose(objs[L - 1, 0], T[rel] @ a["T_EP"], atol=1e-5)   # placed part stays
    np.testing.assert_allclose(objs[rel - 1, 0], T[rel - 1] @ a["T_EP"], atol=1e-5)  # held before
    d = geo.relative(T[:L - 1], T[1:L])
    assert float(jnp.max(jnp.linalg.norm(d[:, :3, 3], axis=-1))) <= cfg.trans_step_m + 1e-6
    assert float(jnp.max(geo.rot_angle(d[:, :3, :3]))) <= math.radians(cfg.rot_step_deg) + 1e-5
    # two instances of one pair need different targets from the same layout
    T_b = lay["goal"] @ b["T_GE"]
    gap = float(jnp.linalg.norm(T_b[:3, 3] - T[rel][:3, 3])) + float(geo.rot_angle(T_b[:3, :3].T @ T[rel][:3, :3]))
    assert gap > 0.005


def test_place_config_refuses_ambiguous_yaw_ranges():
    with pytest.raises(ValueError, match="90 deg"):
        families.PlaceConfig(rel_yaw_deg=95.0, goal_yaw_deg=10.0, start_yaw_deg=10.0)
    with pytest.raises(ValueError, match="90 deg"):
        families.PlaceConfig(rel_yaw_deg=60.0, goal_yaw_deg=50.0, start_yaw_deg=40.0)


def _load_script():
    spec = importlib.util.spec_from_file_location("policy_learn_bench", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cli_misuse_exits_2():
    mod = _load_script()
    with pytest.raises(SystemExit) as e:
        mod.main(["--steps", "30", "--steps-per-call", "25"])
    assert e.value.code == 2


@pytest.mark.slow
def test_quick_run_writes_the_table(tmp_path):
    """--quick trains a few steps and writes every row: stay-still and own / shuffled context for
    the k = 99 prediction and both samplers, with the family's bounds on the stay-still error."""
    out = tmp_path / "learn.json"
    assert _load_script().main(["--quick", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    rows = res["eval"]["rows"]
    want = {"stay_still"} | {f"{p}/{c}" for p in ("k99", "default", "x0", "ddim_leading")
            for c in ("own", "shuffled")}
    assert set(rows) == want
    for r in rows.values():
        assert all(math.isfinite(r[k]) for k in ("t1", "t8", "r1", "r8", "grip", "t8_sem", "r8_sem"))
    stay = rows["stay_still"]
    # staying still misses one step's motion at step 1 (<= 1 cm / 3 deg) and up to 8 at step 8
    assert 0.1 < stay["t1"] <= 1.0 + 1e-3 and stay["t1"] < stay["t8"] <= 8.0 + 1e-3
    assert 0.0 < stay["r1"] <= 3.0 + 1e-3 and stay["r8"] <= 24.0 + 1e-3
    assert res["train"]["steps"] >= 25 and res["train"]["samples_seen"] > 0 and res["pretrain"]["steps"] > 0
    assert set(res["verdict"]) == {"threshold", "k99", "default", "x0", "ddim_leading"}
    assert res["eval"]["tasks"] == 2 * res["eval"]["pairs"] >= 2 * res["args"]["eval_pairs"]
