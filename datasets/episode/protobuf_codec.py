"""The protobuf encoding of an episode's messages (schema encoding `protobuf`: serialized
FileDescriptorSets; message encoding `protobuf`; schemas in `datasets/protobuf_schemas.py`):
Episode -> every message of the file (`message_table`) and message bytes -> arrays (`Decoder`).

Doubles travel as protobuf doubles (IEEE-754 little-endian, exact); repeated doubles are packed, so
a [H, 4, 4] target set is 128 bytes + a few of framing. The per-step topics are encoded for all
steps at once in the wire format (wire.py), giving the bytes upb writes with `deterministic=True`
(reference.py builds them message by message; the tests compare): the same episode gives the same
bytes. /task and /vqa, one message each, are upb messages.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np
from google.protobuf.message import DecodeError
from mcap.well_known import MessageEncoding, SchemaEncoding

from .. import protobuf_schemas as ps
from .. import schemas as sc
from . import wire as w
from .container import MessageTable, TopicMessages, merge_topics
from .model import _POINT_DTYPE, _POINT_FIELDS, Episode, StepArrays, _time_ns, step_arrays

NAME = "protobuf"
SCHEMA_ENCODING = SchemaEncoding.Protobuf
MESSAGE_ENCODING = MessageEncoding.Protobuf
TOPICS = ps.TOPICS
EE_TOPIC = "/ee_matrix"    # the topic that carries the exact TCP matrix
schema_bytes = ps.schema_bytes

_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
             "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def schema_matches(name: str, data: bytes) -> bool:
    """Whether a schema record's data is a FileDescriptorSet that defines message `name`."""
    from google.protobuf import descriptor_pb2

    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    except DecodeError:
        return False
    package, _, short = name.rpartition(".")
    return any(f.package == package and any(m.name == short for m in f.message_type)
               for f in fds.file)


def _ser(msg) -> bytes:
    return msg.SerializeToString(deterministic=True)


@dataclasses.dataclass(frozen=True)
class _Steps:
    """What the per-step topics share: log times ns [T] int64, their Timestamp fields (field 1),
    the step indices [T] and the episode's StepArrays."""

    ns: np.ndarray
    stamps: w.Rows
    steps: np.ndarray
    arrays: StepArrays


def _topic(topic: str, rows: w.Rows, slot: np.ndarray, log_time: np.ndarray, rank=None) -> TopicMessages:
    flat, offsets = rows.flat()
    return TopicMessages(topic, slot, _RANK[topic] if rank is None else rank, log_time, flat, offsets)


def _pose_rows(pos: np.ndarray, quat_xyzw: np.ndarray, pos_field: int, rot_field: int) -> w.Rows:
    """Vector3 `pos` [N, 3] and Quaternion `quat_xyzw` [N, 4] submessages (fields x, y, z(, w) = 1..)."""
    return w.cat(w.sub(pos_field, w.doubles(1, pos)), w.sub(rot_field, w.doubles(1, quat_xyzw)))


def _tf(ep: Episode, c: _Steps) -> TopicMessages:
    """foxglove.FrameTransforms: one FrameTransform (field 1) per body, world -> body."""
    T, B = ep.num_steps, len(ep.body_names)
    if not B:
        return _topic("/tf", w.Rows(T), c.steps, c.ns)
    items = w.cat(w.timestamp(1, np.repeat(c.ns, B)), w.string(T * B, 2, sc.WORLD_FRAME),
                  w.strings(3, list(ep.body_names), np.tile(np.arange(B), T)),
                  _pose_rows(c.arrays.body_pos.reshape(-1, 3), c.arrays.body_quat.reshape(-1, 4), 4, 5))
    return _topic("/tf", w.sub(1, items).grouped(B), c.steps, c.ns)


def _ee_pose(ep: Episode, c: _Steps) -> TopicMessages:
    """foxglove.PoseInFrame: the TCP pose as position + quaternion."""
    pose = w.sub(3, _pose_rows(c.arrays.ee_pos, c.arrays.ee_quat, 1, 2))
    return _topic("/ee_pose", w.cat(c.stamps, w.string(len(c.ns), 2, sc.WORLD_FRAME), pose), c.steps, c.ns)


def _ee_matrix(ep: Episode, c: _Steps) -> TopicMessages:
    """radar.Matrix4: the exact TCP pose, 16 packed doubles."""
    rows = w.cat(c.stamps, w.string(len(c.ns), 2, sc.WORLD_FRAME), w.packed_doubles(3, ep.ee_pose.reshape(-1, 16)))
    return _topic("/ee_matrix", rows, c.steps, c.ns)


