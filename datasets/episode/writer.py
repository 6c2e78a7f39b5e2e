"""Episode -> MCAP bytes (deterministic) and the atomic file write (temp name, fsync, rename)."""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import io
import json
import os
from typing import Callable, Iterator

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from .. import schemas as sc
from ..rotations import mat_to_quat_xyzw
from .model import (_CHUNK_SIZE, _FORMAT_RECORD, _IDENTITY_POSE, _LIBRARY, _META_RECORD, _POINT_DTYPE, _POINT_FIELDS,
                    _SCENE_ATTACHMENT, _TMP_INFIX, Episode, WriteResult, _time_ns)


# --------------------------------------------------------------------------- small numerics
def _stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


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
    ee_q = mat_to_quat_xyzw(ep.ee_pose[:, :3, :3]).tolist()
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
