"""The feature schema of a radar-mjx LeRobot export and the per-frame columns of one Episode.

Frames are the episode's control steps (fps = 1 / control period). World frame, SI units,
quaternions (x, y, z, w) with w >= 0 (DESIGN.md: MuJoCo's (w, x, y, z) is converted on export).

| key                              | dtype   | shape   | what |
|----------------------------------|---------|---------|------|
| observation.state                | float32 | [J + 1] | arm joint positions (rad), then the finger opening (m) |
| observation.ee_pose              | float32 | [7]     | TCP position (m) + orientation quaternion (x, y, z, w) |
| action                           | float32 | [8]     | executor EE target position (m) + quaternion (x, y, z, w) + gripper target (0 closed .. 1 open) |
| observation.images.<camera>      | video   | [H, W, 3] | (optional) rendered from the replay record, mp4 per camera |
| observation.points               | float32 | [P, 3]  | (optional) segmented cloud (m), the latest stored one (clouds are stored every K steps) |
| observation.points_mask          | bool    | [P]     | True where a slot holds a real point (object id > 0); the rest is padding |
| observation.points_object_id     | int32   | [P]     | object id per point (0 = padding); ids are the episode's `objects` |
| observation.points_frame_index   | int64   | [1]     | frame the cloud was taken at (-1: none yet) |
| timestamp, frame_index, episode_index, index, task_index | LeRobot's defaults |

The per-frame task string is the command of the subtask that frame belongs to (`frame_tasks`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..episode import Episode
from ..rotations import mat_to_quat_xyzw

CODEBASE_VERSION = "v3.0"
STATE = "observation.state"
EE_POSE = "observation.ee_pose"
ACTION = "action"
POINTS = "observation.points"
POINTS_MASK = "observation.points_mask"
POINTS_ID = "observation.points_object_id"
POINTS_FRAME = "observation.points_frame_index"
IMAGES = "observation.images."
INDEX_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")

_POSE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw"]
_FPS_TOLERANCE = 1e-6     # relative: a control period must give an integer fps to this precision


@dataclasses.dataclass(frozen=True)
class Camera:
    """A rendered camera stream: `observation.images.<name>`, [height, width, 3] uint8 frames."""

    name: str
    height: int
    width: int

    @property
    def key(self) -> str:
        return IMAGES + self.name


@dataclasses.dataclass(frozen=True)
class Schema:
    """What every frame of the export holds (fixed for the whole dataset: LeRobot's `features`).

    fps: frames per second (the control rate). arm_joints: names of the J arm joints of
    observation.state (the episode's joints minus the fingers). num_points: P slots of the cloud
    (0: no cloud features). cameras: the rendered streams (empty: no video).
    """

    fps: int
    arm_joints: tuple[str, ...]
    num_points: int = 0
    cameras: tuple[Camera, ...] = ()

    @staticmethod
    def for_episode(ep: Episode, *, points: bool, cameras: tuple[Camera, ...] = ()) -> "Schema":
        """The schema an export starting with `ep` uses (its joints, its fps, its cloud size)."""
        return Schema(fps=episode_fps(ep), arm_joints=arm_joints(ep),
                      num_points=ep.num_points if points else 0, cameras=tuple(cameras))

    def features(self) -> dict[str, dict]:
        """LeRobot `features` of info.json: key -> {dtype, shape, names[, info]}."""
        f = {
            STATE: {"dtype": "float32", "shape": [len(self.arm_joints) + 1],
                    "names": list(self.arm_joints) + ["gripper_opening"]},
            EE_POSE: {"dtype": "float32", "shape": [7], "names": list(_POSE_NAMES)},
            ACTION: {"dtype": "float32", "shape": [8], "names": list(_POSE_NAMES) + ["gripper"]},
        }
        for c in self.cameras:
            f[c.key] = {"dtype": "video", "shape": [c.height, c.width, 3],
                        "names": ["height", "width", "channels"]}
        if self.num_points:
            P = self.num_points
            f[POINTS] = {"dtype": "float32", "shape": [P, 3], "names": ["point", "xyz"]}
            f[POINTS_MASK] = {"dtype": "bool", "shape": [P], "names": None}
            f[POINTS_ID] = {"dtype": "int32", "shape": [P], "names": None}
            f[POINTS_FRAME] = {"dtype": "int64", "shape": [1], "names": None}
        for k in INDEX_KEYS:
            f[k] = {"dtype": "float32" if k == "timestamp" else "int64", "shape": [1], "names": None}
        return f


def arm_joints(ep: Episode) -> tuple[str, ...]:
    """The episode's joints that are not fingers (the Panda's joint1..joint7)."""
    return tuple(n for n in ep.joint_names if "finger" not in n)


def episode_fps(ep: Episode) -> int:
    """Frames per second of an episode's control steps; ValueError unless the period is fixed and 1/period an integer."""
    if ep.num_steps < 2:
        raise ValueError("an episode of one step has no control period")
    dt = np.diff(ep.time_s)
    period = float(np.median(dt))
    if np.max(np.abs(dt - period)) > _FPS_TOLERANCE * period:
        raise ValueError(f"control steps are not evenly spaced (periods {dt.min():.6g}..{dt.max():.6g} s)")
    fps = round(1.0 / period)
    if abs(fps * period - 1.0) > _FPS_TOLERANCE:
        raise ValueError(f"control period {period:.6g} s is not 1/N s for an integer N (LeRobot's fps is an int)")
    return fps


def frame_tasks(ep: Episode) -> list[str]:
    """[T] the command of the subtask each frame belongs to.

    Subtask i owns frames [start_i, start_{i+1}) of the metadata's predicate_record spans (frames
    before the first span go to the first subtask), and its command is the i-th part of the
    episode's text ("; "-joined per subtask by the factory). An episode without spans, or whose
    text does not split into one part per span, gives every frame the whole text.
    """
    T, text = ep.num_steps, ep.meta["text"]
    spans = (ep.meta.get("predicate_record") or {}).get("spans") or []
    parts = text.split("; ")
    if not spans or len(parts) != len(spans):
        return [text] * T
    out = [parts[0]] * T
    for part, sp in zip(parts, spans):           # spans in order: a later start overwrites the tail
        start = max(0, int(sp["start_step"]))
        out[start:] = [part] * max(0, T - start)
    return out


def _pose7(m: np.ndarray) -> np.ndarray:
    """[..., 4, 4] homogeneous poses -> [..., 7] position + quaternion (x, y, z, w), float32."""
    return np.concatenate([m[..., :3, 3], mat_to_quat_xyzw(m[..., :3, :3])], -1).astype(np.float32)


def episode_columns(ep: Episode, schema: Schema) -> dict[str, np.ndarray]:
    """The per-frame arrays of one episode (every feature of `schema` except the index keys and video).

    Raises ValueError naming the field when the episode does not fit the schema (other joints,
    another control rate, a larger cloud).
    """
    if arm_joints(ep) != schema.arm_joints:
        raise ValueError(f"joints {list(arm_joints(ep))} differ from the export's {list(schema.arm_joints)}")
    fps = episode_fps(ep)
    if fps != schema.fps:
        raise ValueError(f"control rate {fps} Hz differs from the export's {schema.fps} Hz")
    arm = [ep.joint_names.index(n) for n in schema.arm_joints]
    a_ee = ep.action_ee if ep.action_ee.ndim == 3 else ep.action_ee[:, 0]      # first target of the horizon
    a_grip = ep.action_grip if ep.action_grip.ndim == 1 else ep.action_grip[:, 0]
    cols = {
        STATE: np.concatenate([ep.joint_pos[:, arm], ep.gripper[:, None]], -1).astype(np.float32),
        EE_POSE: _pose7(ep.ee_pose),
        ACTION: np.concatenate([_pose7(a_ee), a_grip[:, None].astype(np.float32)], -1),
    }
    if schema.num_points:
        cols.update(_point_columns(ep, schema.num_points))
    return cols


def _point_columns(ep: Episode, P: int) -> dict[str, np.ndarray]:
    """Each frame holds the latest stored cloud (zero-order hold), padded to P slots with mask False."""
    T, Tp, n = ep.num_steps, ep.points.shape[0], ep.num_points
    if n > P:
        raise ValueError(f"point cloud has {n} slots, more than the export's {P}")
    pts = np.zeros((Tp + 1, P, 3), np.float32)            # row Tp: the empty cloud before the first one
    ids = np.zeros((Tp + 1, P), np.int32)
    pts[:Tp, :n] = ep.points.astype(np.float32)
    ids[:Tp, :n] = ep.point_ids
    j = np.searchsorted(ep.points_step, np.arange(T), side="right") - 1      # latest cloud at or before t
    j = np.where(j < 0, Tp, j)
    step = np.append(ep.points_step, -1).astype(np.int64)   # row Tp: no cloud yet
    return {POINTS: pts[j], POINTS_MASK: ids[j] > 0, POINTS_ID: ids[j], POINTS_FRAME: step[j]}
