"""The protobuf encoding of an episode's messages (schema encoding `protobuf`: serialized
FileDescriptorSets; message encoding `protobuf`; schemas in `datasets/protobuf_schemas.py`):
Episode -> (topic, log time, bytes) and message bytes -> arrays.

Doubles travel as protobuf doubles (IEEE-754 little-endian, exact); repeated doubles are packed, so
a [H, 4, 4] target set is 128 bytes + a few of framing. Messages are serialized with
`deterministic=True`: the same episode gives the same bytes.
"""

from __future__ import annotations

from typing import Callable, Iterator

import numpy as np
from google.protobuf.message import DecodeError
from mcap.well_known import MessageEncoding, SchemaEncoding

from .. import protobuf_schemas as ps
from .. import schemas as sc
from .model import _POINT_DTYPE, _POINT_FIELDS, Episode, _time_ns, step_columns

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


def messages(ep: Episode) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, data) in file order: per step all of its topics, log times never decrease."""
    T = ep.num_steps
    ns = _time_ns(ep.time_s).tolist()
    stamps = [dict(zip(("seconds", "nanos"), divmod(n, 1_000_000_000))) for n in ns]
    last = T - 1
    yield "/task", ns[0], _ser(ps.Log(timestamp=stamps[0], level=sc.LOG_INFO, message=ep.meta["text"],
                                      name=ep.meta["task"], file="", line=0))
    c = step_columns(ep)
    body_p, body_q, ee_p, ee_q, joints = c.body_pos, c.body_quat, c.ee_pos, c.ee_quat, c.joints
    grip, cmd, t_s, cloud_at, packed = c.grip, c.cmd, c.time_s, c.cloud_at, c.packed
    ee_m = ep.ee_pose.reshape(T, 16).tolist()
    act_ee = ep.action_ee.reshape(T, -1).tolist()
    act_g = ep.action_grip.reshape(T, -1).tolist()
    r = ep.replay
    K = r.state_every_k if r is not None else 0
    names, jnames, W = ep.body_names, ep.joint_names, sc.WORLD_FRAME

    def replay_chunk(j: int) -> tuple[str, int, bytes]:
        s = j * K
        n = max(0, min(K, T - s))
        msg = ps.ReplayChunk(timestamp=stamps[min(s, last)], index=j, step=s, num_steps=n,
                             state=r.states[j].tolist(), ctrl=r.ctrl[s:s + n].ravel().tolist())
        return "/replay", ns[min(s, last)], _ser(msg)

    for i in range(T):
        st, t = stamps[i], ns[i]
        yield "/tf", t, _ser(ps.FrameTransforms(transforms=[
            {"timestamp": st, "parent_frame_id": W, "child_frame_id": nm,
             "translation": {"x": p[0], "y": p[1], "z": p[2]},
             "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}
            for nm, p, q in zip(names, body_p[i], body_q[i])]))
        p, q = ee_p[i], ee_q[i]
        yield "/ee_pose", t, _ser(ps.PoseInFrame(timestamp=st, frame_id=W, pose={
            "position": {"x": p[0], "y": p[1], "z": p[2]},
            "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}))
        yield "/ee_matrix", t, _ser(ps.Matrix4(timestamp=st, frame_id=W, matrix=ee_m[i]))
        yield "/joint_states", t, _ser(ps.JointStates(timestamp=st, joints=[
            {"name": nm, "position": v} for nm, v in zip(jnames, joints[i])]))
        yield "/gripper", t, _ser(ps.Gripper(timestamp=st, step=i, time_s=t_s[i],
                                             opening_m=grip[i], command=cmd[i]))
        yield "/action", t, _ser(ps.Action(timestamp=st, step=i, ee_targets=act_ee[i],
                                           grip_targets=act_g[i]))
        if i in cloud_at:
            yield "/points", t, _ser(ps.PointCloud(
                timestamp=st, frame_id=W, pose=_IDENTITY, point_stride=_POINT_DTYPE.itemsize,
                fields=_POINT_FIELDS, data=packed[cloud_at[i]].tobytes()))
        if r is not None and i % K == 0:
            yield replay_chunk(i // K)
    if r is not None and T % K == 0:
        yield replay_chunk(T // K)  # the state after the last ctrl
    q = ep.meta["vqa"]
    vqa = ps.Vqa(timestamp=stamps[last], question=q["question"], answer=q["answer"],
                 ground_truth=ep.meta["ground_truth"])
    if q["verdict"] is not None:
        vqa.verdict = q["verdict"]
    yield "/vqa", ns[last], _ser(vqa)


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
