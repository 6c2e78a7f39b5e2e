"""MCAP -> Episode: `read_episode` (checked, exact arrays back) and `inspect_episode` (metadata, counts).

Both encodings are read: the channels' message encoding ("json" or "protobuf", one per file) picks
the codec (json_codec.py / protobuf_codec.py) that turns message bytes into arrays; the checks
(counts, step order, log times, shapes) are the same for both."""

from __future__ import annotations

import hashlib
import json
import os
import struct
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader

from .. import schemas as sc
from .model import (_FORMAT_RECORD, _MAGIC, _META_RECORD, _POINT_DTYPE, _POINT_FIELDS, _SCENE_ATTACHMENT, CODECS,
                    Episode, EpisodeFormatError, Replay, _time_ns, validate_meta)


# --------------------------------------------------------------------------- reading
def _check_magic(path: str, f) -> None:
    """MCAP magic at both ends (a cut or incomplete file fails here, naming the problem)."""
    size = os.fstat(f.fileno()).st_size
    head = f.read(len(_MAGIC))
    if head != _MAGIC:
        raise EpisodeFormatError(path, "not an MCAP file (bad magic at the start)")
    f.seek(max(0, size - len(_MAGIC)))
    if size < 2 * len(_MAGIC) + 8 or f.read(len(_MAGIC)) != _MAGIC:
        raise EpisodeFormatError(path, "truncated: no MCAP magic at the end "
                                       "(incomplete write or cut file)")
    f.seek(0)


