"""Episode -> MCAP bytes (deterministic, JSON or protobuf messages) and the atomic file write
(temp name, fsync, rename). The messages of each encoding are built in json_codec.py /
protobuf_codec.py (`message_table`); what the file holds besides them (schemas, channels, metadata,
attachment) is laid out here and written with the messages by container.py."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Callable

import numpy as np
from mcap.records import Attachment, Channel, Schema

from .. import schemas as sc
from .container import Layout, write_mcap
from .model import (_CHUNK_SIZE, _FORMAT_RECORD, _LIBRARY, _META_RECORD, _SCENE_ATTACHMENT, _TMP_INFIX, CODECS,
                    DEFAULT_ENCODING, Episode, WriteResult, _time_ns)


# --------------------------------------------------------------------------- writing
def temp_path(path: str | os.PathLike) -> str:
    """The temporary name `write_episode` writes `path` under: `<path>.tmp-<pid>`."""
    return f"{os.fspath(path)}{_TMP_INFIX}{os.getpid()}"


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


def _codec(encoding: str):
    try:
        return CODECS[encoding]()
    except KeyError:
        raise ValueError(f"unknown MCAP encoding {encoding!r}; known: {', '.join(CODECS)}") from None


def layout(ep: Episode, encoding: str) -> tuple[Layout, dict[str, int]]:
    """Everything of the file but its messages, and topic -> channel id (1, 2, ... in codec.TOPICS
    order, the optional /replay only with a replay record)."""
    codec = _codec(encoding)
    ch_md = _channel_metadata(ep)
    topics = [t for t in codec.TOPICS if t not in sc.OPTIONAL_TOPICS or t in ch_md]
    registration: list = []
    schema_ids: dict[str, int] = {}
    channel_of: dict[str, int] = {}
    for topic in topics:
        name = codec.TOPICS[topic]
        if name not in schema_ids:
            schema_ids[name] = len(schema_ids) + 1
            registration.append(Schema(id=schema_ids[name], name=name, encoding=codec.SCHEMA_ENCODING,
                                       data=codec.schema_bytes(name)))
        channel_of[topic] = len(channel_of) + 1
        registration.append(Channel(id=channel_of[topic], topic=topic, message_encoding=codec.MESSAGE_ENCODING,
                                    schema_id=schema_ids[name], metadata=ch_md.get(topic, {})))
    scene = ep.scene_xml.encode() if ep.scene_xml is not None else None
    fmt = {
        "format": sc.FORMAT_NAME, "version": str(sc.FORMAT_VERSION),
        "num_steps": str(ep.num_steps), "num_point_steps": str(ep.points.shape[0]),
        "scene_xml_sha256": hashlib.sha256(scene).hexdigest() if scene is not None else "",
    }
    if encoding != "json":   # JSON files keep the record they always had (byte-identical to older runs)
        fmt["encoding"] = encoding
    meta = {k: json.dumps(ep.meta[k], sort_keys=True, allow_nan=False) for k in sorted(ep.meta)}
    attachment = None
    if scene is not None:
        attachment = Attachment(create_time=0, log_time=int(_time_ns(ep.time_s[:1])[0]), name=_SCENE_ATTACHMENT,
                                media_type="application/xml", data=scene)
    return Layout(profile=sc.PROFILE, library=_LIBRARY, registration=tuple(registration),
                  metadata=((_FORMAT_RECORD, fmt), (_META_RECORD, meta)), attachment=attachment), channel_of


def _encode(ep: Episode, encoding: str) -> tuple[bytes, dict[str, int]]:
    lay, channel_of = layout(ep, encoding)
    table = _codec(encoding).message_table(ep, channel_of)
    per_channel = np.bincount(table.channel, minlength=len(channel_of) + 1)
    return write_mcap(lay, table, _CHUNK_SIZE), {t: int(per_channel[c]) for t, c in channel_of.items()}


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


def encode_episode(episode: Episode, encoding: str = DEFAULT_ENCODING) -> tuple[bytes, WriteResult]:
    """The exact bytes `write_episode` would write, and its WriteResult (path ""), without writing.

    Used to check a re-generated episode against a file already on disk (same sha256 = same bytes).
    encoding: "protobuf" (Foxglove protobuf schemas) or "json" (Foxglove JSON schemas).
    """
    if not isinstance(episode, Episode):
        raise TypeError(f"expected an Episode, got {type(episode).__name__}")
    _codec(encoding)   # an unknown encoding fails before any work
    episode.__post_init__()
    data, counts = _encode(episode, encoding)
    return data, WriteResult("", counts, len(data), hashlib.sha256(data).hexdigest())


def write_episode(path: str | os.PathLike, episode: Episode | None = None, *,
                  before_rename: Callable[[WriteResult], None] | None = None,
                  encoded: tuple[bytes, WriteResult] | None = None,
                  encoding: str = DEFAULT_ENCODING) -> WriteResult:
    """Write `episode` to `path` atomically: encode in memory, write `<path>.tmp-<pid>`, fsync, rename.

    No partial file is ever visible under `path`: if anything fails (or the process dies), `path`
    keeps its previous state (absent, or the old file) and the temporary file is removed (after a
    kill it stays behind under its `.tmp-<pid>` name, which no episode glob `*.mcap` matches).
    The same episode always gives the same bytes.

    Args:
      before_rename: called with the final WriteResult once the temporary file is complete and
        fsynced, before the rename (a run ledger records the episode there); if it raises, nothing
        is renamed and the temporary file is removed.
      encoded: `encode_episode(episode)` computed elsewhere (e.g. in an encoder process), written
        as is instead of encoding `episode` here.
      encoding: message encoding of `episode`, "protobuf" or "json" (ignored with `encoded`).
    Returns:
      WriteResult(path, message_counts {topic: n}, num_bytes, sha256) for the run manifest.
    Raises:
      ValueError: the episode fails its checks (re-run here, in case arrays were edited in place).
    """
    path = os.fspath(path)
    if (episode is None) == (encoded is None):
        raise TypeError("write_episode needs exactly one of episode or encoded")
    data, res = encode_episode(episode, encoding) if encoded is None else encoded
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
