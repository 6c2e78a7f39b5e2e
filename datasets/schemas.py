"""JSON schemas of the radar episode MCAP format (schema encoding `jsonschema`, message encoding `json`).

The Foxglove ones follow the field set of Foxglove's well-known schemas (foxglove/foxglove-sdk
`schemas/jsonschema`), written out here with every sub-object inlined: Foxglove does not resolve
`$ref`. Foxglove picks its renderer from the schema *name*, so those names must stay exactly as
Foxglove spells them. The `radar.*` schemas are this project's own.

Extensions to a Foxglove schema are optional properties that a viewer ignores. There is one:
`foxglove.PoseInFrame.matrix`, the exact 4x4 end-effector pose (the quaternion in `pose` is derived
from it for viewers, and a matrix -> quaternion -> matrix round trip is not bit-exact).

Conventions on the wire:
- Times: `timestamp` {sec, nsec} equals the MCAP log time, nanoseconds since episode start.
- Quaternions are (x, y, z, w) in messages (MuJoCo's (w, x, y, z) is reordered on export).
- Numbers are JSON numbers written with Python's shortest round-trip repr: float64 values survive
  exactly. Byte arrays are base64 strings (`contentEncoding: base64`), little-endian.
- Matrices are nested row-major lists ([[r00, r01, r02, r03], ..., [0, 0, 0, 1]]).

`TOPICS` maps every topic to its schema name; `FORMAT_VERSION` versions the whole set. A change to
any schema below that a version-1 reader cannot decode must bump `FORMAT_VERSION`.
"""

from __future__ import annotations

import json
from typing import Any

FORMAT_NAME = "radar.episode"
FORMAT_VERSION = 1
SUPPORTED_FORMAT_VERSIONS = (1,)

# MCAP header profile of an episode file.
PROFILE = "radar.episode"

# foxglove.NumericType (PackedElementField.type).
NUMERIC_UINT8 = 1
NUMERIC_UINT16 = 3
NUMERIC_UINT32 = 5
NUMERIC_INT32 = 6
NUMERIC_FLOAT32 = 7
NUMERIC_FLOAT64 = 8

# foxglove.LogLevel.
LOG_INFO = 2

WORLD_FRAME = "world"


# --------------------------------------------------------------------------- building blocks
def _time(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "required": ["sec", "nsec"],
    }


def _xyz(title: str, description: str) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
        "required": ["x", "y", "z"],
    }


def _quaternion(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
        "required": ["x", "y", "z", "w"],
    }


def _pose(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Pose",
        "description": description,
        "type": "object",
        "properties": {
            "position": _xyz("foxglove.Vector3", "position, m"),
            "orientation": _quaternion("orientation (x, y, z, w)"),
        },
        "required": ["position", "orientation"],
    }


def _matrix4(description: str) -> dict[str, Any]:
    row = {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4}
    return {"type": "array", "description": description, "items": row, "minItems": 4, "maxItems": 4}


def _obj(title: str, description: str, properties: dict[str, Any], required: list[str]) -> dict:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    }


# --------------------------------------------------------------------------- Foxglove schemas
FRAME_TRANSFORMS = _obj(
    "foxglove.FrameTransforms",
    "All tracked bodies of one control step: one transform per body, parent `world`.",
    {
        "transforms": {
            "type": "array",
            "description": "one per tracked body, in the order of the channel's `body_names`",
            "items": _obj(
                "foxglove.FrameTransform",
                "Pose of a child frame in its parent frame",
                {
                    "timestamp": _time("time of the transform"),
                    "parent_frame_id": {"type": "string", "description": "parent frame (world)"},
                    "child_frame_id": {"type": "string", "description": "body name"},
                    "translation": _xyz("foxglove.Vector3", "body position in the parent, m"),
                    "rotation": _quaternion("body orientation in the parent (x, y, z, w)"),
                },
                ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
            ),
        }
    },
    ["transforms"],
)

POSE_IN_FRAME = _obj(
    "foxglove.PoseInFrame",
    "End-effector (TCP) pose in the world frame.",
    {
        "timestamp": _time("time of the pose"),
        "frame_id": {"type": "string", "description": "frame of reference (world)"},
        "pose": _pose("TCP pose; derived from `matrix` for viewers"),
        "matrix": _matrix4("radar extension: the exact 4x4 homogeneous TCP pose T_WE, row-major"),
    },
    ["timestamp", "frame_id", "pose"],
)

JOINT_STATES = _obj(
    "foxglove.JointStates",
    "Joint positions of the robot at one control step.",
    {
        "timestamp": _time("time of the joint states"),
        "joints": {
            "type": "array",
            "description": "one per joint, in the order of the channel's `joint_names`",
            "items": _obj(
                "foxglove.JointState",
                "State of one joint",
                {
                    "name": {"type": "string", "description": "joint name"},
                    "position": {"type": "number", "description": "rad (revolute) or m (prismatic)"},
                    "velocity": {"type": "number", "description": "rad/s or m/s"},
                    "acceleration": {"type": "number", "description": "rad/s^2 or m/s^2"},
                    "effort": {"type": "number", "description": "N m or N"},
                },
                ["name"],
            ),
        },
    },
    ["timestamp", "joints"],
)

