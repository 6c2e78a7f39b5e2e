"""`radar-mjx objects import|list|show` as a user runs it: bad meshes get one line naming the file or
flag and exit 2 with nothing written; a good import shows up in `list` and `show`."""

import json
import os

import pytest
import trimesh

from radar_mjx import cli


def _run(capsys, *args):
    rc = cli.main(["objects", *args])
    out, err = capsys.readouterr()
    return rc, out, err


def _errors_only(err: str) -> list[str]:
    """stderr lines of the CLI itself (JAX/MuJoCo import chatter such as warp notices excluded)."""
    return [line for line in err.splitlines() if line.startswith("radar-mjx")]


def _box(path, extents=(0.04, 0.06, 0.05)):
    trimesh.creation.box(extents).export(path)
    return str(path)


def _open_tube(path):
    tube = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24)
    trimesh.Trimesh(tube.vertices, tube.faces[tube.face_normals[:, 2] < 0.99], process=False).export(path)
    return str(path)


def _garbage(path):
    path.write_bytes(os.urandom(300))
    return str(path)


def _empty(path):
    path.write_text("# an OBJ file without a single face\n")
    return str(path)


@pytest.mark.parametrize("file,make,extra,words", [
    ("junk.stl", _garbage, [], "junk.stl: cannot be read as a .stl mesh"),
    ("empty.obj", _empty, [], "empty.obj: holds no triangles"),
    ("tube.obj", _open_tube, ["--unit", "m"], "tube.obj: not watertight: 24 open edges in 1 holes"),
    ("huge.obj", lambda p: _box(p, (3.0, 3.0, 3.0)), ["--unit", "m"], "huge.obj: too large: 300 x 300 x 300 cm"),
    ("odd.obj", lambda p: _box(p, (4000.0, 300.0, 300.0)), [], "odd.obj: largest extent is 4000 file units"),
    ("crate.obj", lambda p: _box(p, (2.0, 2.0, 2.0)), [], "crate.obj: UNIT UNCLEAR: --unit auto would read it in cm "
     "as 2 x 2 x 2 cm, but in m 2 x 2 x 2 m is a plausible object too; say which: --unit cm or --unit m"),
    ("box.obj", _box, ["--tags", "graspable,edible"], "--tags: unknown affordance 'edible'"),
    ("box.obj", _box, ["--density", "500", "--mass-kg", "0.2"], "--density and --mass-kg: give one of them"),
    ("wide.obj", lambda p: _box(p, (0.12, 0.1, 0.05)), ["--unit", "m", "--tags", "graspable"],
     "--tags graspable: wide.obj is 10 cm across its narrow side"),
    ("heavy.obj", lambda p: _box(p, (0.1, 0.1, 0.1)), ["--unit", "m", "--density", "30000"],
     "--density: heavy.obj would weigh 30 kg"),
    ("box.obj", _box, ["--joint", "hinge"], "--joint is for articulated MJCF"),
    ("box.txt", lambda p: (p.write_text("x"), str(p))[1], [], "box.txt: unsupported file type '.txt'"),
], ids=["unreadable", "empty", "open-shell", "absurd-scale", "no-plausible-unit", "unit-unclear", "unknown-tag",
        "density-and-mass", "too-wide-to-grasp", "too-heavy", "joint-on-mesh", "not-a-mesh"])
def test_bad_mesh_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, file, make, extra, words):
    """Each refusal: exit code 2, one line on stderr naming the file or flag, nothing in the catalog."""
    path = make(tmp_path / file)
    cat = tmp_path / "catalog"
    rc, out, err = _run(capsys, "import", path, "--name", "thing", "--out", str(cat), "--effort", "fast", *extra)
    lines = _errors_only(err)
    assert rc == 2, (out, err)
    assert len(lines) == 1 and words in lines[0], lines
    assert not cat.exists() or os.listdir(cat) == []