class _Opened:
    """A checked file: summary, metadata, channels by topic, format record. Nothing decoded yet."""

    def __init__(self, path: str, f, validate_crcs: bool):
        self.path = path
        _check_magic(path, f)
        self.reader = make_reader(f, validate_crcs=validate_crcs)
        self.header = self.reader.get_header()
        summary = self.reader.get_summary()
        if summary is None or summary.statistics is None:
            raise EpisodeFormatError(path, "no MCAP summary/statistics section "
                                           "(not written by write_episode, or damaged)")
        self.summary = summary
        self.records = {m.name: m.metadata for m in self.reader.iter_metadata()}
        fmt = self._format_record()
        self.meta = self._episode_meta()
        self._check_channels(fmt)
        self._check_counts()

    def _format_record(self) -> dict[str, str]:
        """The format record, checked: format name and version, step counts, scene hash."""
        path = self.path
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
        return fmt

    def _episode_meta(self) -> dict:
        """The episode metadata record, each value JSON, validated (model.validate_meta)."""
        path = self.path
        raw = self.records.get(_META_RECORD)
        if raw is None:
            raise EpisodeFormatError(path, f"missing metadata record {_META_RECORD!r}")
        try:
            meta = {k: json.loads(v) for k, v in raw.items()}
        except ValueError as e:
            raise EpisodeFormatError(path, f"metadata {_META_RECORD!r}: a value is not JSON ({e})")
        try:
            return validate_meta(meta)
        except ValueError as e:
            raise EpisodeFormatError(path, f"metadata {_META_RECORD!r}: {e}")

    def _check_channels(self, fmt: dict[str, str]) -> None:
        """One channel per topic, the message encoding, and every topic's schema."""
        path, summary = self.path, self.summary
        self.channels = {}
        for ch in summary.channels.values():
            if ch.topic in self.channels:
                raise EpisodeFormatError(path, f"topic {ch.topic} appears on two channels")
            self.channels[ch.topic] = ch
        self.encoding = self._message_encoding(fmt)
        self.codec = CODECS[self.encoding]()
        for topic, name in self.codec.TOPICS.items():
            ch = self.channels.get(topic)
            if ch is None:
                if topic in sc.OPTIONAL_TOPICS:
                    continue
                raise EpisodeFormatError(path, f"missing topic {topic} ({name})")
            schema = summary.schemas.get(ch.schema_id)
            got = schema.name if schema is not None else None
            if got != name:
                raise EpisodeFormatError(path, f"topic {topic} has schema {got!r}, expected {name!r}")
            if schema.encoding != self.codec.SCHEMA_ENCODING:
                raise EpisodeFormatError(path, f"topic {topic}: schema encoding {schema.encoding!r}, "
                                               f"expected {self.codec.SCHEMA_ENCODING!r} for "
                                               f"{self.encoding} messages")
            if not self.codec.schema_matches(name, schema.data):
                what = "JSON schema" if self.encoding == "json" else "FileDescriptorSet"
                raise EpisodeFormatError(path, f"topic {topic}: schema data is not the {what} of {name!r}")

    def _check_counts(self) -> None:
        """Every topic's message count agrees with num_steps (and the replay's state period)."""
        path = self.path
        counts = self.summary.statistics.channel_message_counts
        self.counts = {topic: int(counts.get(ch.id, 0)) for topic, ch in self.channels.items()}
        self.has_replay = "/replay" in self.channels
        T = self.num_steps
        expect = {"/task": 1, "/vqa": 1, "/tf": T, "/ee_pose": T, "/joint_states": T,
                  "/gripper": T, "/action": T, "/points": self.num_point_steps}
        expect[self.codec.EE_TOPIC] = T
        if self.has_replay:
            self.replay_md = self._replay_metadata()
            expect["/replay"] = T // self.replay_md["state_every_k"] + 1
        for topic, n in expect.items():
            if self.counts.get(topic, 0) != n:
                raise EpisodeFormatError(path, f"inconsistent lengths: topic {topic} has "
                                               f"{self.counts.get(topic, 0)} messages, expected {n} "
                                               f"(num_steps={T})")

    def _message_encoding(self, fmt: dict[str, str]) -> str:
        """The file's message encoding: one for every channel, agreeing with the format record
        (whose `encoding` key is absent in JSON files)."""
        found = {ch.message_encoding for ch in self.channels.values()}
        if len(found) != 1:
            raise EpisodeFormatError(self.path, f"channels mix message encodings {sorted(found)} "
                                                "(an episode file has one)")
        enc = found.pop()
        if enc not in CODECS:
            raise EpisodeFormatError(self.path, f"message encoding {enc!r} is not one this reader "
                                                f"knows ({', '.join(CODECS)})")
        declared = fmt.get("encoding", "json")
        if declared != enc:
            raise EpisodeFormatError(self.path, f"metadata {_FORMAT_RECORD!r} says encoding {declared!r}, "
                                                f"the channels are {enc!r}")
        return enc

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
            "encoding": self.encoding,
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

    Returns a dict with path, format, version, encoding, num_steps, num_point_steps, meta, message_counts,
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
    T = o.num_steps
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

    dec = o.codec.Decoder(fail, where)

    def datas(topic: str) -> list[bytes]:
        return [d for _t, d in msgs[topic]]

    step_ns = [t for t, _ in msgs["/gripper"]]

    def check_steps(topic: str) -> None:
        if [t for t, _ in msgs[topic]] != step_ns:
            fail(f"topic {topic}: log times differ from /gripper's (steps out of order or missing)")

    steps, time_s, gripper, grip_cmd = dec.gripper(datas("/gripper"))
    if steps != list(range(T)):
        fail("topic /gripper: step indices are not 0..T-1 in order")
    if not np.array_equal(_time_ns(time_s), np.array(step_ns, np.int64)):
        fail("topic /gripper: time_s disagrees with the log times")

    body_names = tuple(json.loads(o.channel_md("/tf", "body_names")))
    check_steps("/tf")
    first, body_pos, body_quat = dec.tf(datas("/tf"), len(body_names))
    if T and first != body_names:
        fail("topic /tf: child frames differ from the channel's body_names")

    check_steps("/ee_pose")
    check_steps(o.codec.EE_TOPIC)
    ee_pose = dec.ee_pose(datas(o.codec.EE_TOPIC))
    if ee_pose.shape != (T, 4, 4):
        fail(f"inconsistent lengths: {o.codec.EE_TOPIC} matrices have shape {list(ee_pose.shape)}")

    joint_names = tuple(json.loads(o.channel_md("/joint_states", "joint_names")))
    check_steps("/joint_states")
    first, joint_pos = dec.joints(datas("/joint_states"), len(joint_names))
    if T and first != joint_names:
        fail("topic /joint_states: joint names differ from the channel's joint_names")

    act_shape = tuple(json.loads(o.channel_md("/action", "shape")))
    check_steps("/action")
    H = act_shape[0] if len(act_shape) == 3 else 1
    action_ee, action_grip = dec.action(datas("/action"), H)
    if action_ee.shape != (T, H, 4, 4) or action_grip.shape != (T, H):
        fail(f"inconsistent lengths: /action targets {list(action_ee.shape)} / "
             f"{list(action_grip.shape)}, expected [{T}, {H}, 4, 4] / [{T}, {H}]")
    if len(act_shape) == 2:
        action_ee, action_grip = action_ee[:, 0], action_grip[:, 0]

    points, point_ids, points_step = _decode_points(o, msgs["/points"], dec, step_ns, fail)
    replay = _decode_replay(o, dec.replay(datas("/replay")), T, fail) if o.has_replay else None
    scene_xml = _scene_attachment(o, validate_crcs, fail)
    try:
        return Episode(
            meta=o.meta, time_s=time_s, ee_pose=ee_pose, gripper=gripper, grip_cmd=grip_cmd,
            joint_pos=joint_pos, joint_names=joint_names, body_pos=body_pos,
            body_quat=body_quat, body_names=body_names, points=points, point_ids=point_ids,
            points_step=points_step, action_ee=action_ee, action_grip=action_grip,
            replay=replay, scene_xml=scene_xml)
    except ValueError as e:
        raise EpisodeFormatError(path, f"decoded episode is inconsistent: {e}") from e


