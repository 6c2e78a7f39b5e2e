"""The fast episode encoder (wire.py messages, container.py bulk MCAP) against the reference one
(reference.py: upb message objects, mcap.writer.Writer message by message): the same bytes for
every episode shape and both encodings, and every protobuf message decodes, with the file's own
FileDescriptorSets, to the values the reference messages hold."""

import glob
import os

import numpy as np
import pytest

from radar_mjx.datasets import protobuf_schemas as ps
from radar_mjx.datasets.episode import MCAP_ENCODINGS, encode_episode, read_episode
from radar_mjx.datasets.episode import container, protobuf_codec, reference, wire
from radar_mjx.datasets.episode import writer as epw
from radar_mjx.datasets.episode.model import _CHUNK_SIZE

from episode_common import _decoded_messages, _make_episode  # noqa: E402

_DEMOS = sorted(glob.glob(os.path.join(os.path.dirname(epw.__file__), "..", "library", "demos", "*.mcap")))

# Shapes and values that change the wire bytes: empty axes, a horizon, partial and full last replay
# chunks, no replay / scene / clouds, float16 clouds, one step, long times (seconds > 0).
_SHAPES = [
    dict(),
    dict(T=1, P=4, B=1, J=1, K=1),
    dict(T=40, P=16, B=0, J=0, K=8),                 # no bodies, no joints; T % K == 0
    dict(T=37, P=16, H=8, K=5, point_every=6, points_dtype=np.float16),
    dict(T=30, P=0, B=2, J=3, replay=False, scene=False),
    dict(T=25, P=8, K=40),                           # one replay chunk, K > T
    dict(T=12, P=8, point_every=100, K=3, seed=5),   # one cloud
]


def _special_values(ep):
    """Values whose encoding differs: exact zeros (absent), -0.0 (present), a long step time."""
    ep.body_pos[:1] = 0.0
    ep.body_pos[1:2, :, 1] = -0.0
    ep.body_quat[2:3] = [1.0, 0.0, -0.0, 0.0]
    ep.joint_pos[:2] = 0.0
    ep.joint_pos[2:3] = -0.0
    ep.gripper[:3] = 0.0
    ep.grip_cmd[1:2] = -0.0
    ep.ee_pose[:1, :3, 3] = 0.0
    ep.time_s += 2.5 if ep.num_steps > 1 else 1e6       # seconds > 0, nanos 0 or not
    if ep.replay is not None:
        ep.replay.states[:1, :5] = 0.0
        ep.replay.ctrl[:1] = -0.0
    return ep


@pytest.mark.parametrize("encoding", MCAP_ENCODINGS)
@pytest.mark.parametrize("kw", _SHAPES, ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()) or "default")
def test_fast_encoder_writes_the_reference_bytes(kw, encoding):
    """encode_episode gives the bytes of the message-by-message reference, with special values too."""
    for ep in (_make_episode(**kw), _special_values(_make_episode(**kw))):
        ep.__post_init__()
        assert encode_episode(ep, encoding)[0] == reference.encode_reference(ep, encoding)


@pytest.mark.parametrize("verdict", [None, False])
def test_no_clouds_and_other_verdicts(verdict):
    """an episode without any cloud (no /points message) and a verdict of None or False."""
    ep = _make_episode(T=20, P=8, K=4)
    ep.points, ep.point_ids, ep.points_step = ep.points[:0], ep.point_ids[:0], ep.points_step[:0]
    ep.meta["vqa"]["verdict"] = verdict
    ep.meta["ground_truth"] = False
    ep.__post_init__()
    for encoding in MCAP_ENCODINGS:
        data, res = encode_episode(ep, encoding)
        assert data == reference.encode_reference(ep, encoding) and res.message_counts["/points"] == 0


@pytest.mark.parametrize("chunk_size", [0, 200, 5000, 60_000])
def test_chunking_matches_mcap_writer(chunk_size):
    """chunks close where mcap's Writer closes them (after the message that passes chunk_size; the
    first chunk also holds the schema and channel records), with their indexes and statistics."""
    ep = _make_episode(T=60, P=32, B=3, H=2, K=7)
    for encoding in MCAP_ENCODINGS:
        lay, channel_of = epw.layout(ep, encoding)
        table = epw._codec(encoding).message_table(ep, channel_of)
        got = container.write_mcap(lay, table, chunk_size)
        assert got == reference.encode_reference(ep, encoding, chunk_size=chunk_size), (encoding, chunk_size)


