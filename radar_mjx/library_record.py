"""Record the shipped affordance library from the scripted experts.

For every skill variant the LIFO plans need, run the expert on a few seeded worlds of a source
task, cut each successful subtask out of the recording and store it as a demo episode: EE pose,
gripper, joints, body poses, the segmented cloud (every `cloud_every` steps and at every
waypoint, float16), the expert's EE targets, the scene MJCF, and `meta["subtask"]`.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.datasets.episode import Episode, write_episode
from radar_mjx.episodes import assemble_episode, objects_meta, robot_state, versions
from radar_mjx.datasets.library import Library
from radar_mjx.datasets.waypoints import extract_waypoints
from radar_mjx.envs import observation, predicates, runner, scene as scene_lib, tasks
from radar_mjx.envs.math import down_grasp_rotation, make_pose
from radar_mjx.envs.tasks import INITIAL

# (source task, plan, subtask index): one skill variant each.
SOURCES = (
    ("container_cup", "forward", 0), ("container_block", "forward", 0), ("container_laptop", "forward", 0),
    ("container_cup", "reverse", 0), ("container_block", "reverse", 0), ("container_laptop", "reverse", 0),
    ("laptop_cup_tray", "forward", 0), ("laptop_cup_tray", "forward", 1),
    ("laptop_cup_tray", "reverse", 0), ("laptop_cup_tray", "reverse", 1),
    ("push_block", "forward", 0), ("push_block", "reverse", 0),
    ("stack_block", "forward", 0), ("stack_block", "reverse", 0),
    ("open_box", "forward", 0), ("close_box", "forward", 0),
)
CLOUD_POINTS = 256
CLOUD_EVERY = 10      # in demo steps (after subsampling to 25 Hz), plus every waypoint
DEMO_STRIDE = 2       # demos are stored at 25 Hz (every 2nd 50 Hz control step), as Instant Policy records them
DECIMALS = 6          # poses rounded to 1 um / 1 urad: keeps the JSON messages short


@dataclasses.dataclass(frozen=True)
class RecordConfig:
    root: str
    demos_per_variant: int = 2
    seed: int = 100
    cloud_points: int = CLOUD_POINTS
    cloud_every: int = CLOUD_EVERY


def _demo(task, info, spec, xml, rec, plan_name, si, w, seed, cfg, init_sd) -> Episode | None:
    plan = task.forward if plan_name == "forward" else task.reverse
    sub = plan[si]
    steps = np.nonzero(np.asarray(rec["subtask"]) == si)[0]
    steps = np.unique(np.concatenate([steps[::DEMO_STRIDE], steps[-1:]]))
    sd = rec["sensordata"][steps, w]                              # [T, ns]
    n = len(steps)
    state = robot_state(info, sd, spec.tracked_bodies)
    ee = state.ee_pose
    grip_cmd = rec["grip"][steps, w].astype(np.float64)
    wp = extract_waypoints(ee, grip_cmd, 16)
    cloud_steps = np.unique(np.concatenate([np.arange(0, n, cfg.cloud_every), wp]))
    bp, bq = state.body_pos, state.body_quat
    keys = jax.random.split(jax.random.PRNGKey(seed * 1000 + w), len(cloud_steps))
    cloud = observation.observe_batch(spec, jnp.asarray(bp[cloud_steps]), jnp.asarray(bq[cloud_steps]), keys,
                                      num_points=cfg.cloud_points)
    names = [o.name for o in task.objects]
    obj_id = names.index(sub.obj) + 1
    dest_id = 0 if sub.dest in (INITIAL, "") else names.index(sub.dest) + 1
    target = make_pose(down_grasp_rotation(jnp.asarray(rec["target_yaw"][steps, w])),
                       jnp.asarray(rec["target_pos"][steps, w]))
    meta = {
        "kind": "demo", "task": task.id, "skills": [sub.skill], "text": tasks.subtask_text(task, sub),
        "world": int(w), "seed": int(seed), "episode_index": 0, "loop_index": 0, "fsm_path": [],
        "engine": "cpu", "versions": versions(),
        "vqa": {"question": "", "answer": "", "verdict": None}, "ground_truth": True,
        "objects": objects_meta(task), "relevant_ids": sorted({obj_id} | ({dest_id} if dest_id else set())),
        "subtask": {"skill": sub.skill, "obj": sub.obj, "obj_id": obj_id, "dest": sub.dest, "dest_id": dest_id},
        "plan": plan_name, "subtask_index": si,
    }
    if dest_id == 0 and sub.skill in ("pick_place", "push"):
        meta["anchor"] = {"pos": np.round(info.sensor(init_sd[w], f"{sub.obj}_pos"), DECIMALS).tolist(),
                          "quat": np.round(info.sensor(init_sd[w], f"{sub.obj}_quat"), DECIMALS).tolist()}
    return assemble_episode(
        state, meta=meta, bodies=spec.tracked_bodies, time_s=np.round((steps - steps[0]) * scene_lib.CTRL_DT_S, 6),
        grip_cmd=grip_cmd, action_ee=target, action_grip=grip_cmd, points=np.asarray(cloud.points, np.float16),
        point_ids=np.asarray(cloud.object_id, np.int32), points_step=cloud_steps.astype(np.int64), replay=None,
        scene_xml=xml, decimals=DECIMALS)


def goal_held_at_start(task, info, rec: dict, plan_name: str, si: int, w: int, init_sd: np.ndarray) -> bool:
    """Did subtask `si` of plan `plan_name` already hold its goal in world `w` when it began?

    rec: the plan's stacked recording (runner.Recording.stacked: sensordata [T, W, ns], subtask [T]);
    init_sd [W, ns]: the forward plan's first sensordata ('back to initial' goals refer to it). The
    first recorded control step stands for the start (20 ms in, before the expert has reached anything).
    Such a subtask "succeeds" with nothing changed (closing a drawer that starts shut), and its
    recording would be a demo in which nothing moves that retrieval cannot tell from a real one."""
    sub = (task.forward if plan_name == "forward" else task.reverse)[si]
    first = int(np.nonzero(np.asarray(rec["subtask"]) == si)[0][0])
    ro = predicates.readout(info, np.asarray(rec["sensordata"][first, w]))
    init = predicates.readout(info, np.asarray(init_sd[w]))
    return bool(np.asarray(predicates.subtask_holds(task, info, sub, ro, init)))


def expert_subtask_demos(cfg: RecordConfig, sources=SOURCES, log=None, skipped: list | None = None):
    """Yield (task id, plan name, subtask index, world, Episode) for every source subtask that the scripted
    experts solved and whose goal did not already hold when it began (goal_held_at_start): cpu engine,
    `cfg.demos_per_variant` worlds from `cfg.seed`, the experts run once per task. `log(str)`, if given,
    hears the expert run times; `skipped`, if given, gets (task id, plan name, subtask index, world, skill)
    of every solved subtask left out because its goal already held."""
    cache = {}
    for src, plan_name, si in sources:
        task = tasks.get_task(src) if isinstance(src, str) else src   # a task id, or a scene's TaskSpec
        tid = task.id
        if tid not in cache:
            t0 = time.perf_counter()
            cache[tid] = runner.run_experts(task, worlds=cfg.demos_per_variant, seed=cfg.seed, engine="cpu",
                                            record=True)
            if log is not None:
                log(f"experts {tid}: {time.perf_counter() - t0:.1f} s")
        res = cache[tid]
        m, info, xml = scene_lib.build_scene(task.objects)
        spec = observation.CloudSpec.from_model(m, info.object_bodies(), samples_per_object=1024, seed=0)
        rec = res.recordings[plan_name].stacked()
        ok = res.forward_subtasks if plan_name == "forward" else res.reverse_subtasks
        init_sd = res.recordings["forward"].stacked()["sensordata"][0]
        for w in range(cfg.demos_per_variant):
            if ok[w, si] and goal_held_at_start(task, info, rec, plan_name, si, w, init_sd):
                if skipped is not None:
                    skill = (task.forward if plan_name == "forward" else task.reverse)[si].skill
                    skipped.append((tid, plan_name, si, w, skill))
            elif ok[w, si]:
                ep = _demo(task, info, spec, xml, rec, plan_name, si, w, cfg.seed, cfg, init_sd)
                if ep is not None:
                    yield tid, plan_name, si, w, ep


def scene_sources(scene, task_ids=()) -> list[tuple]:
    """(TaskSpec, plan, subtask index) for the forward and LIFO-reverse subtask of every atomic task
    of a scene file (its fixed tasks and its proposals), or of `task_ids` among them."""
    atomic = {t.id: t for t in tuple(scene.tasks) + tuple(scene.proposals) if len(t.forward) == 1}
    unknown = [t for t in task_ids if t not in atomic]
    if unknown:
        raise ValueError(f"--task: {', '.join(unknown)} is not an atomic task of scene {scene.id} "
                         f"(atomic: {', '.join(atomic) or 'none'})")
    chosen = [atomic[t] for t in task_ids] if task_ids else list(atomic.values())
    return [(t, plan, 0) for t in chosen for plan in ("forward", "reverse") if (t.forward if plan == "forward" else t.reverse)]


def record_library(cfg: RecordConfig, sources=SOURCES, log=print, seed_library: Library | None = None) -> dict:
    """Record demos for every source variant into `cfg.root`; returns counts. seed_library: copied
    into the root first when the root holds no demo yet (a library of one's own starts from the
    shipped one)."""
    lib = Library.load(cfg.root)
    os.makedirs(os.path.join(cfg.root, "demos"), exist_ok=True)
    if seed_library is not None and not len(lib) and os.path.abspath(seed_library.root) != os.path.abspath(cfg.root):
        for d in seed_library.list():
            lib.add(seed_library.path(d.id), d.id)
        log(f"copied the {len(seed_library)} demos of {seed_library.root}")
    done, skipped = {}, []
    for tid, plan_name, si, w, ep in expert_subtask_demos(cfg, sources, skipped=skipped):
        sub = ep.meta["subtask"]
        demo_id = f"{sub['skill']}-{tid}-{plan_name}{si}-s{cfg.seed}w{w}"
        tmp = os.path.join(cfg.root, "demos", demo_id + ".mcap")
        write_episode(tmp, ep)
        lib.add(tmp, demo_id, overwrite=True)
        done[demo_id] = ep.num_steps
        log(f"recorded {demo_id}: {ep.num_steps} steps, {os.path.getsize(tmp) / 1024:.0f} KiB")
    names = []
    for tid, plan_name, si, w, skill in skipped:
        names.append(f"{skill}-{tid}-{plan_name}{si}-s{cfg.seed}w{w}")
        log(f"skipped {names[-1]}: its goal already held when it began (nothing to demonstrate)")
    return {"root": cfg.root, "demos": len(done), "skipped": names, "library_size": len(lib)}