def test_existing_name_needs_overwrite(tmp_path, capsys):
    """An entry of the same name in --out is refused before any work, then replaced with --overwrite."""
    cat = tmp_path / "catalog"
    (cat / "thing").mkdir(parents=True)
    (cat / "thing" / "object.toml").write_text("name = 'thing'\n")
    box = _box(tmp_path / "box.obj")
    rc, _, err = _run(capsys, "import", box, "--name", "thing", "--out", str(cat), "--effort", "fast")
    assert rc == 2 and "--name: 'thing' already exists in" in _errors_only(err)[0]
    assert sorted(os.listdir(cat / "thing")) == ["object.toml"]
    rc, out, err = _run(capsys, "import", box, "--name", "thing", "--out", str(cat), "--effort", "fast", "--overwrite")
    assert rc == 0, err
    assert "samples.npy" in os.listdir(cat / "thing") and sorted(os.listdir(cat)) == ["thing"]


def test_coacd_failure_is_one_line(tmp_path, capsys, monkeypatch):
    """A decomposition that raises inside CoACD is reported as such, exit 2, nothing written."""
    import coacd

    def broken(*a, **k):
        raise RuntimeError("mesh has no volume")

    monkeypatch.setattr(coacd, "run_coacd", broken)
    cat = tmp_path / "catalog"
    rc, _, err = _run(capsys, "import", _box(tmp_path / "box.obj"), "--name", "thing", "--out", str(cat))
    lines = _errors_only(err)
    assert rc == 2 and len(lines) == 1
    assert "box.obj: convex decomposition (coacd) failed: RuntimeError: mesh has no volume" in lines[0]
    assert not cat.exists() or os.listdir(cat) == []


def test_import_then_list_and_show(tmp_path, capsys, monkeypatch):
    """A good import prints a JSON summary last; list finds it in $RADAR_MJX_OBJECTS; show prints it."""
    cat = tmp_path / "catalog"
    monkeypatch.setenv("RADAR_MJX_OBJECTS", str(cat))
    rc, out, err = _run(capsys, "import", _box(tmp_path / "brick.stl", (40, 60, 50)), "--name", "brick", "--effort",
                        "fast", "--label", "toy brick", "--tags", "graspable,pushable", "--shape", "cuboid",
                        "--unit", "mm")   # 40 x 60 x 50: 4 cm or 40 cm? auto refuses to guess
    assert rc == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["folder"] == str(cat / "brick") and summary["guessed"] == []
    assert summary["tags"] == ["graspable", "pushable"] and summary["report"]["unit"]["unit"] == "mm"
    assert summary["checks"]["rest"]["at_rest"] is True

    rc, out, _ = _run(capsys, "list")
    assert rc == 0 and json.loads(out.strip().splitlines()[-1])["objects"] == ["brick"]
    assert "brick" in out and "cuboid" in out
    rc, out, _ = _run(capsys, "show", "brick")
    last = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and last["label"] == "toy brick" and last["samples_shape"] == [2048, 6]
    assert "foot" in out and "preview.xml" in out
    rc, _, err = _run(capsys, "show", "nosuch")
    assert rc == 2 and "no catalog object 'nosuch'" in _errors_only(err)[0]


def test_articulated_import_and_a_broken_entry_in_list(tmp_path, capsys):
    """The drawer example imports through the CLI (and needs --joint); list reports a broken entry, not crashes."""
    drawer = os.path.join(os.path.dirname(__file__), "..", "examples", "objects", "drawer.xml")
    cat = tmp_path / "catalog"
    rc, _, err = _run(capsys, "import", drawer, "--name", "drawer", "--out", str(cat))
    assert rc == 2 and "--joint: an MJCF object needs" in _errors_only(err)[0] and not cat.exists()
    rc, out, err = _run(capsys, "import", drawer, "--name", "drawer", "--out", str(cat), "--joint", "drawer_slide",
                        "--handle", "drawer_handle_site")
    assert rc == 0, err
    assert json.loads(out.strip().splitlines()[-1])["articulation"]["kind"] == "slide"
    (cat / "broken").mkdir()
    (cat / "broken" / "object.toml").write_text("name = \n")
    rc, out, _ = _run(capsys, "list", "--dir", str(cat))
    summary = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and summary["objects"] == ["drawer"] and summary["errors"] == 1
    assert "broken" in out and "not valid TOML" in out
    rc, out, _ = _run(capsys, "show", "drawer", "--dir", str(cat))
    assert rc == 0 and "slide joint drawer_slide range (0.0, 0.12)" in out
