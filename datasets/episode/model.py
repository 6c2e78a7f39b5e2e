"""The Episode model: what one stored trajectory holds, its checks (shapes, dtypes, REQUIRED_META),
and the constants of its MCAP layout shared by `writer.py` and `reader.py`."""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Mapping

import numpy as np

from .. import schemas as sc

EPISODE_KINDS = ("demo", "forward", "reverse")

# Required keys of Episode.meta -> what each holds. Extra keys are allowed (any JSON value).
REQUIRED_META: dict[str, str] = {
    "kind": 'str, one of "demo", "forward", "reverse"',
    "task": "str, task id (e.g. 'push_block')",
    "skills": "list[str], non-empty: the skill(s) this trajectory performs, in order",
    "text": "str, the natural-language instruction",
    "world": "int, world index in the run (0 for a demo)",
    "seed": "int, seed of the scene / episode",
    "episode_index": "int, index of the episode in its world",
    "loop_index": "int, B->C->B loop index on the same plan (0 first)",
    "fsm_path": "list[str], FSM states visited, e.g. ['A', 'B', 'C', 'D'] ([] for a demo)",
    "engine": "str, physics engine ('cpu', 'mjx', or e.g. 'real' for an imported demo)",
    "versions": "dict[str, str], package versions (radar_mjx, mujoco, jax, ...)",
    "vqa": "dict {question: str, answer: str, verdict: bool | None}",
    "ground_truth": "bool, the held success predicate",
    "objects": "list of {id: int >= 1, name, kind, shape, label: str}: the grounding vocabulary",
    "relevant_ids": "list[int], object ids in the point-cloud mask (subset of objects' ids)",
}

_FORMAT_RECORD = "radar.format"
_META_RECORD = "episode"
_SCENE_ATTACHMENT = "scene.xml"
_CHUNK_SIZE = 4 << 20
_LIBRARY = f"radar_mjx.datasets/{sc.FORMAT_NAME}-{sc.FORMAT_VERSION}"
_TMP_INFIX = ".tmp-"
_MAGIC = b"\x89MCAP0\r\n"

# Packed point of /points: float32 x, y, z + uint32 object_id, 16 bytes, little-endian.
_POINT_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("object_id", "<u4")])
_POINT_FIELDS = [
    {"name": "x", "offset": 0, "type": sc.NUMERIC_FLOAT32},
    {"name": "y", "offset": 4, "type": sc.NUMERIC_FLOAT32},
    {"name": "z", "offset": 8, "type": sc.NUMERIC_FLOAT32},
    {"name": "object_id", "offset": 12, "type": sc.NUMERIC_UINT32},
]
_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}

# Message encodings of an episode file (MCAP channel message_encoding); the default is the one
# benchmarks/mcap_encoding.py measured faster (benchmarks/RESULTS.md) that Foxglove and rerun accept.
MCAP_ENCODINGS = ("protobuf", "json")
DEFAULT_ENCODING = "protobuf"


def _json_codec():
    from . import json_codec
    return json_codec


def _protobuf_codec():
    from . import protobuf_codec
    return protobuf_codec


# encoding -> loader of its codec module (imported on first use: JSON files never import protobuf).
CODECS = {"protobuf": _protobuf_codec, "json": _json_codec}


