"""Episode assembly: sensordata rows of one world -> a `datasets.Episode` (factory episodes and library demos).

The factory (`storage.EpisodeStore`) and the demo recorder (`library_record`) both turn a world's
recorded sensordata into the same arrays (TCP pose, joint positions, finger opening, tracked-body
poses) and the same metadata (objects, versions); this is the one place that does. A factory
episode's metadata is an `EpisodeMeta`, and its manifest row is derived from the same fields.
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
from radar_mjx.records import Pending, Span, Verdict

JOINT_NAMES = scene_lib.ARM_JOINTS + scene_lib.FINGER_JOINTS


def objects_meta(task: tasks_lib.TaskSpec) -> list[dict]:
    """meta['objects']: the grounding vocabulary, ids 1..K in task order."""
    return [{"id": k + 1, "name": o.name, "kind": o.kind, "shape": o.shape, "label": o.label}
            for k, o in enumerate(task.objects)]


def versions() -> dict[str, str]:
    """meta['versions']: the packages that produced an episode."""
    return {"radar_mjx": __version__, "mujoco": mujoco.__version__, "jax": jax.__version__}


@dataclasses.dataclass(frozen=True)
class PredicateRecord:
    """What `radar-mjx replay` needs to recompute the held predicate: per subtask its goal and the
    control steps its hold counter ran over (records.Span, closed ones), the object positions at
    plan start (plan_start_obj_pos [K][3] m, float32 as the factory computed them), the hold window
    (hold_steps) and the dtype of the recorded sensordata."""

    spans: tuple[Span, ...]
    plan_start_obj_pos: list
    hold_steps: int
    dtype: str

    def to_meta(self) -> dict:
        return {"spans": [sp.to_meta() for sp in self.spans], "plan_start_obj_pos": self.plan_start_obj_pos,
                "hold_steps": self.hold_steps, "dtype": self.dtype}


# The manifest row's keys, in order: each is a field of EpisodeMeta (one source for both).
MANIFEST_KEYS = ("task", "world", "seed", "kind", "loop_index", "fsm_path", "verdict", "ground_truth", "skills",
                 "vqa_received")


@dataclasses.dataclass(frozen=True)
class EpisodeMeta:
    """The metadata of one factory episode (the MCAP `episode` record; the required keys are
    datasets.episode.REQUIRED_META's) and, from the same fields, its manifest row (MANIFEST_KEYS).

    kind: forward | reverse; task: the plan's task id; skills / texts: per subtask; world: the
    world's index in the run; seed; loop_index: B->C->B loop; fsm_path: FSM letters; engine;
    versions; subtask_vqa / subtask_ground_truth: per subtask the Verdict and the held predicate;
    objects: the grounding vocabulary (objects_meta); relevant_ids: the cloud masks' ids;
    executor; vlm: the backend's name; predicate_record: PredicateRecord; verdict / ground_truth:
    every subtask judged a success / held (records.Pending's); vqa_received: every verdict came
    back; scene: the scene file of a scene-file run ('' otherwise; the key is left out then);
    episode_index: the writer's."""

    kind: str
    task: str
    skills: tuple[str, ...]
    texts: tuple[str, ...]
    world: int
    seed: int
    loop_index: int
    fsm_path: tuple[str, ...]
    engine: str
    versions: dict
    subtask_vqa: tuple[Verdict, ...]
    subtask_ground_truth: tuple[bool, ...]
    objects: list
    relevant_ids: tuple[int, ...]
    executor: str
    vlm: str
    predicate_record: PredicateRecord
    verdict: bool
    ground_truth: bool
    vqa_received: bool
    scene: str = ""
    episode_index: int = -1

    @classmethod
    def of(cls, p: Pending, **fields) -> "EpisodeMeta":
        """The metadata of recording p; fields: task (when p names none), world, seed, engine,
        versions, objects, executor, vlm, scene, and predicate_record's hold_steps / dtype."""
        rec = PredicateRecord(spans=tuple(sp for sp in p.spans if sp.num_steps is not None),
                              plan_start_obj_pos=p.plan_ref, hold_steps=fields.pop("hold_steps"),
                              dtype=fields.pop("dtype"))
        task = p.task_id or fields.pop("task")
        fields.pop("task", None)
        return cls(kind=p.kind, task=task, skills=p.skills, texts=p.texts, loop_index=p.loop, fsm_path=p.fsm_path,
                   subtask_vqa=p.verdicts, subtask_ground_truth=p.truths, relevant_ids=tuple(sorted(p.relevant)),
                   predicate_record=rec, verdict=p.verdict, ground_truth=p.ground_truth,
                   vqa_received=all(v.received for v in p.verdicts), **fields)

    def to_meta(self) -> dict:
        """Episode.meta (JSON values)."""
        last = self.subtask_vqa[-1] if self.subtask_vqa else None
        meta = {
            "kind": self.kind, "task": self.task, "skills": list(self.skills), "text": "; ".join(self.texts),
            "world": self.world, "seed": self.seed, "loop_index": self.loop_index, "fsm_path": list(self.fsm_path),
            "engine": self.engine, "versions": self.versions,
            "vqa": {"question": last.question if last else "", "answer": last.answer if last else "",
                    "verdict": self.verdict},
            "subtask_vqa": [v.to_meta() for v in self.subtask_vqa],
            "subtask_ground_truth": list(self.subtask_ground_truth), "ground_truth": self.ground_truth,
            "objects": self.objects, "relevant_ids": list(self.relevant_ids), "executor": self.executor,
            "vlm": self.vlm, "predicate_record": self.predicate_record.to_meta(),
        }
        if self.scene:   # a scene-file run: the file rebuilds the objects and goals (replay)
            meta["scene"] = self.scene
        meta["episode_index"] = self.episode_index
        return meta

    def manifest_row(self) -> dict:
        """The manifest row's fields of this episode (the writer adds index, file, counts, sha256)."""
        return {k: list(v) if isinstance(v := getattr(self, k), tuple) else v for k in MANIFEST_KEYS}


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