def _joint_states(ep: Episode, c: _Steps) -> TopicMessages:
    """foxglove.JointStates: a JointState (field 2) of name and position per joint."""
    T, J = ep.num_steps, len(ep.joint_names)
    if not J:
        return _topic("/joint_states", c.stamps, c.steps, c.ns)
    joints = w.cat(w.strings(1, list(ep.joint_names), np.tile(np.arange(J), T)),
                   w.doubles(2, ep.joint_pos.reshape(-1, 1), optional=True))
    return _topic("/joint_states", w.cat(c.stamps, w.sub(2, joints).grouped(J)), c.steps, c.ns)


def _gripper(ep: Episode, c: _Steps) -> TopicMessages:
    """radar.Gripper: step, exact time, opening, command."""
    values = np.stack([ep.time_s, ep.gripper, ep.grip_cmd], axis=1)
    return _topic("/gripper", w.cat(c.stamps, w.uint(2, c.steps), w.doubles(3, values)), c.steps, c.ns)


def _action(ep: Episode, c: _Steps) -> TopicMessages:
    """radar.Action: step, H EE targets (16 H packed doubles), H gripper targets."""
    T = ep.num_steps
    rows = w.cat(c.stamps, w.uint(2, c.steps), w.packed_doubles(3, ep.action_ee.reshape(T, -1)),
                 w.packed_doubles(4, ep.action_grip.reshape(T, -1)))
    return _topic("/action", rows, c.steps, c.ns)


def _points(ep: Episode, c: _Steps) -> TopicMessages:
    """foxglove.PointCloud at points_step: fields 2..5 are the same in every cloud (serialized once by
    upb), then the packed points (bytes field 6, absent when a cloud has no point)."""
    s = ep.points_step
    middle = _ser(ps.PointCloud(frame_id=sc.WORLD_FRAME, pose=_IDENTITY, point_stride=_POINT_DTYPE.itemsize,
                                fields=_POINT_FIELDS))
    cloud = c.arrays.packed.view(np.uint8).reshape(len(s), ep.num_points * _POINT_DTYPE.itemsize)
    data = w.tag(6, w.WIRE_LEN) + w.varint_bytes(cloud.shape[1]) if cloud.shape[1] else b""
    rows = w.cat(w.timestamp(1, c.ns[s]), w.const(len(s), middle + data), w.Rows.of(cloud))
    return _topic("/points", rows, s, c.ns[s])


