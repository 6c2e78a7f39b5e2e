"""`radar-mjx replay EPISODE.mcap | RUN`: re-simulate stored episodes on the cpu engine and compare.

    radar-mjx replay runs/r0/episodes/episode_000000.mcap
    radar-mjx replay runs/r0 --fraction 0.1 --seed 0        # audit: a seeded sample of a run's episodes
    radar-mjx replay runs/r0 --fraction 1                   # every episode

Each episode's `/replay` record (initial FULLPHYSICS state, the ctrl of every control step, the state
every K steps, substeps, mocap poses) and its `scene.xml` attachment are enough to re-simulate it
with MuJoCo C: one `CpuEngine` world stepped once per control step, as the factory's cpu engine
does (the solver warm start restarts at every call there too). Reported per episode:

- `max_pos_dev_m` / `max_rot_dev_rad`: largest deviation of the tracked body poses (from sensors)
  from the stored `/tf` over all steps; `max_state_dev`: largest |difference| of the re-simulated
  FULLPHYSICS state from the stored states at steps 0, K, 2K, ...;
- `predicate_same`: the held ground-truth predicate recomputed from the re-simulated sensors (per
  subtask: goal and control-step range from the episode's `predicate_record`, hold counter over
  `subtask_holds & settled` in the factory's dtype) equals the stored `subtask_ground_truth`
  (None when the episode predates `predicate_record`).

An episode recorded on the `mjx` engine replays on MuJoCo C too; its deviations then measure the
engines' difference, not a fault.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Annotated

import tyro

from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    target: Annotated[str, tyro.conf.Positional]
    """An episode .mcap file, or a run folder (audit mode)."""
    fraction: float = 0.1
    """Run folder only: fraction of the manifest's episodes to replay (at least one), in (0, 1]."""
    seed: int = 0
    """Run folder only: seed of the sample."""
    tolerance_m: float = 1e-6
    """An episode passes when its pose deviation is at most this (m) and its predicate outcome is the same."""

    def validate(self) -> None:
        if not os.path.exists(self.target):
            raise UsageError(f"TARGET: {self.target!r} does not exist")
        if os.path.isdir(self.target) and not os.path.exists(os.path.join(self.target, "manifest.jsonl")):
            raise UsageError(f"TARGET: {self.target!r} is a folder without manifest.jsonl (not a run folder)")
        if not os.path.isdir(self.target) and not self.target.endswith(".mcap"):
            raise UsageError(f"TARGET: {self.target!r} is neither an .mcap episode nor a run folder")
        if not 0.0 < self.fraction <= 1.0:
            raise UsageError(f"--fraction must be in (0, 1], got {self.fraction}")
        if self.tolerance_m < 0:
            raise UsageError(f"--tolerance-m must be >= 0, got {self.tolerance_m}")


