"""One MCAP file per stored trajectory: library demos and generated episodes share this format.

```python
from radar_mjx.datasets.episode import Episode, write_episode, read_episode, inspect_episode
res = write_episode("runs/r0/episodes/episode_000000.mcap", ep)   # atomic; res.message_counts
ep2 = read_episode(res.path)                                       # exact arrays back
info = inspect_episode(res.path)                                   # metadata + counts, no decode
```

File layout (MCAP, zstd chunks, JSON-Schema + JSON messages, see `schemas.py`; byte-identical for
the same `Episode`, as nothing in it reads the clock):

    header            profile "radar.episode"
    metadata "radar.format"  {format, version, num_steps, num_point_steps, scene_xml_sha256}
    metadata "episode"       Episode.meta, every value a JSON string (validated: REQUIRED_META)
    attachment "scene.xml"   the scene MJCF (optional)
    /task          foxglove.Log             1      the instruction text, at step 0
    /tf            foxglove.FrameTransforms T      all tracked bodies of a step in one message
    /ee_pose       foxglove.PoseInFrame     T      TCP pose (+ exact `matrix`)
    /joint_states  foxglove.JointStates     T      joint positions
    /gripper       radar.Gripper            T      opening (m), command, exact time_s
    /action        radar.Action             T      H EE targets + H gripper targets per step
    /points        foxglove.PointCloud      Tp     x, y, z float32 + object_id uint32, at points_step
    /replay        radar.ReplayChunk        T//K+1 (optional) state every K steps + the ctrl between
    /vqa           radar.Vqa                1      question, answer, verdict, ground_truth, last step

Per-step messages are logged at `round(time_s * 1e9)` ns. Channel metadata carries names and
shapes (`body_names`, `joint_names`, `num_points`, `dtype`, `shape`, replay sizes) so a reader
knows every array's shape before decoding, and an empty axis (no joints, no bodies) still works.

Exactness: every array reads back identical (values and dtype) to the `Episode` that was written.
Floats travel as JSON numbers in shortest round-trip repr (exact for float64) or as base64
little-endian bytes. float16 clouds are stored as float32 (an exact widening, Foxglove has no
float16 field type) and narrowed back on read, so they are exact too; zstd absorbs most of the
zero mantissa bits.

The replay record is `/replay` messages, not a `replay.npz` attachment: an npz is a zip that embeds
wall-clock timestamps (the file would no longer be byte-deterministic), the mcap reader does not
check attachment CRCs but does check every chunk's, and the chunk-per-K-steps layout lines up with
the stored states, so a replay audit can start at any stored state. Decoding is base64 -> float64.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import io
import json
import os
import struct
from typing import Any, Callable, Iterator, Mapping

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from . import schemas as sc

__all__ = [
    "EPISODE_KINDS",
    "REQUIRED_META",
    "Episode",
    "EpisodeFormatError",
    "Replay",
    "WriteResult",
    "encode_episode",
    "inspect_episode",
    "read_episode",
    "temp_path",
    "validate_meta",
    "write_episode",
]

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


# --------------------------------------------------------------------------- small numerics
def _time_ns(time_s: np.ndarray) -> np.ndarray:
    return np.round(time_s * 1e9).astype(np.int64)


def _stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _mat_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] -> unit quaternions [..., 4] (x, y, z, w), w >= 0."""
    m = R.reshape(-1, 3, 3)
    t = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Four candidate magnitudes (Shepperd): pick the largest for stability.
    cand = np.stack([1 + t, 1 + 2 * m[:, 0, 0] - t, 1 + 2 * m[:, 1, 1] - t,
                     1 + 2 * m[:, 2, 2] - t], -1)
    k = np.argmax(cand, -1)
    s = np.sqrt(np.maximum(cand[np.arange(len(k)), k], 1e-300))
    q = np.empty((len(k), 4))  # w, x, y, z
    d = {  # for each branch, the other three components x 4 s
        0: (m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]),
        1: (m[:, 2, 1] - m[:, 1, 2], m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0]),
        2: (m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], m[:, 1, 2] + m[:, 2, 1]),
        3: (m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]),
    }
    others = {0: (1, 2, 3), 1: (0, 2, 3), 2: (0, 1, 3), 3: (0, 1, 2)}
    for b in range(4):
        sel = k == b
        if not sel.any():
            continue
        q[sel, b] = 0.5 * s[sel]
        for j, num in zip(others[b], d[b]):
            q[sel, j] = num[sel] / (2 * s[sel])
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q[:, [1, 2, 3, 0]].reshape(R.shape[:-2] + (4,))


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


