"""Helpers of the LeRobot export tests: a small run folder built in seconds, and reading an export back.

`make_run` writes a run folder (config.json, manifest.jsonl, episodes/) of short episodes cut from
the shipped container_block demos, with run metadata (forward/reverse, D/E storage, verdicts) and a
replay record made by stepping the demo's scene on MuJoCo C, so `--cameras` can render them. It is
a stand-in for a `generate` run (which takes ~90 s on 2 cores); tests/datasets/test_lerobot_loader.py
exports a real one.
"""

from __future__ import annotations

import dataclasses
import json
import os

import mujoco
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from radar_mjx.datasets.episode import Episode, Replay, read_episode, write_episode

DEMOS = os.path.join(os.path.dirname(__file__), "..", "..", "datasets", "library", "demos")
FORWARD = "pick_place-container_block-forward0-s100w0.mcap"
REVERSE = "pick_place-container_block-reverse0-s100w0.mcap"
CTRL_DT_S = 0.02
STATE_EVERY_K = 8

# (demo, kind, fsm_path, verdict, ground truth, world): D pairs, an E forward with a false success,
# a reverse whose VQA gave no verdict.
PLAN = (
    (FORWARD, "forward", ["A", "B", "C", "D"], True, True, 0),
    (REVERSE, "reverse", ["C", "D"], True, True, 0),
    (FORWARD, "forward", ["A", "B", "C", "E"], True, False, 1),
    (REVERSE, "reverse", ["C", "D"], None, True, 1),
)


def _replay(ep: Episode, T: int) -> Replay:
    """A replay record of T control steps: the demo's arm joints as position targets from the scene's
    reset state with the arm at the demo's first pose, states every STATE_EVERY_K steps."""
    from radar_mjx.commands.replay import resimulate
    from radar_mjx.envs import engines, scene

    m = mujoco.MjModel.from_xml_string(ep.scene_xml)
    d = mujoco.MjData(m)
    arm = [m.jnt_qposadr[m.joint(n).id] for n in ep.joint_names[:7]]
    d.qpos[arm] = ep.joint_pos[0, :7]
    mujoco.mj_forward(m, d)
    s0 = np.empty(mujoco.mj_stateSize(m, engines.FULLPHYSICS))
    mujoco.mj_getState(m, d, s0, engines.FULLPHYSICS)
    ctrl = np.zeros((T, m.nu))
    ctrl[:, :7] = ep.joint_pos[:T, :7]
    ctrl[:, 7] = 255.0 * np.clip(ep.grip_cmd[:T], 0, 1)
    n = T // STATE_EVERY_K + 1
    draft = Replay(ctrl=ctrl, states=np.tile(s0, (n, 1)), state_every_k=STATE_EVERY_K,
                   state_spec=engines.FULLPHYSICS, substeps=scene.N_SUBSTEPS,
                   mocap_pos=d.mocap_pos.copy(), mocap_quat=d.mocap_quat.copy())
    _, states, _ = resimulate(dataclasses.replace(ep, replay=draft))
    return dataclasses.replace(draft, states=states)


def _episode(demo: str, T: int, kind: str, fsm_path: list, verdict, truth: bool, world: int, index: int) -> Episode:
    ep = read_episode(os.path.join(DEMOS, demo))
    keep = ep.points_step < T
    meta = dict(ep.meta, kind=kind, fsm_path=fsm_path, world=world, seed=0, episode_index=index,
                loop_index=0, ground_truth=truth, engine="cpu",
                vqa={"question": "Is the red block inside the large container?", "answer": "Yes." if verdict else "",
                     "verdict": verdict},
                subtask_vqa=[{"question": "q", "answer": "a", "verdict": bool(verdict), "received": verdict is not None}],
                subtask_ground_truth=[truth],
                predicate_record={"spans": [{"goal_index": 0, "start_step": 0, "num_steps": T}]})
    cut = Episode(meta=meta, time_s=np.arange(T) * CTRL_DT_S, ee_pose=ep.ee_pose[:T], gripper=ep.gripper[:T],
                  grip_cmd=ep.grip_cmd[:T], joint_pos=ep.joint_pos[:T], joint_names=ep.joint_names,
                  body_pos=ep.body_pos[:T], body_quat=ep.body_quat[:T], body_names=ep.body_names,
                  points=ep.points[keep], point_ids=ep.point_ids[keep], points_step=ep.points_step[keep],
                  action_ee=ep.action_ee[:T], action_grip=ep.action_grip[:T], scene_xml=ep.scene_xml)
    return dataclasses.replace(cut, replay=_replay(cut, T))


def make_run(run: str, steps=(40, 36, 44, 32)) -> list[dict]:
    """Write the run folder `run` with len(PLAN) episodes of `steps` control steps; returns its manifest rows."""
    os.makedirs(os.path.join(run, "episodes"))
    with open(os.path.join(run, "config.json"), "w") as f:
        json.dump({"worlds": 2, "task": "container_block", "engine": "cpu", "seed": 0}, f)
    rows = []
    for i, ((demo, kind, path, verdict, truth, world), T) in enumerate(zip(PLAN, steps)):
        ep = _episode(demo, T, kind, path, verdict, truth, world, i)
        rel = f"episodes/episode_{i:06d}.mcap"
        res = write_episode(os.path.join(run, rel), ep)
        rows.append({"task": ep.meta["task"], "world": world, "seed": 0, "kind": kind, "loop_index": 0,
                     "fsm_path": path, "verdict": bool(verdict), "ground_truth": truth, "skills": ep.meta["skills"],
                     "vqa_received": verdict is not None, "episode_index": i, "file": rel, "num_steps": T,
                     "message_counts": res.message_counts, "bytes": res.num_bytes, "sha256": res.sha256})
    with open(os.path.join(run, "manifest.jsonl"), "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)
    return rows


def read_export(out: str) -> dict:
    """An export read with pyarrow: info, stats, tasks (list by index), episodes rows, frames table."""
    with open(os.path.join(out, "meta", "info.json")) as f:
        info = json.load(f)
    with open(os.path.join(out, "meta", "stats.json")) as f:
        stats = json.load(f)
    tasks = pq.read_table(os.path.join(out, "meta", "tasks.parquet")).to_pylist()
    episodes = pq.read_table(os.path.join(out, "meta", "episodes", "chunk-000", "file-000.parquet")).to_pylist()
    files = sorted(os.path.join(d, f) for d, _, fs in os.walk(os.path.join(out, "data")) for f in fs)
    frames = pa.concat_tables([pq.read_table(f) for f in files]) if files else None
    return {"info": info, "stats": stats, "tasks": [t["task"] for t in sorted(tasks, key=lambda t: t["task_index"])],
            "episodes": episodes, "frames": frames, "data_files": files}
