"""Seeded, batched spawn randomisation of a task's objects (pure JAX).

`sample_layout(task, key)` draws `N_TRY` candidate layouts for one world, keeps the first
that satisfies every constraint (footprints apart by their radii plus a gap, relative
placements inside the workspace, push corridors clear) and returns object positions and
yaws; vmap it over world keys. `initial_state` turns a layout into qpos and mocap poses.
Same key -> same layout; every world has its own key, so layouts do not depend on the world
count.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs import scene as scene_lib
from radar_mjx.envs.tasks import TaskSpec

N_TRY = 128
REL_BOUNDS_X = (0.38, 0.62)   # relative placements (push targets) must land here (m)
REL_BOUNDS_Y = (-0.26, 0.26)
CORRIDOR_BEHIND = 0.12        # a push corridor starts this far behind the pushed object (m)
CORRIDOR_CLEAR = 0.05         # extra clearance of other objects from a push corridor (m)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Object poses on the table: pos [K, 2] (m, world xy), yaw [K] (rad), ok [] bool."""

    pos: jax.Array
    yaw: jax.Array
    ok: jax.Array


jax.tree_util.register_dataclass(Layout, data_fields=["pos", "yaw", "ok"], meta_fields=[])


@functools.lru_cache(maxsize=None)
def _tables(task: TaskSpec):
    names = [o.name for o in task.objects]
    k = len(names)
    order = [names.index(p.obj) for p in task.placements]
    if sorted(order) != list(range(k)):
        raise ValueError(f"task {task.id}: every object needs exactly one placement")
    lo = np.zeros((k, 5), np.float32)
    hi = np.zeros((k, 5), np.float32)
    rel = -np.ones(k, np.int32)
    dist = np.zeros(k, np.float32)
    pinned = np.zeros(k, bool)
    for p in task.placements:
        i = names.index(p.obj)
        lo[i] = [p.x[0], p.y[0], p.yaw[0], p.direction[0], 0]
        hi[i] = [p.x[1], p.y[1], p.yaw[1], p.direction[1], 0]
        pinned[i] = p.fixed
        if p.relative_to:
            j = names.index(p.relative_to)
            if order.index(j) > order.index(i):
                raise ValueError(f"task {task.id}: {p.obj} is placed relative to {p.relative_to}, listed later")
            rel[i], dist[i] = j, p.distance
    radius = np.array([o.footprint_radius for o in task.objects], np.float32)
    paths = np.array([(names.index(a), names.index(b)) for a, b in task.clear_paths], np.int32).reshape(-1, 2)
    # Two fixed placements never move apart: their real footprints are checked once, when the scene
    # file is read (envs/scene_check.py), so the disc rule below leaves such pairs out.
    pairs = tuple((a, b) for a in range(k) for b in range(a + 1, k) if not (pinned[a] and pinned[b]))
    return tuple(order), lo, hi, rel, dist, radius, paths, pairs


