"""Episode assembly: sensordata rows of one world -> a `datasets.Episode` (factory episodes and library demos).

The factory (`factory.Factory._store`) and the demo recorder (`library_record`) both turn a
world's recorded sensordata into the same arrays (TCP pose, joint positions, finger opening,
tracked-body poses) and the same metadata (objects, versions); this is the one place that does.
"""

from __future__ import annotations

import dataclasses

import jax
import mujoco
import numpy as np

from radar_mjx import __version__
from radar_mjx.datasets.episode import Episode, Replay
from radar_mjx.datasets.rotations import quat_to_mat
from radar_mjx.envs import scene as scene_lib, tasks as tasks_lib

JOINT_NAMES = scene_lib.ARM_JOINTS + scene_lib.FINGER_JOINTS


def objects_meta(task: tasks_lib.TaskSpec) -> list[dict]:
    """meta['objects']: the grounding vocabulary, ids 1..K in task order."""
    return [{"id": k + 1, "name": o.name, "kind": o.kind, "shape": o.shape, "label": o.label}
            for k, o in enumerate(task.objects)]


def versions() -> dict[str, str]:
    """meta['versions']: the packages that produced an episode."""
    return {"radar_mjx": __version__, "mujoco": mujoco.__version__, "jax": jax.__version__}


@dataclasses.dataclass(frozen=True)
class RobotState:
    """Per-step arrays read from sensordata sd [T, ns]: ee_pose [T, 4, 4] (m), joint_pos [T, 9] rad / m
    (JOINT_NAMES), gripper [T] finger opening (m), body_pos [T, B, 3] m, body_quat [T, B, 4] (w, x, y, z)."""

    ee_pose: np.ndarray
    joint_pos: np.ndarray
    gripper: np.ndarray
    body_pos: np.ndarray
    body_quat: np.ndarray


def robot_state(info: scene_lib.SceneInfo, sd: np.ndarray, bodies: tuple[str, ...]) -> RobotState:
    """The RobotState of sensordata rows sd [T, ns] for the tracked bodies `bodies`."""
    ee = np.tile(np.eye(4), (len(sd), 1, 1))
    ee[:, :3, :3] = quat_to_mat(np.asarray(info.sensor(sd, "tcp_quat"), np.float64))   # NumPy: no JAX dispatch in writer threads
    ee[:, :3, 3] = info.sensor(sd, "tcp_pos")
    q = np.concatenate([info.sensor(sd, f"q_{j}") for j in JOINT_NAMES], -1)
    bp, bq = info.body_poses(sd, bodies)
    return RobotState(ee_pose=ee, joint_pos=q,
                      gripper=info.sensor(sd, "q_finger_joint1")[:, 0] + info.sensor(sd, "q_finger_joint2")[:, 0],
                      body_pos=bp, body_quat=bq)


def assemble_episode(state: RobotState, *, meta: dict, bodies: tuple[str, ...], time_s: np.ndarray,
                     grip_cmd: np.ndarray, action_ee: np.ndarray, action_grip: np.ndarray, points: np.ndarray,
                     point_ids: np.ndarray, points_step: np.ndarray, replay: Replay | None, scene_xml: str | None,
                     decimals: int | None = None) -> Episode:
    """An Episode of one world's recording. decimals: round poses, joints and targets (float64) to
    this many decimals (library demos keep their JSON short); None keeps the arrays as they are."""
    if decimals is None:
        r = lambda a: a  # noqa: E731
    else:
        r = lambda a: np.round(np.asarray(a, np.float64), decimals)  # noqa: E731
    return Episode(
        meta=meta, time_s=time_s, ee_pose=r(state.ee_pose), gripper=r(state.gripper), grip_cmd=grip_cmd,
        joint_pos=r(state.joint_pos), joint_names=JOINT_NAMES, body_pos=r(state.body_pos),
        body_quat=r(state.body_quat), body_names=bodies, points=points, point_ids=point_ids,
        points_step=points_step, action_ee=r(np.asarray(action_ee, np.float64)), action_grip=action_grip,
        replay=replay, scene_xml=scene_xml)
