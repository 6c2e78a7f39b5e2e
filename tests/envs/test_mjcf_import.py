"""Articulated MJCF import: the drawer example becomes an entry whose body tree compiles on its own,
sits in the catalog body frame and opens when pulled; malformed objects are refused by name."""

import os

import mujoco
import numpy as np
import pytest

from radar_mjx.envs import catalog, mesh_import, mjcf_import, mjx_checks

DRAWER = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "objects", "drawer.xml")


@pytest.fixture(scope="module")
def drawer(tmp_path_factory):
    cat = tmp_path_factory.mktemp("cat")
    opt = mjcf_import.MjcfOptions(name="drawer", joint="drawer_slide", handle="drawer_handle_site")
    result = mjcf_import.import_mjcf(DRAWER, opt)
    checks = {}
    folder = mesh_import.write_entry(result.entry, str(cat), False, mjcf_import.fill_entry(result),
                                     lambda f: checks.update(mjcf_import.check_entry(result, f)))
    return result, folder, checks


def test_drawer_entry_has_its_articulation(drawer):
    """Role articulated; joint, kind, range, set points (range ends), tolerance and handle from the file."""
    result, folder, checks = drawer
    e = catalog.load(folder)
    assert e == result.entry and e.role == "articulated" and e.shape == "drawer"
    a = e.articulation
    assert (a.joint, a.kind, a.range, a.closed, a.open, a.tolerance, a.handle_site) == (
        "drawer_slide", "slide", (0.0, 0.12), 0.0, 0.12, 0.01, "drawer_handle_site")
    assert sorted(os.listdir(folder)) == ["drawer.xml", "drawer_handle.obj", "object.toml", "preview.xml",
                                          "samples.npy", "visual.obj"]
    assert checks["mjx_put_model"] == "ok" and checks["rest"]["joint_speed"] <= mjx_checks.REST_MAX_JOINT_SPEED


def test_body_tree_compiles_alone_in_the_catalog_frame(drawer):
    """The copied MJCF compiles from the entry folder; its bounding box's bottom-face centre is the origin."""
    _, folder, _ = drawer
    m = mujoco.MjModel.from_xml_path(os.path.join(folder, "drawer.xml"))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    lo, hi = mjcf_import.model_mesh(m, d).bounds
    np.testing.assert_allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0.0, atol=1e-6)
    np.testing.assert_allclose(hi - lo, drawer[0].entry.size_m, atol=1e-6)


def test_drawer_opens_when_pulled(drawer):
    """Pulling the drawer body along -x for 1.5 s (15 N) brings the joint to the open set point."""
    result, folder, _ = drawer
    m = mujoco.MjModel.from_xml_path(os.path.join(folder, "preview.xml"))
    d = mujoco.MjData(m)
    b = m.body("drawer_box").id
    for _ in range(300):
        d.xfrc_applied[b, :3] = (-15.0, 0.0, 0.0)
        mujoco.mj_step(m, d)
    a = result.entry.articulation
    assert d.qpos[m.jnt_qposadr[m.joint(a.joint).id]] >= a.open - a.tolerance


_GOOD_BODY = """
  <worldbody>
    <body name="box">
      <geom type="box" size="0.05 0.05 0.02" pos="0 0 0.02"/>
      <body name="lid" pos="0 -0.05 0.04">
        <joint name="hinge" type="hinge" axis="1 0 0" range="0 1.5"/>
        <geom type="box" size="0.05 0.05 0.005" pos="0 0.05 0.005"/>
        {extra}
        <site name="knob" pos="0 0.08 0.02"/>
      </body>
      {outer}
    </body>
  </worldbody>"""


def _write(tmp_path, extra="", outer="", head="", tail=""):
    path = tmp_path / "obj.xml"
    path.write_text(f'<mujoco>{head}<compiler angle="radian"/>{_GOOD_BODY.format(extra=extra, outer=outer)}{tail}</mujoco>')
    return str(path)


@pytest.mark.parametrize("kw,opt,words", [
    ({}, {"joint": "nope"}, "--joint: no joint 'nope' in"),
    ({"outer": '<body name="b2"><joint name="j2" type="slide"/><geom type="box" size="0.01 0.01 0.01"/></body>'}, {},
     "has 2 joints (hinge, j2)"),
    ({"extra": '<geom name="roller" type="cylinder" size="0.01 0.02"/>'}, {}, "geom 'roller' is a cylinder"),
    ({"outer": '<site name="fixed_site"/>'}, {"handle": "fixed_site"}, "--handle: site 'fixed_site' is not on the part"),
    ({}, {"handle": "nope"}, "--handle: no site 'nope' in"),
    ({"tail": '<actuator><motor joint="hinge"/></actuator>'}, {}, "has an <actuator> section"),
    ({}, {"closed": 2.0}, "--closed: 2 is outside 'hinge''s range [0, 1.5]"),
    ({}, {"tags": ("graspable",)}, "--tags: 'graspable' does not apply"),
])
def test_bad_articulated_objects_are_refused_by_name(tmp_path, kw, opt, words):
    """Each problem is one MeshImportError naming the flag or the file and the element."""
    path = _write(tmp_path, **kw)
    options = mjcf_import.MjcfOptions(**{"name": "thing", "joint": "hinge", "handle": "knob", **opt})
    with pytest.raises(mesh_import.MeshImportError, match=None) as info:
        mjcf_import.import_mjcf(path, options)
    assert words in str(info.value)


