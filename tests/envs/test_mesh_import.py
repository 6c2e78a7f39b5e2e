"""Mesh import pipeline: a good mesh becomes an entry that loads, weighs what its density says, has
its samples on the surface, convex parts within MJX's limit and a foot; repairs and refusals."""

import os

import numpy as np
import pytest
import trimesh

from radar_mjx.envs import catalog, mesh_analysis as ma, mesh_decompose as md, mesh_import as mi, mesh_repair as mr
from radar_mjx.envs import mjx_checks, shape_descriptor

BOX_CM = (4.0, 6.0, 5.0)           # file units (cm, the only plausible unit): after yaw alignment 6 x 4 x 5 cm


def _import(path, catalog_dir, **kw):
    opt = mi.ImportOptions(**{"name": "thing", "effort": "fast", **kw})
    result = mi.import_mesh(str(path), opt)
    checks = {}
    folder = mi.write_entry(result.entry, str(catalog_dir), False, mi.fill_mesh_entry(result),
                            lambda f: checks.update(mjx_checks.check_mesh_entry(result.entry, f)))
    return result, folder, checks


def _cup(sections=12) -> trimesh.Trimesh:
    """Hollow cup: outer radius 3 cm, 7 cm tall, 4 mm wall, 5 mm floor."""
    m = trimesh.creation.revolve(np.array([[0, 0], [0.03, 0], [0.03, 0.07], [0.026, 0.07], [0.026, 0.005], [0, 0.005]]),
                                 sections=sections)
    m.merge_vertices()
    return m


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    d = tmp_path_factory.mktemp("box")
    trimesh.creation.box(BOX_CM).export(d / "box.stl")
    result, folder, checks = _import(d / "box.stl", d / "catalog", name="box", density=1000.0)
    return result, folder, checks


def test_entry_loads_back_with_catalog_load(box):
    """The folder written is a valid catalog entry equal to the one computed, with every file it names."""
    result, folder, _ = box
    assert catalog.load(folder) == result.entry
    assert os.path.basename(folder) == "box" and not [n for n in os.listdir(os.path.dirname(folder)) if n.startswith(".")]
    assert len(result.entry.descriptor) == shape_descriptor.DIM


def test_units_are_guessed_and_the_narrow_side_turned_onto_y(box):
    """4 x 6 x 5 file units read as cm (as mm or m no plausible object), and the summary says so; the 4 cm
    side ends on y; the foot lifts the mesh 0.5 mm."""
    result, _, _ = box
    unit = result.report["unit"]
    assert {k: unit[k] for k in ("unit", "guessed", "also_plausible")} == {"unit": "cm", "guessed": True,
                                                                       "also_plausible": []}
    assert unit["factor_to_m"] == pytest.approx(0.01) and unit["note"].startswith("guessed cm: the only unit")
    np.testing.assert_allclose(result.entry.size_m, (0.06, 0.04, 0.05 + mi.FOOT_GAP_M), atol=1e-6)
    assert result.entry.grasp_width_m == pytest.approx(0.04, abs=1e-6)


def test_mass_follows_density_within_one_percent(box):
    """1000 kg/m^3 x 4 x 6 x 5 cm = 0.12 kg; the COM is the box centre; inertia is m(a^2+b^2)/12."""
    e = box[0].entry
    assert e.mass_kg == pytest.approx(0.12, rel=0.01)
    np.testing.assert_allclose(e.com_m, (0, 0, 0.025 + mi.FOOT_GAP_M), atol=1e-6)
    a, b, c = 0.06, 0.04, 0.05
    np.testing.assert_allclose(e.inertia_kgm2, [0.12 * (b * b + c * c) / 12, 0.12 * (a * a + c * c) / 12,
                                                0.12 * (a * a + b * b) / 12], rtol=0.01)