def constraints(task: TaskSpec, u, xp=jnp):
    """Positions and the spawn constraints of candidate draws u [..., K, 5] (uniform in the tables'
    ranges: x, y, yaw, direction, unused), with numpy or jax.numpy as `xp`.

    Returns pos [..., K, 2] (m, world xy), yaw [..., K] (rad) and {key: ok [...] bool}, one entry
    per constraint: ("apart", a, b) footprints of objects a, b apart by their radii plus the spawn
    gap; ("inside", i) a relative placement inside REL_BOUNDS; ("clear", a, b, i) object i off the
    push corridor a -> b. A candidate is valid when every entry holds (`_candidate`)."""
    order, lo, hi, rel, dist, radius, paths, pairs = _tables(task)
    pos = [None] * len(order)
    for i in order:  # static loop over a handful of objects, in dependency order
        if rel[i] >= 0:
            d = xp.stack([xp.cos(u[..., i, 3]), xp.sin(u[..., i, 3])], -1)
            pos[i] = pos[rel[i]] + dist[i] * d
        else:
            pos[i] = u[..., i, :2]
    pos = xp.stack(pos, -2)
    out = {}
    for a, b in pairs:
        gap = xp.sqrt(xp.sum((pos[..., a, :] - pos[..., b, :]) ** 2, -1) + 1e-12)
        out[("apart", a, b)] = gap >= radius[a] + radius[b] + task.spawn_gap
    for i in np.nonzero(rel >= 0)[0]:
        x, y = pos[..., i, 0], pos[..., i, 1]
        out[("inside", int(i))] = ((x >= REL_BOUNDS_X[0]) & (x <= REL_BOUNDS_X[1]) & (y >= REL_BOUNDS_Y[0])
                                   & (y <= REL_BOUNDS_Y[1]))
    for a, b in paths:
        d = pos[..., b, :] - pos[..., a, :]
        n = d / (xp.linalg.norm(d, axis=-1, keepdims=True) + 1e-9)
        start = pos[..., a, :] - CORRIDOR_BEHIND * n
        seg = pos[..., b, :] - start
        for i in range(len(order)):
            if i in (a, b):
                continue
            t = xp.clip(xp.sum((pos[..., i, :] - start) * seg, -1) / xp.sum(seg * seg, -1), 0.0, 1.0)
            gap = xp.linalg.norm(pos[..., i, :] - (start + t[..., None] * seg), axis=-1)
            out[("clear", int(a), int(b), i)] = gap >= radius[i] + CORRIDOR_CLEAR
    return pos, u[..., 2], out


def check_draws(task: TaskSpec, n: int, seed: int = 0) -> dict:
    """The spawn constraints (`constraints`) of n seeded candidate draws, in numpy: {key: ok [n] bool}."""
    _, lo, hi, *_ = _tables(task)
    u = np.random.default_rng(seed).uniform(lo, hi, (n,) + lo.shape)
    return constraints(task, u, np)[2]


def _candidate(task: TaskSpec, key: jax.Array):
    _, lo, hi, *_ = _tables(task)
    u = jax.random.uniform(key, lo.shape, minval=lo, maxval=hi)
    pos, yaw, checks = constraints(task, u, jnp)
    # One boolean per constraint, combined by a static stack: under vmap over W worlds and N_TRY
    # candidates a constant branch (jnp.where(mask, x, True)) becomes a [W, N_TRY, K] constant that XLA
    # constant-folds at compile time, for seconds at 16,384 worlds (benchmarks/RESULTS.md, 2026-12-19).
    ok = jnp.all(jnp.stack(list(checks.values()))) if checks else jnp.bool_(True)
    return pos, yaw, ok


def sample_layout(task: TaskSpec, key: jax.Array) -> Layout:
    """One world's layout: first valid of N_TRY candidates (ok=False if none was valid)."""
    pos, yaw, ok = jax.vmap(lambda k: _candidate(task, k))(jax.random.split(key, N_TRY))
    _, _, _, rel, _, _, paths, _ = _tables(task)
    if len(rel) < 2 and not len(paths):   # one object, nothing to check: candidate 0 (argmax of all True),
        return Layout(pos=pos[0], yaw=yaw[0], ok=ok[0])   # without an argmax XLA would constant-fold
    first = jnp.argmax(ok)
    return Layout(pos=pos[first], yaw=yaw[first], ok=ok[first])


@functools.partial(jax.jit, static_argnums=0)
def sample_layouts(task: TaskSpec, keys: jax.Array) -> Layout:
    """Batched layouts for keys [W, 2] -> Layout with a leading world axis."""
    return jax.vmap(lambda k: sample_layout(task, k))(keys)