class EpisodeFormatError(ValueError):
    """An episode file that cannot be read: names the file and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


# --------------------------------------------------------------------------- the Episode
@dataclasses.dataclass(eq=False)
class Replay:
    """What `radar-mjx replay` needs to re-simulate an episode exactly (MuJoCo C, `cpu` engine).

    Attributes (T control steps, K = state_every_k):
      ctrl:          [T, nu] float64, the ctrl applied at each control step (held for `substeps`).
      states:        [T//K + 1, nstate] float64, `mj_getState(m, d, state_spec)` at steps
                     0, K, 2K, ...; state j is taken *before* ctrl[j*K] is applied, and step T
                     (when K divides T) is the final state after the last ctrl.
      state_every_k: K >= 1.
      state_spec:    mjtState bitmask used for `states` (e.g. mjSTATE_FULLPHYSICS).
      substeps:      physics steps per control step.
      mocap_pos:     [nmocap, 3] float64, mocap body positions (constant over the episode).
      mocap_quat:    [nmocap, 4] float64, (w, x, y, z), constant over the episode.
    """

    ctrl: np.ndarray
    states: np.ndarray
    state_every_k: int
    state_spec: int
    substeps: int
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray

    def __post_init__(self):
        self.ctrl = _float_array(self.ctrl, "replay.ctrl", ndim=2)
        self.states = _float_array(self.states, "replay.states", ndim=2)
        self.mocap_pos = _float_array(self.mocap_pos, "replay.mocap_pos", shape=(None, 3))
        self.mocap_quat = _float_array(self.mocap_quat, "replay.mocap_quat", shape=(None, 4))
        for name in ("state_every_k", "state_spec", "substeps"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"replay.{name} must be an int, got {v!r}")
            setattr(self, name, int(v))
        if self.state_every_k < 1 or self.substeps < 1 or self.state_spec < 0:
            raise ValueError("replay.state_every_k and replay.substeps must be >= 1, "
                             "replay.state_spec >= 0")
        n_states = self.ctrl.shape[0] // self.state_every_k + 1
        if self.states.shape[0] != n_states:
            raise ValueError(f"replay.states has {self.states.shape[0]} rows, expected "
                             f"T//K + 1 = {self.ctrl.shape[0]}//{self.state_every_k} + 1 = {n_states}")
        if self.mocap_pos.shape[0] != self.mocap_quat.shape[0]:
            raise ValueError("replay.mocap_pos and replay.mocap_quat differ in nmocap")

    @property
    def initial_state(self) -> np.ndarray:
        """[nstate] float64: the state at step 0 (`states[0]`)."""
        return self.states[0]

    @property
    def state_steps(self) -> np.ndarray:
        """[T//K + 1] int64: the control step of each row of `states`."""
        return np.arange(self.states.shape[0], dtype=np.int64) * self.state_every_k


@dataclasses.dataclass(eq=False)
class Episode:
    """One stored trajectory (a library demo, a forward or a reverse episode), world frame, SI units.

    T control steps (50 Hz unless `time_s` says otherwise), B tracked bodies, J joints, Tp stored
    point clouds of P points, H action horizon. Arrays are converted to the dtypes below on
    construction (a float32 pose becomes float64: exact) and checked; a bad field raises ValueError
    naming it.

    Attributes:
      meta:        dict of JSON values, see REQUIRED_META (numpy scalars/tuples become JSON types).
      time_s:      [T] float64, s since episode start, >= 0, strictly increasing (also in ns).
      ee_pose:     [T, 4, 4] float64, TCP pose T_WE (homogeneous).
      gripper:     [T] float64, finger opening, m.
      grip_cmd:    [T] float64, gripper command 0 (closed) .. 1 (open).
      joint_pos:   [T, J] float64, rad / m; J = len(joint_names) (9 for the Panda).
      joint_names: tuple[str, ...] of J unique names.
      body_pos:    [T, B, 3] float64, m.
      body_quat:   [T, B, 4] float64, (w, x, y, z).
      body_names:  tuple[str, ...] of B unique names (objects; robot links optional).
      points:      [Tp, P, 3] float32 or float16, segmented cloud, m (float64 is refused).
      point_ids:   [Tp, P] int32, object id per point, 0 = none; nonzero ids are objects' ids.
      points_step: [Tp] int64, strictly increasing control-step index of each cloud (every k-th
                   step: np.arange(0, T, k)); the cloud's time is time_s[points_step].
      action_ee:   [T, 4, 4] or [T, H, 4, 4] float64, executor EE targets (world).
      action_grip: [T] or [T, H] float64 (action_ee.shape[:-2]), gripper targets 0..1.
      replay:      Replay or None (None: no physics record, e.g. a demo imported from a robot).
      scene_xml:   the scene MJCF text, or None.
    """

    meta: dict[str, Any]
    time_s: np.ndarray
    ee_pose: np.ndarray
    gripper: np.ndarray
    grip_cmd: np.ndarray
    joint_pos: np.ndarray
    joint_names: tuple[str, ...]
    body_pos: np.ndarray
    body_quat: np.ndarray
    body_names: tuple[str, ...]
    points: np.ndarray
    point_ids: np.ndarray
    points_step: np.ndarray
    action_ee: np.ndarray
    action_grip: np.ndarray
    replay: Replay | None = None
    scene_xml: str | None = None

    def __post_init__(self):
        self.meta = validate_meta(_jsonable(self.meta, "meta"))
        self.time_s = _float_array(self.time_s, "time_s", ndim=1)
        T = self.time_s.shape[0]
        if T < 1:
            raise ValueError("time_s is empty: an episode has at least one step")
        if self.time_s[0] < 0 or np.any(np.diff(self.time_s) <= 0):
            raise ValueError("time_s must be >= 0 and strictly increasing")
        if np.any(np.diff(_time_ns(self.time_s)) <= 0):
            raise ValueError("time_s steps closer than 1 ns (log times must increase)")
        self.ee_pose = _float_array(self.ee_pose, "ee_pose", shape=(T, 4, 4))
        self.gripper = _float_array(self.gripper, "gripper", shape=(T,))
        self.grip_cmd = _float_array(self.grip_cmd, "grip_cmd", shape=(T,))
        self.joint_names = _names(self.joint_names, "joint_names")
        self.joint_pos = _float_array(self.joint_pos, "joint_pos", shape=(T, len(self.joint_names)))
        self.body_names = _names(self.body_names, "body_names")
        B = len(self.body_names)
        self.body_pos = _float_array(self.body_pos, "body_pos", shape=(T, B, 3))
        self.body_quat = _float_array(self.body_quat, "body_quat", shape=(T, B, 4))

        self.points = np.asarray(self.points)
        if self.points.dtype not in (np.float32, np.float16):
            raise ValueError(f"points must be float32 or float16, got {self.points.dtype} "
                             "(cast explicitly: storage is float32, float64 would not round trip)")
        _check_shape(self.points, "points", (None, None, 3))
        if not np.all(np.isfinite(self.points)):
            raise ValueError("points has non-finite values")
        Tp, P = self.points.shape[:2]
        ids = np.asarray(self.point_ids)
        if ids.dtype.kind not in "iu":
            raise ValueError(f"point_ids must be integers, got {ids.dtype}")
        _check_shape(ids, "point_ids", (Tp, P))
        if ids.size and (ids.min() < 0 or ids.max() > np.iinfo(np.int32).max):
            raise ValueError("point_ids must lie in [0, 2**31)")
        self.point_ids = ids.astype(np.int32, copy=False)
        step = np.asarray(self.points_step)
        if step.dtype.kind not in "iu":
            raise ValueError(f"points_step must be integers, got {step.dtype}")
        _check_shape(step, "points_step", (Tp,))
        self.points_step = step.astype(np.int64, copy=False)
        if Tp and (self.points_step[0] < 0 or self.points_step[-1] >= T
                   or np.any(np.diff(self.points_step) <= 0)):
            raise ValueError(f"points_step must be strictly increasing step indices in [0, {T})")

        self.action_ee = _float_array(self.action_ee, "action_ee")
        if self.action_ee.shape[:1] != (T,) or self.action_ee.ndim not in (3, 4) \
                or self.action_ee.shape[-2:] != (4, 4):
            raise ValueError(f"action_ee must be [T, 4, 4] or [T, H, 4, 4] with T={T}, "
                             f"got {list(self.action_ee.shape)}")
        self.action_grip = _float_array(self.action_grip, "action_grip",
                                        shape=self.action_ee.shape[:-2])

        if self.replay is not None:
            if not isinstance(self.replay, Replay):
                raise ValueError(f"replay must be a Replay or None, got {type(self.replay).__name__}")
            if self.replay.ctrl.shape[0] != T:
                raise ValueError(f"replay.ctrl has {self.replay.ctrl.shape[0]} rows, expected T={T}")
        if self.scene_xml is not None and not isinstance(self.scene_xml, str):
            raise ValueError("scene_xml must be a str or None")

        object_ids = {o["id"] for o in self.meta["objects"]}
        stray = set(np.unique(self.point_ids).tolist()) - object_ids - {0}
        if stray:
            raise ValueError(f"point_ids {sorted(stray)[:8]} are not ids of meta['objects']")

    @property
    def num_steps(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.points.shape[1])

    @property
    def points_time_s(self) -> np.ndarray:
        """[Tp] float64, the time of each stored cloud."""
        return self.time_s[self.points_step]

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array field by name (replay fields as `replay.<name>`), for tests and exporters."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if isinstance(getattr(self, f.name), np.ndarray)}
        if self.replay is not None:
            out.update({f"replay.{f.name}": getattr(self.replay, f.name)
                        for f in dataclasses.fields(self.replay)
                        if isinstance(getattr(self.replay, f.name), np.ndarray)})
        return out


@dataclasses.dataclass(frozen=True)
class WriteResult:
    """What `write_episode` did: the final path, messages per topic, size and SHA-256 of the file."""

    path: str
    message_counts: dict[str, int]
    num_bytes: int
    sha256: str


# --------------------------------------------------------------------------- validation helpers
def _check_shape(a: np.ndarray, name: str, shape) -> None:
    if a.ndim != len(shape) or any(s is not None and d != s for d, s in zip(a.shape, shape)):
        want = ", ".join("*" if s is None else str(s) for s in shape)
        raise ValueError(f"{name} must have shape [{want}], got {list(a.shape)}")


def _float_array(a, name: str, *, shape=None, ndim: int | None = None) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a float array, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if shape is not None:
        _check_shape(arr, name, shape)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite values")
    return arr


def _names(names, field: str) -> tuple[str, ...]:
    out = tuple(names)
    if not all(isinstance(n, str) and n for n in out):
        raise ValueError(f"{field} must be non-empty strings")
    if len(set(out)) != len(out):
        raise ValueError(f"{field} has duplicates")
    return out


def _jsonable(v, where: str):
    """Deep copy of `v` as plain JSON types (numpy scalars and arrays, tuples converted)."""
    if isinstance(v, dict):
        if not all(isinstance(k, str) for k in v):
            raise ValueError(f"{where}: keys must be strings")
        return {k: _jsonable(x, f"{where}.{k}") for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x, f"{where}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist(), where)
    if isinstance(v, np.generic):
        v = v.item()
    if v is None or isinstance(v, (bool, int, str)):
        return v
    if isinstance(v, float):
        if not np.isfinite(v):
            raise ValueError(f"{where}: non-finite number {v}")
        return v
    raise ValueError(f"{where}: {type(v).__name__} is not a JSON value")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_str_list(v) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def validate_meta(meta: Mapping[str, Any]) -> dict[str, Any]:
    """Check the required keys of an episode's metadata; returns it, raises ValueError naming the key."""
    if not isinstance(meta, Mapping):
        raise ValueError(f"meta must be a dict, got {type(meta).__name__}")
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"meta is missing required key(s) {missing}")

    def bad(key: str) -> ValueError:
        return ValueError(f"meta[{key!r}] must be {REQUIRED_META[key]}, got {meta[key]!r}")

    if meta["kind"] not in EPISODE_KINDS:
        raise bad("kind")
    for k in ("task", "text", "engine"):
        if not isinstance(meta[k], str):
            raise bad(k)
    if not _is_str_list(meta["skills"]) or not meta["skills"]:
        raise bad("skills")
    for k in ("world", "seed", "episode_index", "loop_index"):
        if not _is_int(meta[k]):
            raise bad(k)
    if not _is_str_list(meta["fsm_path"]):
        raise bad("fsm_path")
    v = meta["versions"]
    if not isinstance(v, dict) or not all(isinstance(x, str) for x in v.values()):
        raise bad("versions")
    q = meta["vqa"]
    if (not isinstance(q, dict) or not isinstance(q.get("question"), str)
            or not isinstance(q.get("answer"), str) or "verdict" not in q
            or not (q["verdict"] is None or isinstance(q["verdict"], bool))):
        raise bad("vqa")
    if not isinstance(meta["ground_truth"], bool):
        raise bad("ground_truth")
    objs = meta["objects"]
    if not isinstance(objs, list):
        raise bad("objects")
    for o in objs:
        if (not isinstance(o, dict) or not _is_int(o.get("id")) or o["id"] < 1
                or not all(isinstance(o.get(k), str) for k in ("name", "kind", "shape", "label"))):
            raise ValueError(f"meta['objects'] entry {o!r} must be {REQUIRED_META['objects']}")
    ids = [o["id"] for o in objs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"meta['objects'] has duplicate ids {ids}")
    rel = meta["relevant_ids"]
    if not isinstance(rel, list) or not all(_is_int(i) for i in rel):
        raise bad("relevant_ids")
    if set(rel) - set(ids):
        raise ValueError(f"meta['relevant_ids'] {sorted(set(rel) - set(ids))} are not object ids")
    return dict(meta)


def _time_ns(time_s: np.ndarray) -> np.ndarray:
    return np.round(time_s * 1e9).astype(np.int64)


@dataclasses.dataclass(frozen=True)
class StepArrays:
    """Per-step values both message encodings write, as the messages order them (world frame):
    body_pos [T, B, 3] m, body_quat [T, B, 4] (x, y, z, w), ee_pos [T, 3] m, ee_quat [T, 4]
    (x, y, z, w), float64; packed: the /points clouds [Tp, P] of _POINT_DTYPE (None without clouds);
    cloud_at: step -> row of `packed`."""

    body_pos: np.ndarray
    body_quat: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    packed: np.ndarray | None
    cloud_at: dict


def step_arrays(ep: "Episode") -> StepArrays:
    from ..rotations import mat_to_quat_xyzw

    cloud_at = {int(s): i for i, s in enumerate(ep.points_step)}
    packed = None
    if cloud_at:
        packed = np.empty(ep.points.shape[:2], _POINT_DTYPE)
        pts = ep.points.astype(np.float32, copy=False)
        packed["x"], packed["y"], packed["z"] = pts[..., 0], pts[..., 1], pts[..., 2]
        packed["object_id"] = ep.point_ids
    return StepArrays(body_pos=ep.body_pos, body_quat=ep.body_quat[..., [1, 2, 3, 0]], ee_pos=ep.ee_pose[:, :3, 3],
                      ee_quat=mat_to_quat_xyzw(ep.ee_pose[:, :3, :3]), packed=packed, cloud_at=cloud_at)


@dataclasses.dataclass(frozen=True)
class StepColumns:
    """StepArrays as Python lists (converted once, fast, then sliced per step) with joints [T][J],
    grip / cmd / time_s [T]; cloud_at and packed as in StepArrays."""

    body_pos: list
    body_quat: list
    ee_pos: list
    ee_quat: list
    joints: list
    grip: list
    cmd: list
    time_s: list
    cloud_at: dict
    packed: np.ndarray | None


def step_columns(ep: "Episode") -> StepColumns:
    a = step_arrays(ep)
    return StepColumns(body_pos=a.body_pos.tolist(), body_quat=a.body_quat.tolist(), ee_pos=a.ee_pos.tolist(),
                       ee_quat=a.ee_quat.tolist(), joints=ep.joint_pos.tolist(), grip=ep.gripper.tolist(),
                       cmd=ep.grip_cmd.tolist(), time_s=ep.time_s.tolist(), cloud_at=a.cloud_at, packed=a.packed)