def _quat_angle(a, b):
    """Rotation angle (rad) between unit quaternions a, b [..., 4] (w, x, y, z)."""
    import numpy as np

    d = np.abs(np.sum(a * b, -1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return 2 * np.arccos(np.clip(d, 0.0, 1.0))


def resimulate(ep, state_every_k: int | None = None):
    """Re-simulate an episode's replay record on one MuJoCo C world.

    Returns (sensordata [T, nsensordata] after each control step, states [T//K + 1, nstate] at steps
    0, K, 2K, ..., the MjModel); K = state_every_k, default the record's (1: every step's state).
    """
    import mujoco
    import numpy as np

    from radar_mjx.envs import engines

    r = ep.replay
    m = mujoco.MjModel.from_xml_string(ep.scene_xml)
    eng = engines.CpuEngine(m, 1, nthread=1)
    try:
        nstate = mujoco.mj_stateSize(eng.model, r.state_spec)
        if r.state_spec != engines.FULLPHYSICS or nstate != r.states.shape[1]:
            raise ValueError(f"replay record has state spec {r.state_spec} / {r.states.shape[1]} values; "
                             f"this build replays mjSTATE_FULLPHYSICS ({nstate} values for this scene)")
        if r.ctrl.shape[1] != m.nu:
            raise ValueError(f"replay ctrl has {r.ctrl.shape[1]} columns, the scene has nu={m.nu}")
        ro = lambda a: (a.setflags(write=False), a)[1]  # noqa: E731
        sim = engines.CpuSim(state=ro(r.states[:1].copy()), ctrl=ro(r.ctrl[:1].copy()),
                             mocap_pos=ro(r.mocap_pos[None].copy()), mocap_quat=ro(r.mocap_quat[None].copy()),
                             sensordata=ro(np.zeros((1, m.nsensordata))), stalled=ro(np.zeros(1, bool)))
        T, K = r.ctrl.shape[0], state_every_k or r.state_every_k
        sds = np.empty((T, m.nsensordata))
        states = [r.states[0].copy()]
        for t in range(T):
            sim = eng.step(sim, r.ctrl[t][None], r.substeps)
            sds[t] = sim.sensordata[0]
            if (t + 1) % K == 0:
                states.append(sim.state[0].copy())
        return sds, np.stack(states), m
    finally:
        eng.close()


def episode_objects(ep):
    """The scene objects of an episode (its task's, or its scene file's when it came from `--scene`)."""
    from radar_mjx.envs import scene_file, tasks

    if ep.meta.get("scene"):
        # check=False: the episode already ran this scene; replay rebuilds it as it was, whatever today's checks say
        return scene_file.parse(ep.meta["scene"], "<episode scene>", check=False).base.objects
    return tasks.get_task(ep.meta["task"]).objects


def held_outcomes(ep, sds, m) -> list[bool] | None:
    """Per subtask: did the goal hold for `hold_steps` in a row at the end of its span? None if unrecorded."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from radar_mjx.envs import predicates, scene, tasks

    rec = ep.meta.get("predicate_record")
    if not rec or not rec.get("spans"):
        return None
    objects = episode_objects(ep)
    task = tasks.TaskSpec(id=ep.meta["task"], title="", instruction="", objects=objects, placements=(), forward=())
    info = scene.scene_info(m, objects)
    dtype = jnp.dtype(rec.get("dtype", "float32"))
    with jax.enable_x64(dtype == jnp.float64):
        sd = jnp.asarray(sds, dtype)
        ro = predicates.readout(info, sd)
        init = jax.tree.map(lambda a: a[0], ro)
        init = dataclasses.replace(init, obj_pos=jnp.asarray(np.array(rec["plan_start_obj_pos"]), dtype))
        settled = np.asarray(predicates.settled(info, ro))
        out = []
        for sp in rec["spans"]:
            goal = tasks.Subtask(sp["skill"], sp["obj"], sp["dest"])   # = the group's goal table[goal_index]
            ok = np.asarray(predicates.subtask_holds(task, info, goal, ro, init)) & settled
            a, n = sp["start_step"], sp["num_steps"]
            run = 0
            for v in ok[a:a + n]:
                run = run + 1 if v else 0
            out.append(run >= rec["hold_steps"])
    return out


def replay_episode(path: str, tolerance_m: float = 1e-6) -> dict:
    """Re-simulate one episode file and compare (see module docstring). Raises EpisodeFormatError/ValueError."""
    import numpy as np

    from radar_mjx.datasets.episode import read_episode
    from radar_mjx.envs import scene

    ep = read_episode(path)
    if ep.replay is None or not ep.scene_xml:
        raise ValueError(f"{path}: no replay record or scene.xml attachment (nothing to re-simulate)")
    sds, states, m = resimulate(ep)
    info = scene.scene_info(m, episode_objects(ep))
    pos, quat = info.body_poses(sds, ep.body_names)
    pos_dev = float(np.max(np.linalg.norm(pos - ep.body_pos, axis=-1))) if pos.size else 0.0
    rot_dev = float(np.max(_quat_angle(quat, ep.body_quat))) if quat.size else 0.0
    state_dev = float(np.max(np.abs(states - ep.replay.states)))
    truths = held_outcomes(ep, sds, m)
    stored = ep.meta.get("subtask_ground_truth")
    same = None if truths is None else (truths == list(stored) and all(truths) == ep.meta["ground_truth"])
    return {"file": os.path.abspath(path), "task": ep.meta["task"], "kind": ep.meta["kind"],
            "engine": ep.meta["engine"], "steps": ep.num_steps, "max_pos_dev_m": pos_dev, "max_rot_dev_rad": rot_dev,
            "max_state_dev": state_dev, "ground_truth_stored": ep.meta["ground_truth"],
            "ground_truth_replayed": None if truths is None else all(truths), "subtasks_replayed": truths,
            "predicate_same": same,
            "ok": bool(pos_dev <= tolerance_m and same is not False)}


def run(cfg: ReplayConfig) -> dict:
    import json

    import numpy as np

    from radar_mjx.datasets.episode import EpisodeFormatError

    if not os.path.isdir(cfg.target):
        try:
            return replay_episode(cfg.target, cfg.tolerance_m)
        except (EpisodeFormatError, ValueError) as e:
            raise UsageError(f"TARGET: {e}")
    from radar_mjx.datasets.ledger import read_jsonl

    rows, _ = read_jsonl(os.path.join(cfg.target, "manifest.jsonl"))
    if not rows:
        raise UsageError(f"TARGET: {cfg.target!r} has no episodes in its manifest")
    n = max(1, int(round(cfg.fraction * len(rows))))
    pick = sorted(np.random.default_rng(cfg.seed).choice(len(rows), size=n, replace=False).tolist())
    results, errors = [], []
    for i in pick:
        path = os.path.join(cfg.target, rows[i]["file"])
        try:
            r = replay_episode(path, cfg.tolerance_m)
        except (EpisodeFormatError, ValueError) as e:
            errors.append({"file": rows[i]["file"], "error": str(e)})
            print(json.dumps(errors[-1]))
            continue
        results.append(r)
        print(f"{rows[i]['file']}: pos dev {r['max_pos_dev_m']:.3g} m, state dev {r['max_state_dev']:.3g}, "
              f"predicate {'same' if r['predicate_same'] else ('unrecorded' if r['predicate_same'] is None else 'DIFFERS')}")
    checked = [r for r in results if r["predicate_same"] is not None]
    return {"run": os.path.abspath(cfg.target), "episodes_in_run": len(rows), "replayed": len(results),
            "errors": len(errors), "predicate_checked": len(checked),
            "predicate_same": sum(bool(r["predicate_same"]) for r in checked),
            "max_pos_dev_m": max((r["max_pos_dev_m"] for r in results), default=None),
            "max_rot_dev_rad": max((r["max_rot_dev_rad"] for r in results), default=None),
            "max_state_dev": max((r["max_state_dev"] for r in results), default=None),
            "failed": [r["file"] for r in results if not r["ok"]] + [e["file"] for e in errors],
            "ok": not errors and all(r["ok"] for r in results)}
