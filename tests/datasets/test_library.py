"""The shipped affordance library, and refusal of bad demo files without harm to the rest."""

import os

import numpy as np
import pytest

from radar_mjx.datasets.library import Library, LibraryError, demo_waypoints

NEEDED = {("pick_place", "container"), ("pick_place", "initial"), ("pick_place", "tray"), ("push", "target_pad"),
          ("push", "initial"), ("stack", "cube"), ("open_lid", ""), ("close_lid", "")}


def test_shipped_library_covers_every_skill_variant():
    """2-5 demos per skill, for every (skill, destination kind) the LIFO plans need."""
    lib = Library.load()
    assert not lib.errors
    have = {(d.skill, d.dest_kind) for d in lib.list()}
    assert NEEDED <= have
    for skill, ids in lib.ids_by_skill().items():
        assert len(ids) >= 2, skill


def test_filter_by_skill_and_shape():
    lib = Library.load()
    cups = lib.list(skill="pick_place", shape="cylinder")
    assert cups and all(d.obj_kind == "cup" for d in cups)
    best = lib.retrieve("pick_place", "laptop", "tray")[0]
    assert best.obj_kind == "laptop" and best.dest_kind == "tray"


def test_demo_waypoints_shapes():
    lib = Library.load()
    d = lib.list(skill="pick_place", dest_kind="initial")[0]
    wp = demo_waypoints(lib.episode(d.id), L=16, points_per_object=64)
    assert wp.T.shape == (16, 4, 4) and wp.obj_pts.shape == (16, 64, 3) and wp.dest_ok.any()
    assert np.all(np.diff(wp.t) >= 0) and wp.t[0] == 0
    # A demo's duration is its last waypoint's time, whatever the waypoint count.
    for n in (4, 16, 32):
        assert lib.duration_s(d.id) == np.float32(demo_waypoints(lib.episode(d.id), L=n, points_per_object=8).t[-1])


@pytest.fixture()
def small_lib(tmp_path):
    root = tmp_path / "lib"
    src = Library.load()
    ids = [d.id for d in src.list()[:3]]
    lib = Library.load(str(root))
    for i in ids:
        lib.add(src.path(i), i)
    return root, ids


def test_import_refuses_truncated_file_naming_it(small_lib, tmp_path):
    root, ids = small_lib
    lib = Library.load(str(root))
    bad = tmp_path / "cut.mcap"
    data = open(lib.path(ids[0]), "rb").read()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(LibraryError) as e:
        lib.add(str(bad))
    assert "cut.mcap" in str(e.value) and "truncated" in str(e.value)
    assert len(Library.load(str(root))) == 3          # nothing else affected


def test_import_refuses_wrong_schema_and_missing_field(small_lib, tmp_path):
    root, ids = small_lib
    lib = Library.load(str(root))
    data = open(lib.path(ids[0]), "rb").read()
    wrong = tmp_path / "wrong_schema.mcap"
    wrong.write_bytes(data.replace(b"foxglove.FrameTransforms", b"foxglove.FrameTransformZ"))
    with pytest.raises(LibraryError) as e:
        lib.add(str(wrong))
    assert "wrong_schema.mcap" in str(e.value)
    # A generated (non-demo) episode lacks the demo's 'subtask' field.
    from radar_mjx.datasets.episode import read_episode, write_episode
    import dataclasses
    ep = read_episode(lib.path(ids[0]))
    meta = {k: v for k, v in ep.meta.items() if k != "subtask"}
    nosub = tmp_path / "no_subtask.mcap"
    write_episode(str(nosub), dataclasses.replace(ep, meta=meta))
    with pytest.raises(LibraryError) as e:
        lib.add(str(nosub))
    assert "no_subtask.mcap" in str(e.value) and "subtask" in str(e.value)
    assert len(Library.load(str(root))) == 3


def test_load_skips_a_damaged_file_and_keeps_the_rest(small_lib):
    root, ids = small_lib
    path = os.path.join(root, "demos", f"{ids[1]}.mcap")
    with open(path, "r+b") as f:
        f.truncate(1000)
    lib = Library.load(str(root))
    assert len(lib) == 2 and len(lib.errors) == 1 and ids[1] in lib.errors[0]


def test_broken_index_is_refused(tmp_path):
    root = tmp_path / "lib"
    root.mkdir()
    (root / "index.json").write_text("{not json")
    with pytest.raises(LibraryError) as e:
        Library.load(str(root))
    assert "index.json" in str(e.value)


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_import_reads_demos_of_either_mcap_encoding(tmp_path, encoding):
    """a shipped (JSON) demo re-encoded as protobuf or JSON imports, lists with the same facts and
    reads back with the same arrays."""
    from radar_mjx.datasets.episode import inspect_episode, read_episode, write_episode

    src = Library.load()
    d = src.list()[0]
    ep = src.episode(d.id)
    path = write_episode(str(tmp_path / f"{d.id}.mcap"), ep, encoding=encoding).path
    lib = Library.load(str(tmp_path / "lib"))
    info = lib.add(path, d.id)
    assert (info.skill, info.obj_kind, info.dest_kind) == (d.skill, d.obj_kind, d.dest_kind)
    assert inspect_episode(lib.path(d.id))["encoding"] == encoding
    back = lib.episode(d.id)
    for k, a in ep.arrays().items():
        assert a.tobytes() == back.arrays()[k].tobytes(), k
    assert back.meta == ep.meta and read_episode(path).meta == ep.meta
