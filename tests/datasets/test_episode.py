"""Contract tests for datasets/episode.py: the episode MCAP format (demos and generated episodes)."""

import base64
import glob
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from radar_mjx.datasets import episode as epm
from radar_mjx.datasets import rotations
from radar_mjx.datasets.episode import container as epc
from radar_mjx.datasets.episode import writer as epw
from radar_mjx.datasets import protobuf_schemas as ps
from radar_mjx.datasets import schemas as sc
from radar_mjx.datasets.episode import (
    DEFAULT_ENCODING,
    MCAP_ENCODINGS,
    Episode,
    EpisodeFormatError,
    encode_episode,
    inspect_episode,
    read_episode,
    write_episode,
)

from episode_common import _decoded_messages, _make_episode  # noqa: E402

_RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")
_TOPICS = {"json": sc.TOPICS, "protobuf": ps.TOPICS}


def _assert_same(a: Episode, b: Episode):
    aa, bb = a.arrays(), b.arrays()
    assert aa.keys() == bb.keys()
    for k in aa:
        assert aa[k].dtype == bb[k].dtype, k
        assert aa[k].shape == bb[k].shape, k
        assert aa[k].tobytes() == bb[k].tobytes(), k     # bit-exact (also -0.0 vs 0.0)
    assert a.meta == b.meta
    assert a.joint_names == b.joint_names and a.body_names == b.body_names
    assert a.scene_xml == b.scene_xml
    if a.replay is not None:
        for f in ("state_every_k", "state_spec", "substeps"):
            assert getattr(a.replay, f) == getattr(b.replay, f), f
    else:
        assert b.replay is None


def _rewrite(src, dst, *, schema_name=None, drop_meta_key=None, drop_topic=None,
             drop_message=None, edit_message=None, message_encoding=None):
    """Copy an episode file record by record with the mcap API, applying one defect."""
    with open(src, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        metas = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
        atts = list(r.iter_attachments())
        msgs = list(r.iter_messages(log_time_order=False))
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=sc.PROFILE, library="test")
        sids, cids = {}, {}
        for ch in summary.channels.values():
            if ch.topic == drop_topic:
                continue
            s = summary.schemas[ch.schema_id]
            name = schema_name[1] if schema_name and ch.topic == schema_name[0] else s.name
            sids[ch.id] = w.register_schema(name, s.encoding, s.data)
            enc = message_encoding[1] if message_encoding and ch.topic == message_encoding[0] \
                else ch.message_encoding
            cids[ch.id] = w.register_channel(ch.topic, enc, sids[ch.id], ch.metadata)
        for name, md in metas:
            if name == "episode" and drop_meta_key:
                md.pop(drop_meta_key)
            w.add_metadata(name, md)
        for a in atts:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        seen = {}
        for _s, ch, m in msgs:
            if ch.id not in cids:
                continue
            seen[ch.topic] = seen.get(ch.topic, -1) + 1
            if drop_message == (ch.topic, seen[ch.topic]):
                continue
            data = m.data
            if edit_message and edit_message[:2] == (ch.topic, seen[ch.topic]):
                data = edit_message[2](data)
            w.add_message(cids[ch.id], m.log_time, data, m.publish_time, m.sequence)
        w.finish()
    return dst


@pytest.fixture(scope="module", params=MCAP_ENCODINGS)
def written(request, tmp_path_factory):
    """(episode, WriteResult) of the synthetic episode, once per encoding."""
    ep = _make_episode()
    path = str(tmp_path_factory.mktemp("ep") / "episode_000000.mcap")
    return ep, write_episode(path, ep, encoding=request.param)


def _encoding(res) -> str:
    return inspect_episode(res.path)["encoding"]


# --------------------------------------------------------------------------- round trip
def test_round_trip_gives_identical_arrays(written):
    """write then read returns every array bit-identical (values, dtype, shape), meta and names."""
    ep, res = written
    _assert_same(ep, read_episode(res.path))


