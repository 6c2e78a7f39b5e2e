"""Protobuf schemas of the radar episode MCAP format (schema encoding `protobuf`, message encoding
`protobuf`): the binary twin of the JSON schemas in `schemas.py`, same topics and schema names.

The Foxglove topics use Foxglove's own compiled schemas from `foxglove-schemas-protobuf`
(foxglove.Log, FrameTransforms, PoseInFrame, JointStates, PointCloud), unmodified. The `radar.*`
messages are this project's own. They are declared below as a `FileDescriptorProto` built in Python
(no protoc step at install time) and are equivalent to this file:

    // radar/episode.proto
    syntax = "proto3";
    package radar;
    import "google/protobuf/timestamp.proto";

    // Gripper state and command of one control step; also carries the exact step time.
    message Gripper {
      google.protobuf.Timestamp timestamp = 1;  // == MCAP log time, since episode start
      uint32 step = 2;                           // control step index
      double time_s = 3;                         // exact step time, s
      double opening_m = 4;                      // finger opening, m
      double command = 5;                        // 0 closed .. 1 open
    }
    // Executor targets issued at one control step.
    message Action {
      google.protobuf.Timestamp timestamp = 1;
      uint32 step = 2;
      repeated double ee_targets = 3;            // H x 4 x 4 target TCP poses T_WE (world), row-major
      repeated double grip_targets = 4;          // H gripper commands, 0 closed .. 1 open
    }
    // The exact 4x4 TCP pose of a step (foxglove.PoseInFrame on /ee_pose carries the same pose as
    // position + quaternion for viewers; a matrix -> quaternion -> matrix round trip is not bit-exact).
    message Matrix4 {
      google.protobuf.Timestamp timestamp = 1;
      string frame_id = 2;                       // frame of reference (world)
      repeated double matrix = 3;                // 16 values, homogeneous T_WE, row-major
    }
    // Success check of the episode: the VQA record next to the ground-truth predicate.
    message Vqa {
      google.protobuf.Timestamp timestamp = 1;   // last step
      string question = 2;
      string answer = 3;
      optional bool verdict = 4;                 // absent: no verdict
      bool ground_truth = 5;                     // held success predicate
    }
    // Replay record, chunk j: MuJoCo state at step j*K (before that step's ctrl) and the ctrl of
    // steps j*K .. j*K+n-1 (see schemas.REPLAY_CHUNK).
    message ReplayChunk {
      google.protobuf.Timestamp timestamp = 1;   // log time of step min(j*K, T-1)
      uint32 index = 2;                          // chunk index j
      uint32 step = 3;                           // step of `state`, j*K
      uint32 num_steps = 4;                      // rows n of `ctrl`
      repeated double state = 5;                 // [nstate], mj_getState with the channel's spec
      repeated double ctrl = 6;                  // [n, nu] row-major
    }

Each schema record holds a serialized `google.protobuf.FileDescriptorSet` with the message's file and
every file it imports (dependencies first), as MCAP's protobuf profile requires. Schema and message
bytes are deterministic for a given (foxglove-schemas-protobuf, protobuf) pair: the descriptors are
the packages' own serialized files and messages are written with `deterministic=True` (protobuf
5.29.6 and 7.37.0 gave the same files; a foxglove-schemas-protobuf release that changes a schema
changes the schema records, and so the sha256 a resume compares).

Topics: those of `schemas.TOPICS` with the same schema names, plus `/ee_matrix` (radar.Matrix4),
the exact TCP matrix that the JSON encoding carries as an extra `matrix` property of
foxglove.PoseInFrame (a protobuf schema cannot grow a field without ceasing to be Foxglove's).
"""

from __future__ import annotations

import functools

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

from . import schemas as sc

_F = descriptor_pb2.FieldDescriptorProto
_TS = ".google.protobuf.Timestamp"
_PROTO_FILE = "radar/episode.proto"


