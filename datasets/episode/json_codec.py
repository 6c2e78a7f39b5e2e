"""The JSON encoding of an episode's messages (schema encoding `jsonschema`, message encoding `json`,
schemas in `datasets/schemas.py`): Episode -> (topic, log time, bytes) and message bytes -> arrays.

Numbers are JSON numbers in shortest round-trip repr (exact for float64); byte arrays are base64.
The bytes are the same as before the protobuf encoding existed, so resumed older runs still verify.
"""

from __future__ import annotations

import base64
import json
from typing import Callable, Iterator

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from .. import schemas as sc
from .container import MessageTable, table_from_messages
from .model import _IDENTITY_POSE, _POINT_DTYPE, _POINT_FIELDS, Episode, _time_ns, step_columns

NAME = "json"
SCHEMA_ENCODING = SchemaEncoding.JSONSchema
MESSAGE_ENCODING = MessageEncoding.JSON
TOPICS = sc.TOPICS
EE_TOPIC = "/ee_pose"      # the topic that carries the exact TCP matrix
schema_bytes = sc.schema_bytes


def schema_matches(name: str, data: bytes) -> bool:
    """Whether a schema record's data is the JSON schema of `name` (its `title`)."""
    try:
        return json.loads(data).get("title") == name
    except (ValueError, AttributeError):
        return False


# --------------------------------------------------------------------------- encoding
def _stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def _dumps(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def message_table(ep: Episode, channel_of: dict[str, int]) -> MessageTable:
    """Every message of the file in file order (`messages`), for container.write_mcap."""
    return table_from_messages(channel_of, messages(ep))


def messages(ep: Episode) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, data) in file order: per step all of its topics, log times never decrease."""
    T = ep.num_steps
    ns = _time_ns(ep.time_s).tolist()
    stamps = [_stamp(n) for n in ns]
    last = T - 1
    yield "/task", ns[0], _dumps({"timestamp": stamps[0], "level": sc.LOG_INFO,
                                  "message": ep.meta["text"], "name": ep.meta["task"],
                                  "file": "", "line": 0})
    # Convert whole arrays to Python lists once (fast), then slice per step.
    c = step_columns(ep)
    body_p, body_q, ee_p, ee_q, joints = c.body_pos, c.body_quat, c.ee_pos, c.ee_quat, c.joints
    grip, cmd, t_s, cloud_at, packed = c.grip, c.cmd, c.time_s, c.cloud_at, c.packed
    ee_m = ep.ee_pose.tolist()
    horizon = ep.action_ee.ndim == 4
    act_ee = (ep.action_ee if horizon else ep.action_ee[:, None]).tolist()
    act_g = (ep.action_grip if horizon else ep.action_grip[:, None]).tolist()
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


# --------------------------------------------------------------------------- decoding
class Decoder:
    """Message bytes of one topic -> Python values / arrays (see reader.py for the checks around it).

    `fail(problem)` raises EpisodeFormatError naming the file; `where[0]` is set to the topic being
    decoded, so a missing field (KeyError) is reported with its topic.
    """

    def __init__(self, fail: Callable[[str], None], where: list[str]):
        self.fail = fail
        self.where = where

    def _load(self, topic: str, datas: list[bytes]) -> list[dict]:
        self.where[0] = topic
        out = []
        for d in datas:
            m = json.loads(d)
            if not isinstance(m, dict):
                self.fail(f"topic {topic}: message is not a JSON object")
            out.append(m)
        return out

    def gripper(self, datas):
        """-> (steps [T] list of int, time_s, opening_m, command: [T] float64)."""
        gr = self._load("/gripper", datas)
        return ([m["step"] for m in gr], np.array([m["time_s"] for m in gr], np.float64),
                np.array([m["opening_m"] for m in gr], np.float64),
                np.array([m["command"] for m in gr], np.float64))

    def tf(self, datas, B: int):
        """-> (child frame names of step 0, body_pos [T, B, 3], body_quat [T, B, 4] (w, x, y, z))."""
        msgs = self._load("/tf", datas)
        T = len(msgs)
        pos, quat = np.empty((T, B, 3)), np.empty((T, B, 4))
        first = ()
        for i, m in enumerate(msgs):
            tfs = m["transforms"]
            if len(tfs) != B:
                self.fail(f"inconsistent lengths: /tf step {i} has {len(tfs)} transforms, expected {B}")
            if i == 0:
                first = tuple(t["child_frame_id"] for t in tfs)
            for b, t in enumerate(tfs):
                p, q = t["translation"], t["rotation"]
                pos[i, b] = (p["x"], p["y"], p["z"])
                quat[i, b] = (q["w"], q["x"], q["y"], q["z"])
        return first, pos, quat

    def ee_pose(self, datas):
        """-> [T, 4, 4] float64, the exact `matrix` of each /ee_pose message."""
        return np.array([m["matrix"] for m in self._load("/ee_pose", datas)], np.float64)

    def joints(self, datas, J: int):
        """-> (joint names of step 0, joint_pos [T, J])."""
        js = self._load("/joint_states", datas)
        pos = np.empty((len(js), J))
        first = tuple(j["name"] for j in js[0]["joints"]) if js else ()
        for i, m in enumerate(js):
            row = m["joints"]
            if len(row) != J:
                self.fail(f"inconsistent lengths: /joint_states step {i} has {len(row)} joints, expected {J}")
            pos[i] = [j["position"] for j in row]
        return first, pos

    def action(self, datas, H: int):
        """-> (ee_targets [T, H, 4, 4], grip_targets [T, H]) as decoded (shapes checked by the caller)."""
        acts = self._load("/action", datas)
        return (np.array([m["ee_targets"] for m in acts], np.float64),
                np.array([m["grip_targets"] for m in acts], np.float64))

    def points(self, datas):
        """-> per cloud (fields as [{name, offset, type}], point_stride, packed bytes)."""
        return [(m["fields"], m["point_stride"], base64.b64decode(m["data"], validate=True))
                for m in self._load("/points", datas)]

    def replay(self, datas):
        """-> per chunk (index, step, num_steps, state [nstate] f8, ctrl [n * nu] f8)."""
        return [(m["index"], m["step"], m["num_steps"],
                 np.frombuffer(base64.b64decode(m["state"], validate=True), "<f8"),
                 np.frombuffer(base64.b64decode(m["ctrl"], validate=True), "<f8"))
                for m in self._load("/replay", datas)]