@pytest.mark.parametrize("encoding", MCAP_ENCODINGS)
@pytest.mark.parametrize("kw", [
    dict(points_dtype=np.float16, point_every=5, H=8, K=7),      # library demo style, horizon
    dict(T=1, P=4, B=0, J=0, replay=False, scene=False, kind="demo"),  # imported, no physics
    dict(T=30, K=30, point_every=29),                             # K divides T: final state row
    dict(T=13, P=0, K=4),                                         # empty clouds
])
def test_round_trip_variants(tmp_path, kw, encoding):
    """float16 clouds every k-th step, [T,H,4,4] actions, no replay, empty axes: all exact."""
    ep = _make_episode(**kw)
    back = read_episode(write_episode(tmp_path / "e.mcap", ep, encoding=encoding).path)
    _assert_same(ep, back)
    if kw.get("points_dtype") is np.float16:
        assert back.points.dtype == np.float16
        assert np.array_equal(back.points_time_s, ep.time_s[::5])


def test_bytes_identical_for_same_input(tmp_path, written):
    """the same episode written twice (also rebuilt from the same seed) gives the same bytes."""
    ep, res = written
    b = write_episode(tmp_path / "b.mcap", _make_episode(), encoding=_encoding(res))
    assert open(res.path, "rb").read() == open(b.path, "rb").read()
    assert (b.sha256, b.num_bytes) == (res.sha256, res.num_bytes)