def _replay(ep: Episode, c: _Steps) -> TopicMessages:
    """radar.ReplayChunk: chunk j (j = 0 .. T//K) holds the state at step j*K and the ctrl of the
    n <= K steps from there; logged at step min(j*K, T-1), in the file after that step's messages
    (the chunk at step T after the last step)."""
    r, T = ep.replay, ep.num_steps
    K, nu = r.state_every_k, r.ctrl.shape[1]
    j = np.arange(T // K + 1)
    s = j * K
    n = np.clip(T - s, 0, K)
    ctrl = np.zeros((len(j) * K, nu))
    ctrl[:T] = r.ctrl
    at = c.ns[np.minimum(s, T - 1)]
    rows = w.cat(w.timestamp(1, at), w.uint(2, j), w.uint(3, s), w.uint(4, n), w.packed_doubles(5, r.states),
                 w.packed_doubles(6, ctrl.reshape(len(j), K * nu), n * nu))
    return _topic("/replay", rows, s, at, rank=np.where(s < T, _RANK["/replay"], 0))


# Per-step topic -> its builder, in the order a step's messages have in the file (their rank in
# container.merge_topics); /points and /replay only where the episode has them.
TOPIC_BUILDERS = {"/tf": _tf, "/ee_pose": _ee_pose, "/ee_matrix": _ee_matrix, "/joint_states": _joint_states,
                  "/gripper": _gripper, "/action": _action, "/points": _points, "/replay": _replay}
_RANK = {t: i for i, t in enumerate(TOPIC_BUILDERS)}


def steps_context(ep: Episode) -> _Steps:
    ns = _time_ns(ep.time_s)
    return _Steps(ns=ns, stamps=w.timestamp(1, ns), steps=np.arange(ep.num_steps), arrays=step_arrays(ep))


def message_table(ep: Episode, channel_of: dict[str, int]) -> MessageTable:
    """Every message of the file in file order (as `reference.protobuf_messages` yields them): /task,
    then per step its topics in TOPIC_BUILDERS order, the closing /replay chunk, /vqa."""
    c = steps_context(ep)
    first, last = int(c.ns[0]), int(c.ns[-1])

    def once(topic: str, slot: int, rank: int, t: int, data: bytes) -> TopicMessages:
        return TopicMessages(topic, np.array([slot]), rank, np.array([t]), data, np.array([0, len(data)]))

    skip = {"/points": c.arrays.packed is None, "/replay": ep.replay is None}
    topics = [build(ep, c) for t, build in TOPIC_BUILDERS.items() if not skip.get(t)]
    return merge_topics(channel_of, [once("/task", -1, 0, first, task_bytes(ep, first)), *topics,
                                     once("/vqa", ep.num_steps, 1, last, vqa_bytes(ep, last))])


def _stamp(ns: int) -> dict[str, int]:
    return dict(zip(("seconds", "nanos"), divmod(ns, 1_000_000_000)))


def task_bytes(ep: Episode, ns: int) -> bytes:
    """/task: the instruction as a foxglove.Log at log time ns."""
    return _ser(ps.Log(timestamp=_stamp(ns), level=sc.LOG_INFO, message=ep.meta["text"], name=ep.meta["task"],
                       file="", line=0))


def vqa_bytes(ep: Episode, ns: int) -> bytes:
    """/vqa: question, answer, verdict (absent when None), ground truth, at log time ns."""
    q = ep.meta["vqa"]
    vqa = ps.Vqa(timestamp=_stamp(ns), question=q["question"], answer=q["answer"],
                 ground_truth=ep.meta["ground_truth"])
    if q["verdict"] is not None:
        vqa.verdict = q["verdict"]
    return _ser(vqa)


# --------------------------------------------------------------------------- decoding
class Decoder:
    """Message bytes of one topic -> Python values / arrays; the same interface as
    json_codec.Decoder (reader.py runs the checks around it)."""

    def __init__(self, fail: Callable[[str], None], where: list[str]):
        self.fail = fail
        self.where = where

    def _load(self, topic: str, datas: list[bytes]) -> list:
        self.where[0] = topic
        cls = ps.MESSAGES[TOPICS[topic]]
        out = []
        for k, d in enumerate(datas):
            try:
                out.append(cls.FromString(d))
            except DecodeError as e:
                self.fail(f"topic {topic}: message {k} does not decode as {TOPICS[topic]} ({e})")
        return out

    def gripper(self, datas):
        gr = self._load("/gripper", datas)
        return ([m.step for m in gr], np.array([m.time_s for m in gr], np.float64),
                np.array([m.opening_m for m in gr], np.float64),
                np.array([m.command for m in gr], np.float64))

    def tf(self, datas, B: int):
        msgs = self._load("/tf", datas)
        T = len(msgs)
        pos, quat = np.empty((T, B, 3)), np.empty((T, B, 4))
        first = ()
        for i, m in enumerate(msgs):
            tfs = m.transforms
            if len(tfs) != B:
                self.fail(f"inconsistent lengths: /tf step {i} has {len(tfs)} transforms, expected {B}")
            if i == 0:
                first = tuple(t.child_frame_id for t in tfs)
            for b, t in enumerate(tfs):
                p, q = t.translation, t.rotation
                pos[i, b] = (p.x, p.y, p.z)
                quat[i, b] = (q.w, q.x, q.y, q.z)
        return first, pos, quat

    def ee_pose(self, datas):
        ms = self._load("/ee_matrix", datas)
        if any(len(m.matrix) != 16 for m in ms):
            self.fail("inconsistent lengths: a /ee_matrix message does not hold 16 values")
        return np.array([list(m.matrix) for m in ms], np.float64).reshape(len(ms), 4, 4)

    def joints(self, datas, J: int):
        js = self._load("/joint_states", datas)
        pos = np.empty((len(js), J))
        first = tuple(j.name for j in js[0].joints) if js else ()
        for i, m in enumerate(js):
            row = m.joints
            if len(row) != J:
                self.fail(f"inconsistent lengths: /joint_states step {i} has {len(row)} joints, expected {J}")
            pos[i] = [j.position for j in row]
        return first, pos

    def action(self, datas, H: int):
        acts = self._load("/action", datas)
        for i, m in enumerate(acts):
            if len(m.ee_targets) != 16 * H or len(m.grip_targets) != H:
                self.fail(f"inconsistent lengths: /action step {i} has {len(m.ee_targets)} target values "
                          f"and {len(m.grip_targets)} gripper targets, expected {16 * H} and {H}")
        T = len(acts)
        ee = np.array([list(m.ee_targets) for m in acts], np.float64).reshape(T, H, 4, 4)
        grip = np.array([list(m.grip_targets) for m in acts], np.float64).reshape(T, H)
        return ee, grip

    def points(self, datas):
        return [([{"name": f.name, "offset": f.offset, "type": f.type} for f in m.fields],
                 m.point_stride, m.data) for m in self._load("/points", datas)]

    def replay(self, datas):
        return [(m.index, m.step, m.num_steps, np.array(m.state, np.float64),
                 np.array(m.ctrl, np.float64)) for m in self._load("/replay", datas)]