def _decode_points(o: _Opened, msgs: list, dec, step_ns: list[int], fail):
    """The /points clouds: (points [Tp, P, 3], point_ids [Tp, P] int32, points_step [Tp] int64)."""
    Tp = o.num_point_steps
    P = int(o.channel_md("/points", "num_points"))
    pdtype = o.channel_md("/points", "dtype")
    if pdtype not in ("float32", "float16"):
        fail(f"topic /points: unknown dtype {pdtype!r}")
    ns_to_step = {t: i for i, t in enumerate(step_ns)}
    points = np.empty((Tp, P, 3), np.float32)
    point_ids = np.empty((Tp, P), np.int32)
    points_step = np.empty(Tp, np.int64)
    for k, ((t, _), (fields, stride, raw)) in enumerate(zip(msgs, dec.points([d for _t, d in msgs]))):
        if t not in ns_to_step:
            fail(f"topic /points: cloud {k} at {t} ns is not at a step time")
        if fields != _POINT_FIELDS or stride != _POINT_DTYPE.itemsize:
            fail(f"topic /points: cloud {k} has fields {fields}, expected x, y, z float32 "
                 "+ object_id uint32")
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
    return points, point_ids, points_step


def _decode_replay(o: _Opened, chunks: list, T: int, fail) -> Replay:
    """The /replay chunks (decoded messages) as a Replay, checked against the channel metadata."""
    md = o.replay_md
    K, nu, ns_ = md["state_every_k"], md["nu"], md["nstate"]
    states = np.empty((len(chunks), ns_))
    ctrl_parts = []
    for j, (index, step, n, s, c) in enumerate(chunks):
        if index != j or step != j * K or n != max(0, min(K, T - j * K)):
            fail(f"topic /replay: chunk {j} has index/step/num_steps "
                 f"{index}/{step}/{n}, expected {j}/{j * K}/{max(0, min(K, T - j * K))}")
        if s.size != ns_ or c.size != n * nu:
            fail(f"inconsistent lengths: /replay chunk {j} has {s.size} state and {c.size} "
                 f"ctrl values, expected {ns_} and {n} x {nu}")
        states[j] = s
        ctrl_parts.append(c.reshape(n, nu))
    return Replay(
        ctrl=np.concatenate(ctrl_parts, 0) if ctrl_parts else np.empty((0, nu)),
        states=states, state_every_k=K, state_spec=md["state_spec"],
        substeps=md["substeps"],
        mocap_pos=np.array(md["mocap_pos"], np.float64).reshape(-1, 3),
        mocap_quat=np.array(md["mocap_quat"], np.float64).reshape(-1, 4))


def _scene_attachment(o: _Opened, validate_crcs: bool, fail) -> str | None:
    """The scene.xml attachment (its SHA-256 checked against the format record), or None."""
    if _SCENE_ATTACHMENT in [a.name for a in o.summary.attachment_indexes]:
        att = next(a for a in o.reader.iter_attachments() if a.name == _SCENE_ATTACHMENT)
        if validate_crcs and hashlib.sha256(att.data).hexdigest() != o.scene_sha:
            fail("attachment scene.xml: SHA-256 differs from the format record (corrupt)")
        return att.data.decode("utf-8")
    if o.scene_sha:
        fail("missing attachment scene.xml (the format record lists one)")
    return None