def test_samples_lie_on_the_surface_with_outward_normals(box):
    """Every sample is on one of the six faces (to 1 um) and its normal is that face's outward normal."""
    _, folder, _ = box
    s = np.load(os.path.join(folder, "samples.npy"))
    assert s.shape == (2048, 6) and s.dtype == np.float32
    lo, hi = np.array([-0.03, -0.02, mi.FOOT_GAP_M]), np.array([0.03, 0.02, 0.05 + mi.FOOT_GAP_M])
    p, n = s[:, :3].astype(np.float64), s[:, 3:].astype(np.float64)
    assert (p >= lo - 1e-6).all() and (p <= hi + 1e-6).all()
    dist = np.minimum(np.abs(p - lo), np.abs(p - hi))            # [N, 3] distance to each face pair
    face_axis = dist.argmin(1)
    assert dist.min(1).max() < 1e-6
    sign = np.where(np.abs(p - hi)[np.arange(len(p)), face_axis] < 1e-6, 1.0, -1.0)
    expect = np.zeros_like(n)
    expect[np.arange(len(p)), face_axis] = sign
    np.testing.assert_allclose(n, expect, atol=1e-5)


def test_parts_are_convex_and_within_the_mjx_vertex_limit(box):
    """Each collision part file is a convex hull of <= 32 vertices."""
    result, folder, _ = box
    for name in result.entry.collision_meshes:
        part = trimesh.load(os.path.join(folder, name), force="mesh")
        assert part.is_convex and len(part.vertices) <= md.MAX_PART_VERTICES


def test_foot_sits_inside_the_bottom_and_the_box_rests(box):
    """A foot inside the 6 x 4 cm bottom; MuJoCo C leaves it at rest; MJX put_model accepts it."""
    result, folder, checks = box
    hx, hy, hz = result.entry.foot_half_m
    assert ma.FOOT_MIN_HALF_M <= hx <= 0.03 and ma.FOOT_MIN_HALF_M <= hy <= 0.02 and hz == ma.FOOT_HALF_Z_M
    assert 'name="box_foot" type="box"' in open(os.path.join(folder, "preview.xml")).read()
    assert checks["mjx_put_model"] == "ok"
    assert checks["rest"]["at_rest"] and checks["rest"]["speed_mps"] <= mjx_checks.REST_MAX_SPEED_MPS


def test_guesses_for_a_box(box):
    """A 6 x 4 x 5 cm box: graspable, pushable, a surface; shape cuboid; guesses are reported."""
    result, _, _ = box
    assert set(result.entry.tags) == {"graspable", "pushable", "surface"}
    assert result.entry.shape == "cuboid" and result.report["tags"]["guessed"] and result.report["shape"]["guessed"]
    assert result.entry.source["guessed"] == ["tags", "shape"]


def test_hollow_cup_becomes_a_container(tmp_path):
    """An open-topped cup: container guessed, its region measured (floor, rim, inside the inner wall)."""
    _cup().export(tmp_path / "cup.obj")
    result, folder, checks = _import(tmp_path / "cup.obj", tmp_path / "cat", name="cup", unit="m")
    e = result.entry
    assert "container" in e.tags and e.shape == "cup"
    c = e.container
    assert c.floor_z_m == pytest.approx(0.005 + mi.FOOT_GAP_M, abs=1e-3)
    assert c.rim_z_m == pytest.approx(0.07 + mi.FOOT_GAP_M, abs=1e-3)
    assert 0.01 <= min(c.inner_half_m) and np.hypot(*c.inner_half_m) <= 0.026     # inside the inner wall
    assert 1 < len(e.collision_meshes) <= md.MAX_PARTS
    assert all(v <= md.MAX_PART_VERTICES for v in result.report["parts"]["vertices"])
    assert checks["rest"]["at_rest"]