def test_free_joint_and_bad_xml_are_refused(tmp_path):
    """A free body (the scene places objects) and a file that is not XML are refused."""
    path = tmp_path / "free.xml"
    path.write_text('<mujoco><worldbody><body name="b"><freejoint/><geom type="box" size="0.05 0.05 0.05"/>'
                    '<site name="s"/></body></worldbody></mujoco>')
    with pytest.raises(mesh_import.MeshImportError, match="has a free joint"):
        mjcf_import.import_mjcf(str(path), mjcf_import.MjcfOptions(name="b", joint="x", handle="s"))
    path.write_text("<mujoco><worldbody>")
    with pytest.raises(mesh_import.MeshImportError, match="free.xml: not valid XML"):
        mjcf_import.import_mjcf(str(path), mjcf_import.MjcfOptions(name="b", joint="x", handle="s"))


def test_hinged_lid_defaults_and_guess(tmp_path):
    """A hinge about a horizontal axis: closed/open are the range ends, tolerance 0.1 rad, shape hinged_lid."""
    result = mjcf_import.import_mjcf(_write(tmp_path), mjcf_import.MjcfOptions(name="thing", joint="hinge", handle="knob"))
    a = result.entry.articulation
    assert (a.kind, a.closed, a.open, a.tolerance) == ("hinge", 0.0, 1.5, 0.1)
    assert result.entry.shape == "hinged_lid" and result.report["shape"]["guessed"]


_CLASSED = """<mujoco model="chest">
  <compiler angle="degree"/>
  <default>
    <joint damping="2"/>
    <default class="wood">
      <geom type="box" friction="0.9 0.005 0.0001" rgba="0.6 0.4 0.3 1"/>
      <default class="trim"><geom size="0.008 0.02 0.006" rgba="0.1 0.1 0.1 1"/></default>
    </default>
  </default>
  <worldbody>
    <body name="chest" childclass="wood">
      <geom name="floor" size="0.06 0.05 0.005" pos="0 0 0.005"/>
      <geom name="wall" size="0.005 0.05 0.03" pos="0.055 0 0.035"/>
      <body name="lid" pos="0.06 0 0.07">
        <joint name="lid_hinge" type="hinge" axis="0 1 0" range="0 80"/>
        <geom name="board" size="0.06 0.05 0.004" pos="-0.06 0 0"/>
        <geom name="grip" class="trim" pos="-0.115 0 0.012" euler="0 0 90"/>
        <geom name="stud" type="sphere" size="0.004" pos="-0.02 0 0.006"/>
        <site name="grip_site" pos="-0.115 0 0.012"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _scene_entry_geoms_match(entry_folder, obj, scene_model):
    """Every geom and the joint of an entry compiled alone equal the scene's copies (prefixed names)."""
    alone = mujoco.MjModel.from_xml_path(os.path.join(entry_folder, catalog.load(entry_folder).articulation.mjcf))
    for g in range(alone.ngeom):
        name = alone.geom(g).name
        s = scene_model.geom(f"{obj}_{name}").id
        assert scene_model.geom_type[s] == alone.geom_type[g], name
        np.testing.assert_allclose(scene_model.geom_size[s], alone.geom_size[g], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(scene_model.geom_friction[s], alone.geom_friction[g], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(np.abs(scene_model.geom_quat[s] @ alone.geom_quat[g]), 1.0, atol=1e-6, err_msg=name)
    for j in range(alone.njnt):
        s = scene_model.joint(f"{obj}_{alone.joint(j).name}").id
        np.testing.assert_allclose(scene_model.jnt_range[s], alone.jnt_range[j], atol=1e-9)
        np.testing.assert_allclose(scene_model.dof_damping[scene_model.jnt_dofadr[s]],
                                   alone.dof_damping[alone.jnt_dofadr[j]], atol=1e-9)


def test_scene_copy_keeps_default_classes_and_degrees(tmp_path):
    """In a scene, an articulated entry's geoms and joint are what the entry compiles to alone: its
    <default> classes (nested, childclass, explicit attributes winning) and a degree compiler are
    resolved, not dropped (the example drawer's boards once became spheres of their first size)."""
    from radar_mjx.envs import scene, scene_file
    src = tmp_path / "chest.xml"
    src.write_text(_CLASSED)
    result = mjcf_import.import_mjcf(str(src), mjcf_import.MjcfOptions(name="chest", joint="lid_hinge",
                                                                       handle="grip_site"))
    folder = mesh_import.write_entry(result.entry, str(tmp_path / "objects"), False, mjcf_import.fill_entry(result),
                                     lambda f: None)
    assert result.entry.articulation.range == pytest.approx((0.0, np.deg2rad(80.0)), abs=1e-6)
    (tmp_path / "s.toml").write_text('[scene]\nid = "chest"\n\n[[object]]\nname = "chest"\ncatalog = "chest"\n'
                                     'x_m = [0.5, 0.5]\ny_m = [0.1, 0.1]\n')
    sc = scene_file.load(tmp_path / "s.toml")
    m, _, _ = scene.build_scene(sc.base.objects)
    _scene_entry_geoms_match(folder, "chest", m)
    assert m.geom_type[m.geom("chest_board").id] == mujoco.mjtGeom.mjGEOM_BOX
    assert m.geom_type[m.geom("chest_stud").id] == mujoco.mjtGeom.mjGEOM_SPHERE
    ex = os.path.join(os.path.dirname(DRAWER), "..", "scenes")
    sc = scene_file.load(os.path.join(ex, "drawer_and_block.toml"))
    m, _, _ = scene.build_scene(sc.base.objects)
    _scene_entry_geoms_match(os.path.join(ex, "objects", "drawer"), "cabinet", m)
