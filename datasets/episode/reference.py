"""The straightforward episode encoder, kept as the specification of the fast one: protobuf
messages built as upb message objects from Python values, and the file written with
`mcap.writer.Writer`, message by message, exactly as writer.py did up to 2026-12-22.

`writer.encode_episode` (wire.py messages, container.py bulk MCAP) must give these very bytes for
every episode and both encodings: tests/datasets/test_episode_fast.py compares them, and
benchmarks/mcap_encoding.py times the two side by side. Nothing in the factory calls this module.
"""

from __future__ import annotations

import io
from typing import Iterator

from mcap.writer import CompressionType, Writer
from mcap.records import Schema

from .. import protobuf_schemas as ps
from .. import schemas as sc
from .model import _CHUNK_SIZE, _POINT_DTYPE, _POINT_FIELDS, Episode, _time_ns, step_columns
from .protobuf_codec import _IDENTITY, _ser, task_bytes, vqa_bytes


def protobuf_messages(ep: Episode) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, data) in file order, one upb message per message: per step all of its
    topics, log times never decrease."""
    T = ep.num_steps
    ns = _time_ns(ep.time_s).tolist()
    stamps = [dict(zip(("seconds", "nanos"), divmod(n, 1_000_000_000))) for n in ns]
    last = T - 1
    yield "/task", ns[0], task_bytes(ep, ns[0])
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
    yield "/vqa", ns[last], vqa_bytes(ep, ns[last])


def encode_reference(ep: Episode, encoding: str, chunk_size: int = _CHUNK_SIZE) -> bytes:
    """The file's bytes, message by message through mcap.writer.Writer (ZSTD chunks)."""
    from . import json_codec
    from .writer import layout

    lay, channel_of = layout(ep, encoding)
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(profile=lay.profile, library=lay.library)
    for rec in lay.registration:
        if isinstance(rec, Schema):
            w.register_schema(rec.name, rec.encoding, rec.data)
        else:
            w.register_channel(rec.topic, rec.message_encoding, rec.schema_id, rec.metadata)
    for name, md in lay.metadata:
        w.add_metadata(name, md)
    if lay.attachment is not None:
        a = lay.attachment
        w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name, media_type=a.media_type,
                         data=a.data)
    seq = dict.fromkeys(channel_of, 0)
    for topic, t, data in (protobuf_messages(ep) if encoding == "protobuf" else json_codec.messages(ep)):
        w.add_message(channel_of[topic], log_time=t, data=data, publish_time=t, sequence=seq[topic])
        seq[topic] += 1
    w.finish()
    return buf.getvalue()