def test_small_hole_is_filled_large_hole_refused():
    """A missing triangle or quad is capped; an open shell (a tube without its top cap) is refused
    with the count of open edges, and capped only with fill_holes="all"."""
    m = trimesh.creation.box((0.04, 0.05, 0.06))
    for n_missing in (1, 2):
        holed = trimesh.Trimesh(m.vertices, m.faces[:-n_missing], process=False)
        fixed, rep = mr.repair(holed, "box.obj")
        assert fixed.is_watertight and rep.filled_holes == 1 and fixed.volume == pytest.approx(0.04 * 0.05 * 0.06)
    tube = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24)
    top = tube.face_normals[:, 2] > 0.99
    open_top = trimesh.Trimesh(tube.vertices, tube.faces[~top], process=False)
    with pytest.raises(mr.MeshImportError, match=r"tube.obj: not watertight: 24 open edges in 1 holes"):
        mr.repair(open_top, "tube.obj")
    fixed, rep = mr.repair(open_top, "tube.obj", fill_holes="all")
    assert fixed.is_watertight and rep.filled_edges == 24


def test_inside_out_mesh_is_turned_outward():
    """Inverted winding is fixed: positive volume, outward normals."""
    m = trimesh.creation.box((0.04, 0.05, 0.06))
    m.invert()
    fixed, _ = mr.repair(m, "inv.obj")
    assert fixed.volume == pytest.approx(0.04 * 0.05 * 0.06)


def test_non_manifold_edge_is_refused():
    """A fin sharing an edge with a closed box (three triangles on one edge) is refused, counted."""
    m = trimesh.creation.box((0.04, 0.05, 0.06))
    a, b = m.edges_unique[0]
    v = np.vstack([m.vertices, [[0.1, 0.1, 0.1]]])
    bad = trimesh.Trimesh(v, np.vstack([m.faces, [[a, b, len(v) - 1]]]), process=False)
    with pytest.raises(mr.MeshImportError, match="fin.obj: non-manifold: 1 edges"):
        mr.repair(bad, "fin.obj")


@pytest.mark.parametrize("extents,path,unit", [((350, 200, 100), "a.stl", "mm"), ((4, 6, 5), "a.obj", "cm"),
                                               ((0.04, 0.06, 0.05), "a.obj", "m"), ((0.2, 0.1, 0.1), "a.glb", "m")])
def test_unit_guess(extents, path, unit):
    """auto picks the unit that makes the object a tabletop size when no other unit makes it a plausible
    object (1 cm - 3 m); glTF is metres."""
    assert mr.choose_unit(path, np.array(extents), "auto", 1.0).unit == unit


@pytest.mark.parametrize("extents,guess,others", [((2, 2, 2), "cm", ["m"]), ((40, 60, 50), "mm", ["cm"]),
                                                  ((15, 10, 8), "cm", ["mm"])])
def test_a_unit_guess_that_another_unit_fits_too_is_refused(extents, guess, others):
    """A box of 2 x 2 x 2 (2 cm or 2 m?), 40 x 60 x 50 (4 cm or 40 cm?), 15 x 10 x 8 (15 cm or 1.5 cm?):
    one loud line with the guess and the alternatives, asking for --unit; --unit takes either."""
    with pytest.raises(mr.MeshImportError, match="UNIT UNCLEAR") as e:
        mr.choose_unit("box.obj", np.array(extents, float), "auto", 1.0)
    msg = str(e.value)
    assert f"--unit {guess}" in msg and all(f"--unit {u}" in msg for u in others) and "\n" not in msg
    for u in [guess] + others:
        assert mr.choose_unit("box.obj", np.array(extents, float), u, 1.0).factor == mr.UNITS[u]


def test_y_up_file_is_turned_z_up():
    """--up y: the file's y extent becomes the height."""
    m = trimesh.creation.box((0.03, 0.09, 0.04))
    out, _ = mr.orient(m, "y", yaw_align=False)
    np.testing.assert_allclose(out.extents, (0.03, 0.04, 0.09), atol=1e-9)