def test_every_message_equals_the_reference_message():
    """per message, in file order: topic, log time, sequence and bytes equal the upb messages'."""
    ep = _special_values(_make_episode(T=45, P=8, B=5, J=4, H=3, K=6, point_every=4))
    channel_of = epw.layout(ep, "protobuf")[1]
    table = protobuf_codec.message_table(ep, channel_of)
    ref = list(reference.protobuf_messages(ep))
    topic_of = {c: t for t, c in channel_of.items()}
    assert len(table.payloads) == len(ref)
    seq: dict[str, int] = {}
    for i, (topic, t, data) in enumerate(ref):
        got = (topic_of[int(table.channel[i])], int(table.log_time[i]), int(table.sequence[i]), bytes(table.payloads[i]))
        assert got == (topic, t, seq.get(topic, 0), data), (i, topic)
        seq[topic] = seq.get(topic, 0) + 1


def test_protobuf_messages_decode_to_the_reference_values(tmp_path):
    """every message of a fast-written file, decoded with classes built from the file's own
    FileDescriptorSets, equals the reference message decoded the same way; arrays read back exact."""
    ep = _special_values(_make_episode(T=30, P=16, B=4, J=9, H=2, K=8, point_every=3))
    fast, ref = tmp_path / "fast.mcap", tmp_path / "ref.mcap"
    fast.write_bytes(encode_episode(ep, "protobuf")[0])
    ref.write_bytes(reference.encode_reference(ep, "protobuf"))
    got, want = _decoded_messages(fast), _decoded_messages(ref)
    assert len(got) == len(want) == sum(encode_episode(ep)[1].message_counts.values())
    for g, w in zip(got, want):
        assert g == w
    back = read_episode(fast)
    for k, a in ep.arrays().items():
        assert back.arrays()[k].tobytes() == a.tobytes(), k


def test_shipped_demos_reencode_to_the_reference_bytes():
    """real episodes (the shipped library demos), both encodings: fast bytes == reference bytes."""
    assert _DEMOS
    for p in _DEMOS[:3]:
        ep = read_episode(p)
        for encoding in MCAP_ENCODINGS:
            assert encode_episode(ep, encoding)[0] == reference.encode_reference(ep, encoding), (p, encoding)


def test_varints_match_the_scalar_encoder():
    """wire.varints (vectorised) gives varint_bytes of each value, absent where not present."""
    v = np.array([0, 1, 127, 128, 300, 16383, 16384, 2**32 - 1, 2**35 + 7, 2**63 - 1], np.uint64)
    rows = wire.varints(v)
    flat, off = rows.flat()
    flat = bytes(flat)
    assert [flat[a:b] for a, b in zip(off[:-1], off[1:])] == [wire.varint_bytes(int(x)) for x in v]
    absent = wire.uint(3, v)
    flat, off = absent.flat()
    flat = bytes(flat)
    want = [b"" if x == 0 else wire.tag(3, wire.WIRE_VARINT) + wire.varint_bytes(int(x)) for x in v]
    assert [flat[a:b] for a, b in zip(off[:-1], off[1:])] == want


def test_long_strings_and_submessages_take_two_byte_lengths():
    """names and transforms longer than 127 bytes: the length prefixes are 2-byte varints, as upb writes."""
    ep = _make_episode(T=6, P=4, B=3, J=2)
    ep.body_names = ("b" * 200, "short", "c" * 130)
    ep.joint_names = ("j" * 300, "k")
    ep.__post_init__()
    assert encode_episode(ep)[0] == reference.encode_reference(ep, "protobuf")
    msg = ps.FrameTransforms.FromString(bytes(protobuf_codec.message_table(ep, epw.layout(ep, "protobuf")[1])
                                              .payloads[1]))
    assert [t.child_frame_id for t in msg.transforms] == list(ep.body_names)


def test_default_chunk_size_is_unchanged():
    """the chunk size is part of the bytes (resumed runs compare sha256): 4 MiB, as before."""
    assert _CHUNK_SIZE == 4 << 20