def world_keys(seed: int, worlds: np.ndarray | int, episode: int = 0) -> jax.Array:
    """Per-world PRNG keys from (seed, world index, episode): independent of world count."""
    worlds = np.arange(worlds) if np.isscalar(worlds) else np.asarray(worlds)
    # fold_in keeps keys stable when the world count changes.
    root = jax.random.fold_in(jax.random.PRNGKey(seed), episode)
    return jax.vmap(lambda w: jax.random.fold_in(root, w))(jnp.asarray(worlds, jnp.uint32))


def initial_state(task: TaskSpec, info: scene_lib.SceneInfo, layout: Layout):
    """qpos [W, nq], mocap_pos [W, nmocap, 3], mocap_quat [W, nmocap, 4] (numpy) of a layout batch."""
    pos = np.asarray(layout.pos, np.float64)
    yaw = np.asarray(layout.yaw, np.float64)
    w = pos.shape[0]
    qpos = np.zeros((w, info.nq))
    qpos[:, info.arm_qadr] = scene_lib.Q_HOME
    qpos[:, info.finger_qadr] = scene_lib.GRIPPER_OPEN
    mpos = np.zeros((w, max(info.nmocap, 0), 3))
    mquat = np.zeros((w, max(info.nmocap, 0), 4))
    mquat[..., 0] = 1.0
    for k, o in enumerate(info.objects):
        quat = np.stack([np.cos(yaw[:, k] / 2), 0 * yaw[:, k], 0 * yaw[:, k], np.sin(yaw[:, k] / 2)], -1)
        xyz = np.concatenate([pos[:, k], np.full((w, 1), o.rest_height)], -1)
        if o.movable:
            a = info.free_qadr[k]
            qpos[:, a:a + 3] = xyz
            qpos[:, a + 3:a + 7] = quat
        else:
            mpos[:, info.mocap_id[k]] = xyz
            mquat[:, info.mocap_id[k]] = quat
            if info.weld_qadr[k] >= 0:   # a welded fixture starts on its anchor
                a = info.weld_qadr[k]
                qpos[:, a:a + 3] = xyz
                qpos[:, a + 3:a + 7] = quat
    joint_init = dict(task.joint_init)
    for name, adr in info.hinge_qadr.items():
        qpos[:, adr] = joint_init.get(name, task.lid_init)
    return qpos, mpos, mquat


def home_ctrl(nu: int, worlds: int) -> np.ndarray:
    """Controls [W, nu] that hold the arm at Q_HOME with the gripper open."""
    ctrl = np.zeros((worlds, nu))
    ctrl[:, :7], ctrl[:, 7] = scene_lib.Q_HOME, scene_lib.GRIPPER_OPEN
    return ctrl


def layout_init(task: TaskSpec, info: scene_lib.SceneInfo, layout: Layout):
    """An engines.SimInit for a layout batch: spawn poses, home controls."""
    from radar_mjx.envs.engines import SimInit   # engines imports mujoco; spawn stays light

    qpos, mpos, mquat = initial_state(task, info, layout)
    return SimInit(qpos=qpos, mocap_pos=mpos, mocap_quat=mquat, ctrl=home_ctrl(info.nu, qpos.shape[0]))


def seeded_init(task: TaskSpec, info: scene_lib.SceneInfo, keys: jax.Array):
    """An engines.SimInit for one seeded layout per world key [W]: spawn poses, home controls."""
    return layout_init(task, info, sample_layouts(task, keys))


SETTLE_STEPS = 10   # control steps (0.2 s) at home after spawning: objects settle before a plan starts


def reset_settled(engine, init, steps: int = SETTLE_STEPS):
    """engine.reset(init), then `steps` control steps (N_SUBSTEPS each) holding init.ctrl: the
    spawn sequence of the factory, the expert runner and evaluation."""
    sim = engine.reset(init)
    ctrl = init.ctrl if engine.name == "cpu" else jnp.asarray(init.ctrl)
    for _ in range(steps):
        sim = engine.step(sim, ctrl, scene_lib.N_SUBSTEPS)
    return sim