def test_glb_scene_is_concatenated(tmp_path):
    """A .glb with two nodes loads as one mesh holding both, with the node transforms applied."""
    a = trimesh.creation.box((0.02, 0.02, 0.02))
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a")
    scene.add_geometry(a.copy(), node_name="b", transform=trimesh.transformations.translation_matrix([0.05, 0, 0]))
    scene.export(tmp_path / "two.glb")
    m = mr.load_mesh(str(tmp_path / "two.glb"))
    m.merge_vertices()
    assert m.body_count == 2 and m.extents[0] == pytest.approx(0.07)


@pytest.mark.parametrize("extents,tags,words", [
    ((0.005, 0.03, 0.03), None, "too small: 0.5 x 3 x 3 cm"),
    ((0.5, 0.1, 0.1), None, "too large: 50 x 10 x 10 cm"),
    ((0.12, 0.09, 0.05), ("graspable",), "9 cm across its narrow side"),
])
def test_sizes_the_panda_cannot_handle_are_refused(extents, tags, words):
    """The message names the size and the flags that fix it."""
    unit = mr.UnitChoice("m", 1.0, False, ())
    with pytest.raises(mr.MeshImportError, match=words):
        mr.check_size("x.obj", np.array(extents), unit, tags)


def test_write_entry_leaves_nothing_when_a_check_fails(tmp_path, box):
    """A failing check removes the temporary folder; an existing entry needs overwrite, which replaces it."""
    result = box[0]
    fill = mi.fill_mesh_entry(result)

    def boom(folder):
        raise mjx_checks.CheckError("nope")

    with pytest.raises(mjx_checks.CheckError):
        mi.write_entry(result.entry, str(tmp_path), False, fill, boom)
    assert os.listdir(tmp_path) == []
    folder = mi.write_entry(result.entry, str(tmp_path), False, fill)
    with pytest.raises(mi.MeshImportError, match="already exists"):
        mi.write_entry(result.entry, str(tmp_path), False, fill)
    (tmp_path / "box" / "stale.txt").write_text("old")
    assert mi.write_entry(result.entry, str(tmp_path), True, fill) == folder
    assert sorted(os.listdir(tmp_path)) == ["box"] and not (tmp_path / "box" / "stale.txt").exists()


def test_object_that_tips_over_is_refused(tmp_path):
    """A post with a long arm at the top (COM far outside its base) gets no foot and fails the rest check."""
    base = trimesh.creation.box((0.03, 0.03, 0.01))
    base.apply_translation([0, 0, 0.005])
    post = trimesh.creation.box((0.01, 0.01, 0.15))
    post.apply_translation([0, 0, 0.085])
    arm = trimesh.creation.box((0.2, 0.012, 0.012))
    arm.apply_translation([0.1, 0, 0.166])
    trimesh.util.concatenate([base, post, arm]).export(tmp_path / "crane.obj")
    with pytest.raises(mjx_checks.CheckError, match="tips over"):
        _import(tmp_path / "crane.obj", tmp_path / "cat", name="crane", unit="m", yaw_align=False, tags=())
    assert not os.path.exists(tmp_path / "cat" / "crane") and os.listdir(tmp_path / "cat") == []


_EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "objects")


@pytest.mark.parametrize("file,shape,container", [("mug.obj", "mug", True), ("bowl.stl", "bowl", True),
                                                  ("bottle.obj", "bottle", False)])
def test_example_meshes_are_read_as_their_shapes(file, shape, container):
    """The shipped examples: watertight, guessed as the shape they are, containers measured (floor, rim)."""
    path = os.path.join(_EXAMPLES, file)
    raw = mr.load_mesh(path)
    assert os.path.getsize(path) < 200_000
    body, _ = mr.to_body_frame(mr.orient(mr.repair(raw, path)[0], "z", True)[0])
    an = ma.analyse(body)
    assert ma.guess_shape(tuple(body.extents), an, md.surface_samples(body, 2048, 0))[0] == shape
    assert (an.container is not None) == container
    if container:
        assert an.container.rim_z_m == pytest.approx(body.bounds[1, 2], abs=1e-3)   # both rims are level
        assert an.container.floor_z_m == pytest.approx(0.006, abs=1e-3)             # both floors are 6 mm thick