def _field(name: str, number: int, kind: int, *, repeated: bool = False, type_name: str = "",
           optional: bool = False, oneof_index: int | None = None) -> _F:
    f = _F(name=name, number=number, type=kind,
           label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
    if type_name:
        f.type_name = type_name
    if optional:
        f.proto3_optional = True
        f.oneof_index = oneof_index
    return f


def _radar_file() -> descriptor_pb2.FileDescriptorProto:
    """radar/episode.proto as a FileDescriptorProto (the .proto text is in the module docstring)."""
    ts = dict(type_name=_TS)
    D, U32, S, B = _F.TYPE_DOUBLE, _F.TYPE_UINT32, _F.TYPE_STRING, _F.TYPE_BOOL
    M = _F.TYPE_MESSAGE
    fdp = descriptor_pb2.FileDescriptorProto(name=_PROTO_FILE, package="radar", syntax="proto3",
                                             dependency=["google/protobuf/timestamp.proto"])
    fdp.message_type.add(name="Gripper", field=[
        _field("timestamp", 1, M, **ts), _field("step", 2, U32), _field("time_s", 3, D),
        _field("opening_m", 4, D), _field("command", 5, D)])
    fdp.message_type.add(name="Action", field=[
        _field("timestamp", 1, M, **ts), _field("step", 2, U32),
        _field("ee_targets", 3, D, repeated=True), _field("grip_targets", 4, D, repeated=True)])
    fdp.message_type.add(name="Matrix4", field=[
        _field("timestamp", 1, M, **ts), _field("frame_id", 2, S),
        _field("matrix", 3, D, repeated=True)])
    vqa = fdp.message_type.add(name="Vqa", field=[
        _field("timestamp", 1, M, **ts), _field("question", 2, S), _field("answer", 3, S),
        _field("verdict", 4, B, optional=True, oneof_index=0), _field("ground_truth", 5, B)])
    vqa.oneof_decl.add(name="_verdict")   # proto3 `optional`: a synthetic oneof gives presence
    fdp.message_type.add(name="ReplayChunk", field=[
        _field("timestamp", 1, M, **ts), _field("index", 2, U32), _field("step", 3, U32),
        _field("num_steps", 4, U32), _field("state", 5, D, repeated=True),
        _field("ctrl", 6, D, repeated=True)])
    return fdp


_RADAR_FILE = _radar_file()
# A private pool: the radar file never collides with anything registered in the default pool.
_POOL = descriptor_pool.DescriptorPool()
_POOL.AddSerializedFile(timestamp_pb2.DESCRIPTOR.serialized_pb)
_POOL.AddSerializedFile(_RADAR_FILE.SerializeToString(deterministic=True))


def _radar_class(name: str):
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(name))


Gripper = _radar_class("radar.Gripper")
Action = _radar_class("radar.Action")
Matrix4 = _radar_class("radar.Matrix4")
Vqa = _radar_class("radar.Vqa")
ReplayChunk = _radar_class("radar.ReplayChunk")

# Schema name -> message class.
MESSAGES: dict[str, type] = {c.DESCRIPTOR.full_name: c for c in (
    Log, FrameTransforms, PoseInFrame, JointStates, PointCloud,
    Gripper, Action, Matrix4, Vqa, ReplayChunk)}

# Topic -> schema name: the JSON encoding's topics and names, plus /ee_matrix after /ee_pose.
TOPICS: dict[str, str] = {}
for _topic, _name in sc.TOPICS.items():
    TOPICS[_topic] = _name
    if _topic == "/ee_pose":
        TOPICS["/ee_matrix"] = "radar.Matrix4"
OPTIONAL_TOPICS = sc.OPTIONAL_TOPICS


def _files_in_order(fd) -> list:
    """The FileDescriptor `fd` and every file it imports, each once, dependencies first."""
    out, seen = [], set()

    def visit(f):
        if f.name in seen:
            return
        seen.add(f.name)
        for dep in f.dependencies:
            visit(dep)
        out.append(f)

    visit(fd)
    return out


@functools.cache
def schema_bytes(name: str) -> bytes:
    """The schema record data of `name`: a serialized FileDescriptorSet (its file + imports)."""
    fds = descriptor_pb2.FileDescriptorSet()
    for f in _files_in_order(MESSAGES[name].DESCRIPTOR.file):
        fds.file.add().ParseFromString(f.serialized_pb)
    return fds.SerializeToString(deterministic=True)