POINT_CLOUD = _obj(
    "foxglove.PointCloud",
    "Segmented point cloud, world frame: float32 x, y, z (m) and a uint32 object_id per point "
    "(0 = no object), packed little-endian.",
    {
        "timestamp": _time("time of the cloud"),
        "frame_id": {"type": "string", "description": "frame of reference (world)"},
        "pose": _pose("origin of the cloud in `frame_id` (identity)"),
        "point_stride": {"type": "integer", "minimum": 0, "description": "bytes between points"},
        "fields": {
            "type": "array",
            "description": "fields of each packed point",
            "items": _obj(
                "foxglove.PackedElementField",
                "One field of a packed element",
                {
                    "name": {"type": "string", "description": "field name"},
                    "offset": {"type": "integer", "minimum": 0, "description": "byte offset"},
                    "type": {
                        "title": "foxglove.NumericType",
                        "description": "1 UINT8, 2 INT8, 3 UINT16, 4 INT16, 5 UINT32, 6 INT32, "
                        "7 FLOAT32, 8 FLOAT64",
                        "type": "integer",
                        "minimum": 0,
                        "maximum": 8,
                    },
                },
                ["name", "offset", "type"],
            ),
        },
        "data": {"type": "string", "contentEncoding": "base64", "description": "packed points"},
    },
    ["timestamp", "frame_id", "pose", "point_stride", "fields", "data"],
)

LOG = _obj(
    "foxglove.Log",
    "The episode's instruction text.",
    {
        "timestamp": _time("time of the message"),
        "level": {
            "title": "foxglove.LogLevel",
            "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL",
            "type": "integer",
            "minimum": 0,
            "maximum": 5,
        },
        "message": {"type": "string", "description": "instruction text"},
        "name": {"type": "string", "description": "task id"},
        "file": {"type": "string", "description": "unused (empty)"},
        "line": {"type": "integer", "minimum": 0, "description": "unused (0)"},
    },
    ["timestamp", "level", "message", "name", "file", "line"],
)

# --------------------------------------------------------------------------- radar schemas
GRIPPER = _obj(
    "radar.Gripper",
    "Gripper state and command of one control step; also carries the exact step time.",
    {
        "timestamp": _time("time of the step"),
        "step": {"type": "integer", "minimum": 0, "description": "control step index"},
        "time_s": {"type": "number", "description": "exact step time, s since episode start"},
        "opening_m": {"type": "number", "description": "finger opening (distance), m"},
        "command": {"type": "number", "description": "gripper command, 0 closed .. 1 open"},
    },
    ["timestamp", "step", "time_s", "opening_m", "command"],
)

ACTION = _obj(
    "radar.Action",
    "Executor targets issued at one control step: H end-effector poses and gripper commands.",
    {
        "timestamp": _time("time of the step"),
        "step": {"type": "integer", "minimum": 0, "description": "control step index"},
        "ee_targets": {
            "type": "array",
            "description": "H target TCP poses T_WE (world), 4x4 row-major",
            "items": _matrix4("target TCP pose"),
        },
        "grip_targets": {
            "type": "array",
            "description": "H gripper commands, 0 closed .. 1 open",
            "items": {"type": "number"},
        },
    },
    ["timestamp", "step", "ee_targets", "grip_targets"],
)

VQA = _obj(
    "radar.Vqa",
    "Success check of the episode: the VQA record next to the ground-truth predicate.",
    {
        "timestamp": _time("time of the check (last step)"),
        "question": {"type": "string", "description": "state question asked of the VLM"},
        "answer": {"type": "string", "description": "the VLM's verbose answer"},
        "verdict": {"type": ["boolean", "null"], "description": "decoded verdict (null: none)"},
        "ground_truth": {"type": "boolean", "description": "held success predicate"},
    },
    ["timestamp", "question", "answer", "verdict", "ground_truth"],
)

REPLAY_CHUNK = _obj(
    "radar.ReplayChunk",
    "Replay record, chunk j: MuJoCo state at step j*K (before ctrl of that step) and the ctrl of "
    "steps j*K .. j*K+n-1 (n = K, fewer in the last chunk). Chunk T//K holds the state at step "
    "T//K*K, which is the final state (after the last ctrl) when K divides T.",
    {
        "timestamp": _time("log time of step min(j*K, T-1)"),
        "index": {"type": "integer", "minimum": 0, "description": "chunk index j"},
        "step": {"type": "integer", "minimum": 0, "description": "step of `state`, j*K"},
        "num_steps": {"type": "integer", "minimum": 0, "description": "rows n of `ctrl`"},
        "state": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "float64 [nstate] little-endian, mj_getState with the channel's spec",
        },
        "ctrl": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "float64 [n, nu] little-endian, row-major",
        },
    },
    ["timestamp", "index", "step", "num_steps", "state", "ctrl"],
)

SCHEMAS: dict[str, dict[str, Any]] = {
    s["title"]: s
    for s in (FRAME_TRANSFORMS, POSE_IN_FRAME, JOINT_STATES, POINT_CLOUD, LOG, GRIPPER, ACTION,
              VQA, REPLAY_CHUNK)
}

# Topic -> schema name. Every topic but /replay is required in every episode file.
TOPICS: dict[str, str] = {
    "/task": "foxglove.Log",
    "/tf": "foxglove.FrameTransforms",
    "/ee_pose": "foxglove.PoseInFrame",
    "/joint_states": "foxglove.JointStates",
    "/gripper": "radar.Gripper",
    "/action": "radar.Action",
    "/points": "foxglove.PointCloud",
    "/replay": "radar.ReplayChunk",
    "/vqa": "radar.Vqa",
}
OPTIONAL_TOPICS = frozenset({"/replay"})


def schema_bytes(name: str) -> bytes:
    """The schema record data of `name`: deterministic compact JSON (UTF-8)."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()