# --------------------------------------------------------------------------- writing
def temp_path(path: str | os.PathLike) -> str:
    """The temporary name `write_episode` writes `path` under: `<path>.tmp-<pid>`."""
    return f"{os.fspath(path)}{_TMP_INFIX}{os.getpid()}"


def _dumps(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _channel_metadata(ep: Episode) -> dict[str, dict[str, str]]:
    md = {
        "/tf": {"body_names": json.dumps(list(ep.body_names))},
        "/joint_states": {"joint_names": json.dumps(list(ep.joint_names))},
        "/points": {"num_points": str(ep.num_points), "dtype": str(ep.points.dtype)},
        "/action": {"shape": json.dumps(list(ep.action_ee.shape[1:]))},
    }
    if ep.replay is not None:
        r = ep.replay
        md["/replay"] = {
            "nu": str(r.ctrl.shape[1]), "nstate": str(r.states.shape[1]),
            "state_every_k": str(r.state_every_k), "state_spec": str(r.state_spec),
            "substeps": str(r.substeps),
            "mocap_pos": json.dumps(r.mocap_pos.tolist()),
            "mocap_quat": json.dumps(r.mocap_quat.tolist()),
        }
    return md


def _episode_messages(ep: Episode) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, data) in file order: per step all of its topics, log times never decrease."""
    T = ep.num_steps
    ns = _time_ns(ep.time_s).tolist()
    stamps = [_stamp(n) for n in ns]
    last = T - 1
    yield "/task", ns[0], _dumps({"timestamp": stamps[0], "level": sc.LOG_INFO,
                                  "message": ep.meta["text"], "name": ep.meta["task"],
                                  "file": "", "line": 0})
    # Convert whole arrays to Python lists once (fast), then slice per step.
    body_p = ep.body_pos.tolist()
    body_q = ep.body_quat[..., [1, 2, 3, 0]].tolist()  # (w,x,y,z) -> (x,y,z,w)
    ee_m = ep.ee_pose.tolist()
    ee_p = ep.ee_pose[:, :3, 3].tolist()
    ee_q = _mat_to_quat_xyzw(ep.ee_pose[:, :3, :3]).tolist()
    joints = ep.joint_pos.tolist()
    grip, cmd, t_s = ep.gripper.tolist(), ep.grip_cmd.tolist(), ep.time_s.tolist()
    horizon = ep.action_ee.ndim == 4
    act_ee = (ep.action_ee if horizon else ep.action_ee[:, None]).tolist()
    act_g = (ep.action_grip if horizon else ep.action_grip[:, None]).tolist()
    cloud_at = {int(s): i for i, s in enumerate(ep.points_step)}
    if cloud_at:
        packed = np.empty(ep.points.shape[:2], _POINT_DTYPE)
        pts = ep.points.astype(np.float32, copy=False)
        packed["x"], packed["y"], packed["z"] = pts[..., 0], pts[..., 1], pts[..., 2]
        packed["object_id"] = ep.point_ids
    r = ep.replay
    K = r.state_every_k if r is not None else 0
    names = ep.body_names

    def replay_chunk(j: int) -> tuple[str, int, bytes]:
        s = j * K
        n = max(0, min(K, T - s))
        msg = {"timestamp": stamps[min(s, last)], "index": j, "step": s, "num_steps": n,
               "state": _b64(r.states[j], "<f8"), "ctrl": _b64(r.ctrl[s:s + n], "<f8")}
        return "/replay", ns[min(s, last)], _dumps(msg)

    for i in range(T):
        st, t = stamps[i], ns[i]
        yield "/tf", t, _dumps({"transforms": [
            {"timestamp": st, "parent_frame_id": sc.WORLD_FRAME, "child_frame_id": nm,
             "translation": {"x": p[0], "y": p[1], "z": p[2]},
             "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}
            for nm, p, q in zip(names, body_p[i], body_q[i])]})
        p, q = ee_p[i], ee_q[i]
        yield "/ee_pose", t, _dumps({
            "timestamp": st, "frame_id": sc.WORLD_FRAME,
            "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]},
                     "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}},
            "matrix": ee_m[i]})
        yield "/joint_states", t, _dumps({"timestamp": st, "joints": [
            {"name": nm, "position": v} for nm, v in zip(ep.joint_names, joints[i])]})
        yield "/gripper", t, _dumps({"timestamp": st, "step": i, "time_s": t_s[i],
                                     "opening_m": grip[i], "command": cmd[i]})
        yield "/action", t, _dumps({"timestamp": st, "step": i, "ee_targets": act_ee[i],
                                    "grip_targets": act_g[i]})
        if i in cloud_at:
            yield "/points", t, _dumps({
                "timestamp": st, "frame_id": sc.WORLD_FRAME, "pose": _IDENTITY_POSE,
                "point_stride": _POINT_DTYPE.itemsize, "fields": _POINT_FIELDS,
                "data": base64.b64encode(packed[cloud_at[i]].tobytes()).decode("ascii")})
        if r is not None and i % K == 0:
            yield replay_chunk(i // K)
    if r is not None and T % K == 0:
        yield replay_chunk(T // K)  # the state after the last ctrl
    q = ep.meta["vqa"]
    yield "/vqa", ns[last], _dumps({"timestamp": stamps[last], "question": q["question"],
                                    "answer": q["answer"], "verdict": q["verdict"],
                                    "ground_truth": ep.meta["ground_truth"]})


def _encode(ep: Episode) -> tuple[bytes, dict[str, int]]:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=_CHUNK_SIZE, compression=CompressionType.ZSTD)
    w.start(profile=sc.PROFILE, library=_LIBRARY)
    ch_md = _channel_metadata(ep)
    topics = [t for t in sc.TOPICS if t not in sc.OPTIONAL_TOPICS or t in ch_md]
    schema_ids: dict[str, int] = {}
    channel_ids: dict[str, int] = {}
    for topic in topics:
        name = sc.TOPICS[topic]
        if name not in schema_ids:
            schema_ids[name] = w.register_schema(name, SchemaEncoding.JSONSchema,
                                                 sc.schema_bytes(name))
        channel_ids[topic] = w.register_channel(topic, MessageEncoding.JSON, schema_ids[name],
                                                ch_md.get(topic, {}))
    scene = ep.scene_xml.encode() if ep.scene_xml is not None else None
    w.add_metadata(_FORMAT_RECORD, {
        "format": sc.FORMAT_NAME, "version": str(sc.FORMAT_VERSION),
        "num_steps": str(ep.num_steps), "num_point_steps": str(ep.points.shape[0]),
        "scene_xml_sha256": hashlib.sha256(scene).hexdigest() if scene is not None else "",
    })
    w.add_metadata(_META_RECORD, {k: json.dumps(ep.meta[k], sort_keys=True, allow_nan=False)
                                  for k in sorted(ep.meta)})
    if scene is not None:
        w.add_attachment(create_time=0, log_time=int(_time_ns(ep.time_s[:1])[0]),
                         name=_SCENE_ATTACHMENT, media_type="application/xml", data=scene)
    counts = dict.fromkeys(topics, 0)
    seq = dict.fromkeys(topics, 0)
    for topic, t, data in _episode_messages(ep):
        w.add_message(channel_ids[topic], log_time=t, data=data, publish_time=t,
                      sequence=seq[topic])
        seq[topic] += 1
        counts[topic] += 1
    w.finish()
    return buf.getvalue(), counts


def _fsync_dir(directory: str) -> None:
    try:
        fd = os.open(directory or ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def encode_episode(episode: Episode) -> tuple[bytes, WriteResult]:
    """The exact bytes `write_episode` would write, and its WriteResult (path ""), without writing.

    Used to check a re-generated episode against a file already on disk (same sha256 = same bytes).
    """
    if not isinstance(episode, Episode):
        raise TypeError(f"expected an Episode, got {type(episode).__name__}")
    episode.__post_init__()
    data, counts = _encode(episode)
    return data, WriteResult("", counts, len(data), hashlib.sha256(data).hexdigest())


def write_episode(path: str | os.PathLike, episode: Episode | None = None, *,
                  before_rename: Callable[[WriteResult], None] | None = None,
                  encoded: tuple[bytes, WriteResult] | None = None) -> WriteResult:
    """Write `episode` to `path` atomically: encode in memory, write `<path>.tmp-<pid>`, fsync, rename.

    No partial file is ever visible under `path`: if anything fails (or the process dies), `path`
    keeps its previous state (absent, or the old file) and the temporary file is removed (after a
    kill it stays behind under its `.tmp-<pid>` name, which no episode glob `*.mcap` matches).
    The same episode always gives the same bytes.

    Args:
      before_rename: called with the final WriteResult once the temporary file is complete and
        fsynced, before the rename (a run ledger records the episode there); if it raises, nothing
        is renamed and the temporary file is removed.
    Returns:
      WriteResult(path, message_counts {topic: n}, num_bytes, sha256) for the run manifest.
      encoded: `encode_episode(episode)` computed elsewhere (e.g. in an encoder process), written
        as is instead of encoding `episode` here.
    Raises:
      ValueError: the episode fails its checks (re-run here, in case arrays were edited in place).
    """
    path = os.fspath(path)
    if (episode is None) == (encoded is None):
        raise TypeError("write_episode needs exactly one of episode or encoded")
    data, res = encode_episode(episode) if encoded is None else encoded
    res = dataclasses.replace(res, path=path)
    tmp = temp_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if before_rename is not None:
            before_rename(res)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(os.path.dirname(path))
    return res


# --------------------------------------------------------------------------- reading
class _Opened:
    """A checked file: summary, metadata, channels by topic, format record. Nothing decoded yet."""

    def __init__(self, path: str, f, validate_crcs: bool):
        self.path = path
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(_MAGIC))
        if head != _MAGIC:
            raise EpisodeFormatError(path, "not an MCAP file (bad magic at the start)")
        f.seek(max(0, size - len(_MAGIC)))
        if size < 2 * len(_MAGIC) + 8 or f.read(len(_MAGIC)) != _MAGIC:
            raise EpisodeFormatError(path, "truncated: no MCAP magic at the end "
                                           "(incomplete write or cut file)")
        f.seek(0)
        self.reader = make_reader(f, validate_crcs=validate_crcs)
        self.header = self.reader.get_header()
        summary = self.reader.get_summary()
        if summary is None or summary.statistics is None:
            raise EpisodeFormatError(path, "no MCAP summary/statistics section "
                                           "(not written by write_episode, or damaged)")
        self.summary = summary
        self.records = {m.name: m.metadata for m in self.reader.iter_metadata()}
        fmt = self.records.get(_FORMAT_RECORD)
        if fmt is None:
            raise EpisodeFormatError(path, f"missing metadata record {_FORMAT_RECORD!r} "
                                           "(not a radar episode file)")
        if fmt.get("format") != sc.FORMAT_NAME:
            raise EpisodeFormatError(path, f"format is {fmt.get('format')!r}, "
                                           f"expected {sc.FORMAT_NAME!r}")
        try:
            self.version = int(fmt.get("version", ""))
            self.num_steps = int(fmt["num_steps"])
            self.num_point_steps = int(fmt["num_point_steps"])
        except (KeyError, ValueError):
            raise EpisodeFormatError(path, f"metadata {_FORMAT_RECORD!r} is malformed: {fmt}")
        if self.version not in sc.SUPPORTED_FORMAT_VERSIONS:
            raise EpisodeFormatError(path, f"unknown format version {self.version} (this reader "
                                           f"supports {list(sc.SUPPORTED_FORMAT_VERSIONS)})")
        self.scene_sha = fmt.get("scene_xml_sha256", "")

        raw = self.records.get(_META_RECORD)
        if raw is None:
            raise EpisodeFormatError(path, f"missing metadata record {_META_RECORD!r}")
        try:
            meta = {k: json.loads(v) for k, v in raw.items()}
        except ValueError as e:
            raise EpisodeFormatError(path, f"metadata {_META_RECORD!r}: a value is not JSON ({e})")
        try:
            self.meta = validate_meta(meta)
        except ValueError as e:
            raise EpisodeFormatError(path, f"metadata {_META_RECORD!r}: {e}")

        self.channels = {}
        for ch in summary.channels.values():
            if ch.topic in self.channels:
                raise EpisodeFormatError(path, f"topic {ch.topic} appears on two channels")
            self.channels[ch.topic] = ch
        for topic, name in sc.TOPICS.items():
            ch = self.channels.get(topic)
            if ch is None:
                if topic in sc.OPTIONAL_TOPICS:
                    continue
                raise EpisodeFormatError(path, f"missing topic {topic} ({name})")
            schema = summary.schemas.get(ch.schema_id)
            got = schema.name if schema is not None else None
            if got != name:
                raise EpisodeFormatError(path, f"topic {topic} has schema {got!r}, expected {name!r}")
            if schema.encoding != SchemaEncoding.JSONSchema or ch.message_encoding != MessageEncoding.JSON:
                raise EpisodeFormatError(path, f"topic {topic}: encoding {schema.encoding!r}/"
                                               f"{ch.message_encoding!r}, expected jsonschema/json")
            try:
                title = json.loads(schema.data).get("title")
            except (ValueError, AttributeError):
                title = None
            if title != name:
                raise EpisodeFormatError(path, f"topic {topic}: schema data is not the JSON schema "
                                               f"of {name!r} (title {title!r})")
        counts = summary.statistics.channel_message_counts
        self.counts = {topic: int(counts.get(ch.id, 0)) for topic, ch in self.channels.items()}
        self.has_replay = "/replay" in self.channels
        T = self.num_steps
        expect = {"/task": 1, "/vqa": 1, "/tf": T, "/ee_pose": T, "/joint_states": T,
                  "/gripper": T, "/action": T, "/points": self.num_point_steps}
        if self.has_replay:
            self.replay_md = self._replay_metadata()
            expect["/replay"] = T // self.replay_md["state_every_k"] + 1
        for topic, n in expect.items():
            if self.counts.get(topic, 0) != n:
                raise EpisodeFormatError(path, f"inconsistent lengths: topic {topic} has "
                                               f"{self.counts.get(topic, 0)} messages, expected {n} "
                                               f"(num_steps={T})")

    def channel_md(self, topic: str, key: str) -> str:
        try:
            return self.channels[topic].metadata[key]
        except KeyError:
            raise EpisodeFormatError(self.path, f"topic {topic}: channel metadata lacks {key!r}")

    def _replay_metadata(self) -> dict[str, Any]:
        md = {}
        try:
            for k in ("nu", "nstate", "state_every_k", "state_spec", "substeps"):
                md[k] = int(self.channel_md("/replay", k))
            for k in ("mocap_pos", "mocap_quat"):
                md[k] = json.loads(self.channel_md("/replay", k))
        except ValueError as e:
            raise EpisodeFormatError(self.path, f"topic /replay: malformed channel metadata ({e})")
        if md["state_every_k"] < 1:
            raise EpisodeFormatError(self.path, "topic /replay: state_every_k < 1")
        return md

    def info(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "format": sc.FORMAT_NAME,
            "version": self.version,
            "num_steps": self.num_steps,
            "num_point_steps": self.num_point_steps,
            "meta": self.meta,
            "message_counts": dict(self.counts),
            "schemas": {t: self.summary.schemas[ch.schema_id].name
                        for t, ch in self.channels.items()},
            "attachments": [a.name for a in self.summary.attachment_indexes],
            "has_replay": self.has_replay,
            "library": self.header.library,
        }


def _open(path: str):
    try:
        f = open(path, "rb")
    except OSError as e:
        raise EpisodeFormatError(path, f"cannot open ({e.strerror or e})")
    return f


def _guard(path: str, fn, *args):
    """Run fn, turning any low-level decode error into EpisodeFormatError naming the file."""
    try:
        return fn(*args)
    except EpisodeFormatError:
        raise
    except (McapError, struct.error, EOFError, ValueError, KeyError, IndexError, TypeError,
            UnicodeDecodeError, OverflowError, MemoryError, OSError) as e:
        raise EpisodeFormatError(path, f"damaged file ({type(e).__name__}: {e})") from e
    except Exception as e:  # zstd errors and other decoder failures
        raise EpisodeFormatError(path, f"damaged file ({type(e).__name__}: {e})") from e


def inspect_episode(path: str | os.PathLike) -> dict[str, Any]:
    """Metadata, format record and per-topic message counts of an episode file, without decoding
    any message (reads the summary and metadata records only).

    Returns a dict with path, format, version, num_steps, num_point_steps, meta, message_counts,
    schemas {topic: name}, attachments, has_replay, library.
    Raises:
      EpisodeFormatError: the file is not a readable, complete episode of a known version.
    """
    path = os.fspath(path)
    with _open(path) as f:
        return _guard(path, lambda: _Opened(path, f, False).info())


def read_episode(path: str | os.PathLike, *, validate_crcs: bool = True) -> Episode:
    """Read an episode file back into an `Episode` (arrays identical to the ones written).

    Args:
      path: the .mcap file.
      validate_crcs: check every chunk's CRC (and the scene attachment's SHA-256).
    Raises:
      EpisodeFormatError(path, problem): not MCAP, truncated, unknown format version, a topic with
        the wrong schema, a missing topic or required metadata key, inconsistent lengths, a corrupt
        chunk, or a message that does not decode.
    """
    path = os.fspath(path)
    with _open(path) as f:
        return _guard(path, _read, path, f, validate_crcs)


def _read(path: str, f, validate_crcs: bool) -> Episode:
    o = _Opened(path, f, validate_crcs)
    where = ["(chunks)"]  # the topic being decoded, for error messages
    try:
        return _decode(path, o, validate_crcs, where)
    except (KeyError, TypeError, IndexError, AttributeError) as e:
        raise EpisodeFormatError(path, f"topic {where[0]}: a message lacks a field or has a wrong "
                                       f"type ({type(e).__name__}: {e})") from e


def _decode(path: str, o: _Opened, validate_crcs: bool, where: list[str]) -> Episode:
    T, Tp = o.num_steps, o.num_point_steps
    by_id = {ch.id: t for t, ch in o.channels.items()}
    msgs: dict[str, list] = {t: [] for t in o.channels}
    for _schema, channel, message in o.reader.iter_messages(log_time_order=False):
        topic = by_id.get(channel.id)
        if topic is None:
            raise EpisodeFormatError(path, f"message on unknown channel {channel.id}")
        msgs[topic].append((message.log_time, message.data))

    def fail(problem: str):
        raise EpisodeFormatError(path, problem)

    for topic, lst in msgs.items():
        if len(lst) != o.counts[topic]:
            fail(f"topic {topic}: {len(lst)} messages in the chunks, summary says {o.counts[topic]}")

    def decode(topic: str) -> list[dict]:
        where[0] = topic
        out = []
        for _t, d in msgs[topic]:
            m = json.loads(d)
            if not isinstance(m, dict):
                fail(f"topic {topic}: message is not a JSON object")
            out.append(m)
        return out

    step_ns = [t for t, _ in msgs["/gripper"]]

    def check_steps(topic: str) -> None:
        if [t for t, _ in msgs[topic]] != step_ns:
            fail(f"topic {topic}: log times differ from /gripper's (steps out of order or missing)")

    gr = decode("/gripper")
    if [m["step"] for m in gr] != list(range(T)):
        fail("topic /gripper: step indices are not 0..T-1 in order")
    time_s = np.array([m["time_s"] for m in gr], np.float64)
    if not np.array_equal(_time_ns(time_s), np.array(step_ns, np.int64)):
        fail("topic /gripper: time_s disagrees with the log times")
    gripper = np.array([m["opening_m"] for m in gr], np.float64)
    grip_cmd = np.array([m["command"] for m in gr], np.float64)

    body_names = tuple(json.loads(o.channel_md("/tf", "body_names")))
    B = len(body_names)
    check_steps("/tf")
    body_pos = np.empty((T, B, 3))
    body_quat = np.empty((T, B, 4))
    for i, m in enumerate(decode("/tf")):
        tfs = m["transforms"]
        if len(tfs) != B:
            fail(f"inconsistent lengths: /tf step {i} has {len(tfs)} transforms, expected {B}")
        if i == 0 and tuple(t["child_frame_id"] for t in tfs) != body_names:
            fail("topic /tf: child frames differ from the channel's body_names")
        for b, t in enumerate(tfs):
            p, q = t["translation"], t["rotation"]
            body_pos[i, b] = (p["x"], p["y"], p["z"])
            body_quat[i, b] = (q["w"], q["x"], q["y"], q["z"])

    check_steps("/ee_pose")
    ee = [m["matrix"] for m in decode("/ee_pose")]
    ee_pose = np.array(ee, np.float64)
    if ee_pose.shape != (T, 4, 4):
        fail(f"inconsistent lengths: /ee_pose matrices have shape {list(ee_pose.shape)}")

    joint_names = tuple(json.loads(o.channel_md("/joint_states", "joint_names")))
    check_steps("/joint_states")
    js = decode("/joint_states")
    if js and tuple(j["name"] for j in js[0]["joints"]) != joint_names:
        fail("topic /joint_states: joint names differ from the channel's joint_names")
    J = len(joint_names)
    joint_pos = np.empty((T, J))
    for i, m in enumerate(js):
        row = m["joints"]
        if len(row) != J:
            fail(f"inconsistent lengths: /joint_states step {i} has {len(row)} joints, expected {J}")
        joint_pos[i] = [j["position"] for j in row]

    act_shape = tuple(json.loads(o.channel_md("/action", "shape")))
    check_steps("/action")
    acts = decode("/action")
    action_ee = np.array([m["ee_targets"] for m in acts], np.float64)
    action_grip = np.array([m["grip_targets"] for m in acts], np.float64)
    H = act_shape[0] if len(act_shape) == 3 else 1
    if action_ee.shape != (T, H, 4, 4) or action_grip.shape != (T, H):
        fail(f"inconsistent lengths: /action targets {list(action_ee.shape)} / "
             f"{list(action_grip.shape)}, expected [{T}, {H}, 4, 4] / [{T}, {H}]")
    if len(act_shape) == 2:
        action_ee, action_grip = action_ee[:, 0], action_grip[:, 0]

    P = int(o.channel_md("/points", "num_points"))
    pdtype = o.channel_md("/points", "dtype")
    if pdtype not in ("float32", "float16"):
        fail(f"topic /points: unknown dtype {pdtype!r}")
    ns_to_step = {t: i for i, t in enumerate(step_ns)}
    points = np.empty((Tp, P, 3), np.float32)
    point_ids = np.empty((Tp, P), np.int32)
    points_step = np.empty(Tp, np.int64)
    for k, ((t, _), m) in enumerate(zip(msgs["/points"], decode("/points"))):
        if t not in ns_to_step:
            fail(f"topic /points: cloud {k} at {t} ns is not at a step time")
        if m["fields"] != _POINT_FIELDS or m["point_stride"] != _POINT_DTYPE.itemsize:
            fail(f"topic /points: cloud {k} has fields {m['fields']}, expected x, y, z float32 "
                 "+ object_id uint32")
        raw = base64.b64decode(m["data"], validate=True)
        if len(raw) != P * _POINT_DTYPE.itemsize:
            fail(f"inconsistent lengths: /points cloud {k} has {len(raw)} bytes, "
                 f"expected {P} points x {_POINT_DTYPE.itemsize}")
        a = np.frombuffer(raw, _POINT_DTYPE)
        points[k, :, 0], points[k, :, 1], points[k, :, 2] = a["x"], a["y"], a["z"]
        point_ids[k] = a["object_id"]
        points_step[k] = ns_to_step[t]
    if pdtype == "float16":
        narrowed = points.astype(np.float16)
        if not np.array_equal(narrowed.astype(np.float32), points):
            fail("topic /points: dtype says float16 but values are not float16")
        points = narrowed

    replay = None
    if o.has_replay:
        md = o.replay_md
        K, nu, ns_ = md["state_every_k"], md["nu"], md["nstate"]
        chunks = decode("/replay")
        states = np.empty((len(chunks), ns_))
        ctrl_parts = []
        for j, m in enumerate(chunks):
            n = m["num_steps"]
            if m["index"] != j or m["step"] != j * K or n != max(0, min(K, T - j * K)):
                fail(f"topic /replay: chunk {j} has index/step/num_steps "
                     f"{m['index']}/{m['step']}/{n}, expected {j}/{j * K}/{max(0, min(K, T - j * K))}")
            s = np.frombuffer(base64.b64decode(m["state"], validate=True), "<f8")
            c = np.frombuffer(base64.b64decode(m["ctrl"], validate=True), "<f8")
            if s.size != ns_ or c.size != n * nu:
                fail(f"inconsistent lengths: /replay chunk {j} has {s.size} state and {c.size} "
                     f"ctrl values, expected {ns_} and {n} x {nu}")
            states[j] = s
            ctrl_parts.append(c.reshape(n, nu))
        replay = Replay(
            ctrl=np.concatenate(ctrl_parts, 0) if ctrl_parts else np.empty((0, nu)),
            states=states, state_every_k=K, state_spec=md["state_spec"],
            substeps=md["substeps"],
            mocap_pos=np.array(md["mocap_pos"], np.float64).reshape(-1, 3),
            mocap_quat=np.array(md["mocap_quat"], np.float64).reshape(-1, 4))

    scene_xml = None
    if _SCENE_ATTACHMENT in [a.name for a in o.summary.attachment_indexes]:
        att = next(a for a in o.reader.iter_attachments() if a.name == _SCENE_ATTACHMENT)
        if validate_crcs and hashlib.sha256(att.data).hexdigest() != o.scene_sha:
            fail("attachment scene.xml: SHA-256 differs from the format record (corrupt)")
        scene_xml = att.data.decode("utf-8")
    elif o.scene_sha:
        fail("missing attachment scene.xml (the format record lists one)")

    try:
        return Episode(
            meta=o.meta, time_s=time_s, ee_pose=ee_pose, gripper=gripper, grip_cmd=grip_cmd,
            joint_pos=joint_pos, joint_names=joint_names, body_pos=body_pos,
            body_quat=body_quat, body_names=body_names, points=points, point_ids=point_ids,
            points_step=points_step, action_ee=action_ee, action_grip=action_grip,
            replay=replay, scene_xml=scene_xml)
    except ValueError as e:
        raise EpisodeFormatError(path, f"decoded episode is inconsistent: {e}") from e
