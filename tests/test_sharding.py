"""World-axis sharding on 4 virtual CPU devices (XLA_FLAGS device count), and jax.distributed on
two loopback processes. Each check runs in a fresh interpreter: the device count is fixed when
JAX first initialises its backend."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest

from radar_mjx import sharding


def _run(code: str, *, env_extra: dict | None = None, timeout: int = 300) -> dict:
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu",
               **(env_extra or {}))
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode == 0, p.stderr[-4000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_parse_devices_accepts_all_and_positive_ints_only():
    assert sharding.parse_devices("all") is None and sharding.parse_devices("3") == 3 and sharding.parse_devices(2) == 2
    for bad in ("0", "-1", "gpu", "", 0):
        with pytest.raises(ValueError, match="--devices"):
            sharding.parse_devices(bad)


def test_process_worlds_split_contiguously_and_refuse_ragged_splits():
    assert [sharding.process_worlds(8, i, 2).tolist() for i in range(2)] == [[0, 1, 2, 3], [4, 5, 6, 7]]
    with pytest.raises(ValueError, match="split evenly"):
        sharding.process_worlds(7, 0, 2)


@pytest.mark.slow
def test_sharded_fsm_and_retarget_step_equal_the_single_device_result():
    """The factory's device functions (FSM transition, retargeting act) run SPMD on 4 devices with
    the world axis sharded, give the single-device numbers, and leave every world's shard where
    the mesh put it (1/4 of the worlds per device)."""
    out = _run("""
        import json, jax, jax.numpy as jnp, numpy as np
        from radar_mjx import fsm, sharding
        from radar_mjx.policy import retarget
        assert len(jax.devices()) == 4
        W = 8
        mesh = sharding.world_mesh("all")
        rng = np.random.default_rng(0)
        def fsm_steps(st, ev):
            for _ in range(3):
                st, _ = fsm.transition(st, **ev)
            return st
        b = lambda p: jnp.asarray(rng.random(W) < p)
        ev = dict(plan_ready=b(0.8), plan_rejected=b(0.1), n_forward=jnp.full(W, 2, jnp.int32),
                  n_reverse=jnp.full(W, 2, jnp.int32), subtask_done=b(0.7), verdict=b(0.6),
                  verdict_received=b(0.9), blowup=b(0.05))
        st = fsm.init(W)
        ref_fsm = fsm_steps(st, ev)
        sh = sharding.shard_worlds(st, mesh, W)
        got_fsm = fsm_steps(sh, sharding.shard_worlds(ev, mesh, W))
        fsm_equal = all(bool(jnp.array_equal(a, b)) for a, b in zip(jax.tree.leaves(ref_fsm), jax.tree.leaves(got_fsm)))
        fsm_devs = len({str(s.device) for s in got_fsm.phase.addressable_shards})
        leaves = jax.tree.leaves(sh)
        per_dev = {len(l.addressable_shards) for l in leaves if l.ndim >= 1 and l.shape[0] == W}
        sizes = {s.data.shape[0] for l in leaves if l.ndim >= 1 and l.shape[0] == W for s in l.addressable_shards}
        # retargeting: one batched act for W worlds
        L, PD = 16, 32
        demo = retarget.DemoContext(
            T=jnp.tile(jnp.eye(4), (W, L, 1, 1)).at[:, :, 0, 3].add(jnp.linspace(0, 0.2, L)),
            grip=jnp.ones((W, L)), t=jnp.tile(jnp.arange(L, dtype=jnp.float32), (W, 1)),
            ref=jnp.zeros((W, L), jnp.int32), reest=jnp.zeros((W, L), bool),
            obj_pts=jnp.asarray(rng.normal(0, 0.02, (W, L, PD, 3)) + [0.5, 0, 0.02], jnp.float32),
            obj_ok=jnp.ones((W, L, PD), bool),
            dest_pts=jnp.asarray(rng.normal(0, 0.02, (W, L, PD, 3)) + [0.5, 0.2, 0.0], jnp.float32),
            dest_ok=jnp.ones((W, L, PD), bool))
        ee = jnp.tile(jnp.eye(4), (W, 1, 1)).at[:, :3, 3].set(jnp.array([0.4, 0.0, 0.3]))
        co, cd = demo.obj_pts[:, 0] + 0.01, demo.dest_pts[:, 0]
        ok = jnp.ones((W, PD), bool)
        begin = jax.jit(lambda d, e, a, b: jax.vmap(retarget._world_begin)(d, e, a, ok, b, ok))
        act = jax.jit(lambda s, e, a, b: retarget.batched_act(s, e, a, ok, b, ok, horizon=8, dt=0.02))
        s1 = begin(demo, ee, co, cd)
        ref = act(s1, ee, co, cd)
        dem_s, ee_s, co_s, cd_s = sharding.shard_worlds((demo, ee, co, cd), mesh, W)
        s2 = begin(dem_s, ee_s, co_s, cd_s)
        got = act(s2, ee_s, co_s, cd_s)
        err = max(float(jnp.max(jnp.abs(jnp.asarray(a, jnp.float32) - jnp.asarray(b, jnp.float32))))
                  for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got)))
        tg = got[1]
        out_devs = len({str(s.device) for s in tg.addressable_shards})
        print(json.dumps({"fsm_equal": fsm_equal, "fsm_devs": fsm_devs, "per_dev": sorted(per_dev), "sizes": sorted(sizes), "err": err, "out_devs": out_devs,
                          "out_spec": str(tg.sharding.spec)}))
    """)
    assert out["fsm_equal"] and out["fsm_devs"] == 4, out
    assert out["per_dev"] == [4] and out["sizes"] == [2]
    assert out["err"] < 1e-5, out
    assert out["out_devs"] == 4 and "worlds" in out["out_spec"], out


def test_shard_worlds_refuses_a_ragged_split():
    out = _run("""
        import json, jax.numpy as jnp
        from radar_mjx import sharding
        try:
            sharding.shard_worlds({"x": jnp.zeros((6, 3))}, sharding.world_mesh("all"), 6)
            print(json.dumps({"msg": None}))
        except ValueError as e:
            print(json.dumps({"msg": str(e)}))
    """)
    assert out["msg"] and "6 worlds" in out["msg"] and "4 devices" in out["msg"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_on_loopback_each_own_their_devices_and_worlds():
    """jax.distributed on one host: two processes, one coordinator on 127.0.0.1; each sees both
    processes' devices globally, its own locally, and a disjoint half of the worlds."""
    port = _free_port()
    code = textwrap.dedent(f"""
        import json, sys
        from radar_mjx import sharding
        sharding.initialize_distributed("127.0.0.1:{port}", 2, int(sys.argv[1]))
        import jax
        print(json.dumps({{"pi": jax.process_index(), "pc": jax.process_count(), "local": len(jax.local_devices()),
                           "global": len(jax.devices()), "worlds": sharding.process_worlds(8).tolist()}}))
    """)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    procs = [subprocess.Popen([sys.executable, "-c", code, str(i)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = []
    for p in procs:
        o, e = p.communicate(timeout=180)
        assert p.returncode == 0, e[-3000:]
        outs.append(json.loads(o.strip().splitlines()[-1]))
    outs.sort(key=lambda d: d["pi"])
    assert [o["pi"] for o in outs] == [0, 1] and all(o["pc"] == 2 and o["global"] == 2 and o["local"] == 1
                                                     for o in outs)
    assert outs[0]["worlds"] == [0, 1, 2, 3] and outs[1]["worlds"] == [4, 5, 6, 7]