def test_message_counts_and_mcap_reader_reads_every_message(written):
    """the mcap reader with CRC validation reads every message; counts match write_episode's."""
    ep, res = written
    T = ep.num_steps
    expect = {"/task": 1, "/tf": T, "/ee_pose": T, "/joint_states": T, "/gripper": T, "/action": T,
              "/points": T, "/replay": T // 10 + 1, "/vqa": 1}
    if _encoding(res) == "protobuf":
        expect["/ee_matrix"] = T
    assert res.message_counts == expect
    counts = {}
    with open(res.path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        for schema, ch, msg in r.iter_messages():
            assert schema.name == _TOPICS[_encoding(res)][ch.topic]
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
        assert {m.name for m in r.iter_metadata()} == {"radar.format", "episode"}
        assert [a.name for a in r.iter_attachments()] == ["scene.xml"]
    assert counts == res.message_counts


def test_foxglove_messages_follow_conventions(written):
    """tf rotations are (x,y,z,w) of body_quat; the PoseInFrame quaternion matches the matrix."""
    ep, res = written
    msgs = {t: m for t, log_time, m in _decoded_messages(res.path) if log_time == 20_000_000}  # step 1
    q = msgs["/tf"]["transforms"][2]["rotation"]
    assert [q["x"], q["y"], q["z"], q["w"]] == ep.body_quat[1, 2, [1, 2, 3, 0]].tolist()
    o = msgs["/ee_pose"]["pose"]["orientation"]
    x, y, z, w = o["x"], o["y"], o["z"], o["w"]
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(R, ep.ee_pose[1, :3, :3], atol=1e-12)
    assert msgs["/points"]["fields"][3] == {"name": "object_id", "offset": 12, "type": 5}


def test_inspect_lists_metadata_and_counts(written):
    """inspect_episode returns meta, format and counts from the summary alone."""
    ep, res = written
    info = inspect_episode(res.path)
    assert info["meta"] == ep.meta
    assert info["message_counts"] == res.message_counts
    assert info["num_steps"] == 250 and info["version"] == sc.FORMAT_VERSION
    assert info["encoding"] in MCAP_ENCODINGS
    assert info["schemas"]["/points"] == "foxglove.PointCloud"
    assert info["attachments"] == ["scene.xml"] and info["has_replay"]


# --------------------------------------------------------------------------- refusals
def _refused(path, *words, fn=read_episode):
    with pytest.raises(EpisodeFormatError) as e:
        fn(path)
    msg = str(e.value)
    assert str(path) in msg and e.value.path == str(path)
    for w in words:
        assert w in msg, msg
    return msg


def test_truncated_file_is_refused(tmp_path, written):
    """a file cut in the middle is refused, by read and inspect, naming truncation."""
    data = open(written[1].path, "rb").read()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: len(data) // 2])
    _refused(p, "truncated")
    _refused(p, "truncated", fn=inspect_episode)


def test_random_bytes_are_refused(tmp_path):
    """random bytes (and an empty file) are refused as not MCAP."""
    p = tmp_path / "noise.mcap"
    p.write_bytes(np.random.default_rng(0).bytes(4096))
    _refused(p, "not an MCAP file")
    e = tmp_path / "empty.mcap"
    e.write_bytes(b"")
    _refused(e, "not an MCAP file")
    _refused(tmp_path / "absent.mcap", "cannot open")


def test_renamed_schema_is_refused(tmp_path, written):
    """a topic whose schema was renamed is refused, naming topic and both schema names."""
    p = _rewrite(written[1].path, tmp_path / "s.mcap",
                 schema_name=("/tf", "foxglove.FrameTransform"))
    _refused(p, "/tf", "'foxglove.FrameTransform'", "'foxglove.FrameTransforms'")
    _refused(p, "/tf", fn=inspect_episode)


def test_missing_required_metadata_key_is_refused(tmp_path, written):
    """a file whose episode metadata lacks a required key is refused, naming the key."""
    p = _rewrite(written[1].path, tmp_path / "m.mcap", drop_meta_key="ground_truth")
    _refused(p, "missing required key", "ground_truth")


def test_missing_topic_is_refused(tmp_path, written):
    p = _rewrite(written[1].path, tmp_path / "t.mcap", drop_topic="/points")
    _refused(p, "missing topic /points")


def test_inconsistent_lengths_are_refused(tmp_path, written):
    """a dropped step message makes the topic's count disagree with num_steps."""
    p = _rewrite(written[1].path, tmp_path / "l.mcap", drop_message=("/joint_states", 17))
    _refused(p, "inconsistent lengths", "/joint_states", "249")


def test_unknown_format_version_is_refused(tmp_path, written, monkeypatch):
    monkeypatch.setattr(sc, "FORMAT_VERSION", 99)
    p = write_episode(tmp_path / "v.mcap", _make_episode(T=5, P=8), encoding=_encoding(written[1])).path
    monkeypatch.undo()
    _refused(p, "unknown format version 99")


def test_corrupt_chunk_is_refused_with_crc_check(tmp_path, written):
    """a flipped byte inside a compressed chunk is caught (CRC or zstd), naming the file."""
    data = bytearray(open(written[1].path, "rb").read())
    data[len(data) // 3] ^= 0xFF
    p = tmp_path / "flip.mcap"
    p.write_bytes(bytes(data))
    _refused(p)


# --------------------------------------------------------------------------- atomic writing
def test_temp_then_rename_leaves_no_tmp(tmp_path):
    res = write_episode(tmp_path / "e.mcap", _make_episode(T=5, P=8))
    assert os.listdir(tmp_path) == ["e.mcap"] and res.path == str(tmp_path / "e.mcap")


def test_crash_while_encoding_exposes_no_file(tmp_path, monkeypatch):
    """the writer raising mid-way (compressing the second chunk) leaves neither the final name nor a tmp."""
    calls = {"n": 0}
    real = epc.zstandard.compress

    def flaky(data):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("simulated crash")
        return real(data)

    monkeypatch.setattr(epc.zstandard, "compress", flaky)
    monkeypatch.setattr(epw, "_CHUNK_SIZE", 4096)     # several chunks
    with pytest.raises(RuntimeError, match="simulated crash"):
        write_episode(tmp_path / "e.mcap", _make_episode(T=50, P=8))
    assert calls["n"] == 2 and os.listdir(tmp_path) == []


def test_crash_while_writing_file_keeps_old_file(tmp_path, monkeypatch):
    """a failure after the temp file is written (at fsync) removes it; an old file stays intact."""
    path = tmp_path / "e.mcap"
    old = write_episode(path, _make_episode(T=5, P=8, seed=1))

    def boom(fd):
        assert os.path.exists(epm.temp_path(path)) and open(path, "rb").read()  # old file there
        raise OSError("disk full")

    monkeypatch.setattr(epw.os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        write_episode(path, _make_episode(T=5, P=8, seed=2))
    monkeypatch.undo()
    assert os.listdir(tmp_path) == ["e.mcap"]
    assert read_episode(path).meta["seed"] == 43 and old.num_bytes == os.path.getsize(path)


# --------------------------------------------------------------------------- construction checks
def test_episode_refuses_bad_fields():
    """construction names the bad field: shape, dtype, meta key, ids outside the vocabulary."""
    base = _make_episode(T=4, P=8)
    fields = {f: getattr(base, f) for f in base.__dataclass_fields__}

    def bad(match, **kw):
        with pytest.raises(ValueError, match=match):
            Episode(**{**fields, **kw})

    bad("ee_pose", ee_pose=np.zeros((4, 3, 4)))
    bad("points must be float32 or float16", points=base.points.astype(np.float64))
    bad("missing required key", meta={k: v for k, v in base.meta.items() if k != "task"})
    bad("kind", meta={**base.meta, "kind": "sideways"})
    bad("not ids of", point_ids=np.full((4, 8), 9))
    bad("relevant_ids", meta={**base.meta, "relevant_ids": [5]})
    bad("non-finite", gripper=np.array([0, np.nan, 0, 0]))
    bad("strictly increasing", time_s=np.array([0, 0.02, 0.02, 0.06]))
    bad("points_step", points_step=np.array([0, 1, 1, 3]))
    bad("replay.ctrl", replay=_make_episode(T=5, P=8).replay)


@pytest.mark.skipif(not os.path.exists(_RERUN), reason=f"rerun CLI not at {_RERUN} (rerun-sdk not installed)")
def test_rerun_mcap_check_and_convert_accept_the_file(written, tmp_path):
    """`rerun mcap check --full` accepts the file (ordering, timelines, payloads) and `rerun mcap
    convert` writes an .rrd that `rerun rrd verify` loads."""
    env = {**os.environ, "RERUN_ANALYTICS": "0", "RERUN": "0"}
    rrd = str(tmp_path / "e.rrd")
    outs = []
    for args in (["mcap", "check", "--full", written[1].path],
                 ["mcap", "convert", written[1].path, "-o", rrd], ["rrd", "verify", rrd]):
        r = subprocess.run([_RERUN, *args], capture_output=True, text=True, timeout=60, env=env)
        assert r.returncode == 0, (args, r.stdout + r.stderr)
        outs.append(r.stdout)
    status = {ln.split()[-2]: ln.split()[0] for ln in outs[0].splitlines() if " /" in ln}   # topic -> status
    assert status and set(status) == set(written[1].message_counts), outs[0]
    assert set(status.values()) == {"ok"}, outs[0]


def test_message_missing_a_field_is_refused(tmp_path):
    """a JSON PoseInFrame without the exact `matrix` (e.g. written by another tool) names the topic."""
    def no_matrix(data):
        msg = json.loads(data)
        msg.pop("matrix")
        return json.dumps(msg).encode()

    src = write_episode(tmp_path / "j.mcap", _make_episode(T=8, P=8), encoding="json").path
    p = _rewrite(src, tmp_path / "f.mcap", edit_message=("/ee_pose", 3, no_matrix))
    _refused(p, "topic /ee_pose", "matrix")


# --------------------------------------------------------------------------- the two encodings
def test_every_topic_carries_the_same_values_in_both_encodings(tmp_path):
    """decoded message by message, JSON and protobuf files hold the same values on every topic
    (/task and /vqa included, which read_episode takes from the metadata); protobuf adds /ee_matrix,
    the exact TCP pose that JSON's /ee_pose carries as `matrix`."""
    ep = _make_episode(T=12, P=16, H=3, K=5)
    ep.meta["vqa"]["verdict"] = None
    got = {}
    for enc in MCAP_ENCODINGS:
        msgs = _decoded_messages(write_episode(tmp_path / f"{enc}.mcap", ep, encoding=enc).path)
        got[enc] = {}
        for topic, t, m in msgs:
            got[enc].setdefault(topic, []).append((t, m))
    j, p = got["json"], got["protobuf"]
    assert set(p) - set(j) == {"/ee_matrix"} and set(j) <= set(p)
    for topic in j:
        assert [t for t, _ in j[topic]] == [t for t, _ in p[topic]], topic
    (_, jt), = j["/task"]
    (_, pt), = p["/task"]
    assert jt["message"] == pt["message"] == ep.meta["text"] and jt["name"] == pt["name"] == "push_block"
    (_, jv), = j["/vqa"]
    (_, pv), = p["/vqa"]
    assert jv["verdict"] is None and "verdict" not in pv       # no verdict: absent in protobuf
    for k in ("question", "answer"):
        assert jv[k] == pv[k] == ep.meta["vqa"][k]
    assert jv["ground_truth"] == pv["ground_truth"] == ep.meta["ground_truth"]
    for (_, a), (_, b) in zip(j["/tf"], p["/tf"]):
        for x, y in zip(a["transforms"], b["transforms"]):
            assert x["translation"] == y["translation"] and x["rotation"] == y["rotation"]
            assert x["child_frame_id"] == y["child_frame_id"]
    for (_, a), (_, b), (_, m) in zip(j["/ee_pose"], p["/ee_pose"], p["/ee_matrix"]):
        assert a["pose"] == b["pose"]
        assert np.array(a["matrix"]).ravel().tolist() == m["matrix"]
    for (_, a), (_, b) in zip(j["/joint_states"], p["/joint_states"]):
        assert [(x["name"], x["position"]) for x in a["joints"]] == \
            [(x["name"], x["position"]) for x in b["joints"]]
    for (_, a), (_, b) in zip(j["/gripper"], p["/gripper"]):
        assert {k: a[k] for k in ("step", "time_s", "opening_m", "command")} == \
            {k: b[k] for k in ("step", "time_s", "opening_m", "command")}
    for (_, a), (_, b) in zip(j["/action"], p["/action"]):
        assert np.array(a["ee_targets"]).ravel().tolist() == b["ee_targets"]
        assert a["grip_targets"] == b["grip_targets"] and a["step"] == b["step"]
    for (_, a), (_, b) in zip(j["/points"], p["/points"]):
        assert a["data"] == b["data"] and a["fields"] == b["fields"]   # base64 both (MessageToDict)
    for (_, a), (_, b) in zip(j["/replay"], p["/replay"]):
        assert np.frombuffer(base64.b64decode(a["state"]), "<f8").tolist() == b["state"]
        assert np.frombuffer(base64.b64decode(a["ctrl"]), "<f8").tolist() == b["ctrl"]


def test_protobuf_schema_records_are_file_descriptor_sets():
    """each protobuf schema record is a FileDescriptorSet holding the message and all its imports,
    so a reader with nothing but the file decodes it; Foxglove's files are the package's own."""
    for name in set(ps.TOPICS.values()):
        fds = descriptor_pb2.FileDescriptorSet.FromString(ps.schema_bytes(name))
        files = [f.name for f in fds.file]
        assert "google/protobuf/timestamp.proto" in files and len(set(files)) == len(files)
        for i, f in enumerate(fds.file):               # dependencies come first
            assert set(f.dependency) <= set(files[:i]), (name, f.name)
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        assert pool.FindMessageTypeByName(name).full_name == name
    assert ps.schema_bytes("foxglove.PointCloud") == ps.schema_bytes("foxglove.PointCloud")


def test_json_encoding_reproduces_the_shipped_demo_files_byte_for_byte():
    """JSON files are what the writer wrote before protobuf existed: re-encoding a shipped library
    demo (written by the earlier JSON-only writer) gives its exact bytes, so resumed older runs verify."""
    demos = sorted(glob.glob(os.path.join(os.path.dirname(epm.__file__), "..", "library", "demos", "*.mcap")))
    assert demos
    for p in demos[:2]:
        data, _ = encode_episode(read_episode(p), "json")
        assert data == open(p, "rb").read(), p


def test_reader_dispatches_on_the_channels_message_encoding(tmp_path):
    """the same episode read from a JSON and a protobuf file gives identical arrays; inspect names
    the encoding and the protobuf file's format record says so."""
    ep = _make_episode(T=20, P=32)
    backs = {enc: read_episode(write_episode(tmp_path / f"{enc}.mcap", ep, encoding=enc).path)
             for enc in MCAP_ENCODINGS}
    _assert_same(backs["json"], backs["protobuf"])
    assert {enc: inspect_episode(tmp_path / f"{enc}.mcap")["encoding"] for enc in MCAP_ENCODINGS} == \
        {"json": "json", "protobuf": "protobuf"}
    assert DEFAULT_ENCODING == "protobuf" == _encoding(write_episode(tmp_path / "d.mcap", ep))


def test_mixed_or_unknown_encodings_are_refused(tmp_path):
    """a file whose channels mix encodings, or use an unknown one, is refused naming the encodings;
    so is an unknown encoding asked of the writer."""
    src = write_episode(tmp_path / "p.mcap", _make_episode(T=6, P=8), encoding="protobuf").path
    _refused(_rewrite(src, tmp_path / "mix.mcap", message_encoding=("/vqa", "json")), "mix", "json", "protobuf")
    with pytest.raises(ValueError, match="unknown MCAP encoding 'cbor'"):
        encode_episode(_make_episode(T=3, P=4), "cbor")


def test_protobuf_message_that_does_not_decode_is_refused(tmp_path):
    """garbage bytes on a protobuf topic, or an /ee_matrix of 15 values, are refused naming the topic."""
    src = write_episode(tmp_path / "p.mcap", _make_episode(T=8, P=8), encoding="protobuf").path
    p = _rewrite(src, tmp_path / "g.mcap", edit_message=("/gripper", 2, lambda d: b"\xff\xff\xff"))
    _refused(p, "topic /gripper", "does not decode as radar.Gripper")

    def short(data):
        m = ps.Matrix4.FromString(data)
        del m.matrix[-1]
        return m.SerializeToString()

    p = _rewrite(src, tmp_path / "s.mcap", edit_message=("/ee_matrix", 4, short))
    _refused(p, "inconsistent lengths", "/ee_matrix")


def test_pose_quaternion_matches_matrix_for_all_branches():
    """the PoseInFrame quaternion reproduces the rotation, incl. 180 degree turns about x, y, z."""
    rng = np.random.default_rng(3)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                  np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                  np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)],
                 -2)
    R = np.concatenate([R, np.diag([1.0, -1, -1])[None], np.diag([-1.0, 1, -1])[None],
                        np.diag([-1.0, -1, 1])[None], np.eye(3)[None]])
    ref = np.concatenate([q[:, [1, 2, 3, 0]], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                              [0, 0, 0, 1]]])
    got = rotations.mat_to_quat_xyzw(R)
    sign = np.sign(np.sum(got * ref, axis=1, keepdims=True))
    np.testing.assert_allclose(got, sign * ref, atol=1e-12)