def test_a_part_over_the_vertex_limit_is_cut_down():
    """A 64-sided cylinder hull (128 vertices, 64-gon caps) becomes <= 32 vertices with no facet
    over 20, still convex and keeping most of its volume."""
    hull = trimesh.creation.cylinder(radius=0.03, height=0.05, sections=64).convex_hull
    out, cut = md.limit_vertices(hull, md.MAX_PART_VERTICES, md.MAX_FACET_VERTICES)
    assert cut and len(out.vertices) <= md.MAX_PART_VERTICES and out.is_convex
    assert max(len(np.unique(out.faces[f])) for f in out.facets) <= md.MAX_FACET_VERTICES
    assert 0.85 * hull.volume <= out.volume <= hull.volume


def _dish(outer=(0.16, 0.16), height=0.045, wall=0.005, floor=0.005) -> trimesh.Trimesh:
    """A rectangular dish, one closed solid: outer footprint `outer`, `wall` thick walls, a `floor` thick
    bottom, the cavity open at the top (inner footprint outer - 2 wall, depth height - floor)."""
    ox, oy = outer[0] / 2, outer[1] / 2
    ix, iy = ox - wall, oy - wall
    ring = lambda hx, hy, z: [(-hx, -hy, z), (hx, -hy, z), (hx, hy, z), (-hx, hy, z)]  # noqa: E731
    v = np.array(ring(ox, oy, 0) + ring(ox, oy, height) + ring(ix, iy, height) + ring(ix, iy, floor))
    f = [(0, 2, 1), (0, 3, 2), (12, 13, 14), (12, 14, 15)]          # bottom (down), cavity floor (up)
    for i in range(4):
        j = (i + 1) % 4
        f += [(i, j, 4 + j), (i, 4 + j, 4 + i), (4 + i, 4 + j, 8 + j), (4 + i, 8 + j, 8 + i),   # outer wall, rim
              (8 + i, 8 + j, 12 + j), (8 + i, 12 + j, 12 + i)]                                 # inner wall
    m = trimesh.Trimesh(v, np.array(f), process=False)
    assert m.is_watertight and m.volume > 0
    return m


@pytest.mark.parametrize("outer,inner", [((0.16, 0.16), (0.075, 0.075)), ((0.20, 0.12), (0.095, 0.055))])
def test_dish_cavity_is_measured_at_its_inner_wall(outer, inner):
    """5 mm walls: the clear cavity's half-sizes are the inner wall's (7.5 cm, not a heightmap cell off)."""
    an = ma.analyse(_dish(outer))
    np.testing.assert_allclose(an.container.inner_half_m, inner, atol=0.002)
    np.testing.assert_allclose(an.container.inner_half_m, inner, atol=1e-4)     # slices are exact
    assert an.container.floor_z_m == pytest.approx(0.005) and an.container.rim_z_m == pytest.approx(0.045)


def test_a_4_cm_deep_dish_imports_as_a_tray(tmp_path):
    """The 16 x 16 cm dish, 4 cm deep (depth 0.25 x its width): a tray with its 7.5 cm inner half-width
    in the entry (lifted with the foot); 10 cm deep, a bin."""
    _dish().export(tmp_path / "dish.obj")
    result = mi.import_mesh(str(tmp_path / "dish.obj"), mi.ImportOptions(name="dish", unit="m", effort="fast",
                                                                          max_parts=4))
    e = result.entry
    assert "container" in e.tags and e.shape == "tray", result.report["shape"]
    np.testing.assert_allclose(e.container.inner_half_m, (0.075, 0.075), atol=0.002)
    assert e.container.floor_z_m == pytest.approx(0.005 + mi.FOOT_GAP_M, abs=1e-6)
    deep = _dish(height=0.105)
    an = ma.analyse(deep)
    assert ma.guess_shape(tuple(deep.extents), an, md.surface_samples(deep, 512, 0))[0] == "bin"
