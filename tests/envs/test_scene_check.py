"""Scene geometry checks (envs/scene_check.py): a scene that cannot work is refused when it is read,
with one line naming the objects; the shipped scenes pass; the reach radius is the Panda's."""

import glob
import math
import os

import numpy as np
import pytest
import trimesh
from catalog_entries import make_entry

from radar_mjx.envs import catalog, scene_check, scene_file, spawn
from radar_mjx.envs.scene_file import SceneError

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")


def _scene(*objects: str, tail: str = "") -> str:
    return '[scene]\nid = "demo"\n' + "".join(f"\n[[object]]\n{o}\n" for o in objects) + tail


CUBE = 'name = "cube"\nkind = "cube"\nx_m = [0.5, 0.5]\ny_m = [0.1, 0.1]'
BIN = 'name = "bin"\nkind = "container"\ny_m = [-0.28, -0.15]'


def _refused(text: str, *words: str) -> str:
    with pytest.raises(SceneError) as e:
        scene_file.parse(text, "my.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("my.toml:"), msg
    for w in words:
        assert w in msg, msg
    return msg


def test_two_objects_at_the_same_fixed_spot_are_refused_naming_both():
    """The newcomer's scene: a cube and a 'nut' at one spot; refused with the overlap, at the nut's line."""
    nut = 'name = "nut"\nkind = "cube"\ncolor = "blue"\nx_m = [0.5, 0.5]\ny_m = [0.1, 0.1]\nyaw_deg = [0, 0]'
    msg = _refused(_scene(CUBE, nut, BIN), "fixed placements of 'cube'", "and 'nut'", "overlap by")
    assert msg.startswith("my.toml:14: object[1].x_m:")
    # Both at yaw 0: 5 cm of overlap along either axis; the cube's free yaw turns a corner out to 7.1 cm.
    assert "overlap by 6.0 cm" in msg, msg      # worst yaw: (2.5 sqrt2 + 2.5) cm
    with pytest.raises(SceneError, match="overlap by 5.0 cm; move them at least 5.5 cm further apart"):
        scene_file.parse(_scene(CUBE.replace('y_m = [0.1, 0.1]', 'y_m = [0.1, 0.1]\nyaw_deg = [0, 0]'), nut, BIN),
                         "my.toml")


def test_fixed_placements_that_nearly_touch_or_clear_each_other():
    """2 mm apart is refused (the margin is 5 mm); 7 cm apart passes, and the spawner keeps such a pair
    (its disc rule would need 10.1 cm) valid in every world."""
    near = 'name = "nut"\nkind = "cube"\nx_m = [0.552, 0.552]\ny_m = [0.1, 0.1]\nyaw_deg = [0, 0]'
    cube0 = CUBE + "\nyaw_deg = [0, 0]"
    _refused(_scene(cube0, near, BIN), "are only 0.2 cm apart", "keep at least 0.5 cm")
    ok = scene_file.parse(_scene(cube0, near.replace("0.552", "0.57"), BIN), "my.toml")
    lay = spawn.sample_layouts(ok.base, spawn.world_keys(0, 16))
    assert np.asarray(lay.ok).all()
    np.testing.assert_allclose(np.asarray(lay.pos)[:, :2], [[[0.5, 0.1], [0.57, 0.1]]] * 16, atol=1e-6)


def test_fixed_footprint_gap_is_exact_for_rectangles():
    """Signed gaps: separated boxes give their distance (also corner to corner), overlapping ones minus the depth."""
    sq = lambda x, y, h=0.05: np.array([[x + h, y + h], [x - h, y + h], [x - h, y - h], [x + h, y - h]])  # noqa: E731
    assert scene_check.gap(sq(0, 0), sq(0.13, 0)) == pytest.approx(0.03)
    assert scene_check.gap(sq(0, 0), sq(0.13, 0.14)) == pytest.approx(math.hypot(0.03, 0.04))
    assert scene_check.gap(sq(0, 0), sq(0.08, 0.01)) == pytest.approx(-0.02)


def test_spawn_ranges_that_cannot_hold_their_objects_apart_are_refused():
    """Two cubes whose ranges are a few cm wide around one spot: no world would find a layout."""
    a = 'name = "red_cube"\nkind = "cube"\nx_m = [0.50, 0.52]\ny_m = [0.10, 0.12]'
    b = 'name = "blue_cube"\nkind = "cube"\ncolor = "blue"\nx_m = [0.50, 0.53]\ny_m = [0.10, 0.14]'
    msg = _refused(_scene(a, b, BIN), "'red_cube' and 'blue_cube' need 10.1 cm", "in none of 4096 draws",
                   "100% of worlds would find no layout")
    assert "object[1].x_m" in msg
    wide = b.replace("y_m = [0.10, 0.14]", "y_m = [0.20, 0.28]")
    scene_file.parse(_scene(a, wide, BIN), "my.toml")        # 8 cm further: fine


def test_a_relative_placement_that_can_never_land_inside_is_refused():
    cube = 'name = "red_cube"\nkind = "cube"\nx_m = [0.40, 0.50]\ny_m = [-0.10, 0.10]'
    pad = 'name = "target"\nkind = "target_pad"\nrelative_to = "red_cube"\ndistance_m = 0.4'
    msg = _refused(_scene(cube, pad), "'target', placed 0.4 m from 'red_cube'", "must land in x 0.38-0.62")
    assert "object[1].distance_m" in msg


def test_spawn_ranges_beyond_the_arm_are_refused_at_their_line():
    far = 'name = "red_cube"\nkind = "cube"\nx_m = [0.60, 0.75]\ny_m = [0.20, 0.40]'
    msg = _refused(_scene(far, BIN), "far corner (0.75, 0.4) is 0.85 m from the robot's base", "reaches 0.78 m")
    assert msg.startswith("my.toml:7: object[0].x_m:")
    fixed = 'name = "red_cube"\nkind = "cube"\nx_m = [0.74, 0.74]\ny_m = [0.35, 0.35]'
    _refused(_scene(fixed, BIN), "the fixed spot (0.74, 0.35) is 0.82 m")


@pytest.mark.slow   # compiles the batched IK: ~7 s of CPU, 30-40 s on this shared 2-core machine
def test_the_reach_radius_is_what_the_arm_reaches_pointing_down():
    """The model behind REACH_RADIUS_M: the project's IK puts the TCP, pointing down, at 0.78 m from the
    base in every direction the reach rectangle allows (0-31 deg at that radius), at grasp height (2 cm)
    and carry height (20 cm), for several yaws; at 0.86 m it cannot."""
    import jax.numpy as jnp

    from radar_mjx.envs import ik, kinematics, scene

    m, _, _ = scene.build_scene(())
    chain = kinematics.ArmChain.from_model(m)
    down = np.asarray(kinematics.fk(chain, jnp.asarray(kinematics.Q_HOME)))[:3, :3]
    pts = [(r, a, z, yaw) for r in (scene_check.REACH_RADIUS_M, 0.86) for a in (0.0, 15.0, 31.0)
           for z in (0.02, 0.20) for yaw in (-60.0, 0.0, 60.0)]
    T = np.tile(np.eye(4), (len(pts), 1, 1))
    q0 = np.tile(np.asarray(kinematics.Q_HOME), (len(pts), 1))
    for k, (r, a, z, yaw) in enumerate(pts):
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        T[k, :3, :3] = down @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        T[k, :3, 3] = (r * math.cos(math.radians(a)), r * math.sin(math.radians(a)), z)
        q0[k, 0] = math.radians(a)
    q = jnp.asarray(q0, jnp.float32)
    for _ in range(10):
        q, ep, er = ik.solve_batch(chain, q, jnp.asarray(T, jnp.float32), iters=20)
    reached = (np.asarray(ep) < 0.003) & (np.asarray(er) < 0.03)
    inside = np.array([r == scene_check.REACH_RADIUS_M for r, *_ in pts])
    assert reached[inside].all(), [pts[i] for i in np.nonzero(inside & ~reached)[0]]
    assert not reached[~inside].any(), [pts[i] for i in np.nonzero(~inside & reached)[0]]


def _tall_bin(root):
    """A fixed 14 x 14 x 30 cm bin (rim at 30 cm), inner region 5 x 5 cm half-sizes."""
    return make_entry(root, "tall_bin", trimesh.creation.box(extents=(0.14, 0.14, 0.30)), shape="bin",
                      tags=("container",), role="fixture",
                      container=catalog.Container(inner_half_m=(0.05, 0.05), floor_z_m=0.01, rim_z_m=0.30))


def _cup_holder(root):
    """A fixed 6 x 6 x 4 cm holder whose cavity is 2 x 2 cm (half-sizes 1 cm): too small for a cube."""
    return make_entry(root, "holder", trimesh.creation.box(extents=(0.06, 0.06, 0.04)), shape="bin",
                      tags=("container",), role="fixture",
                      container=catalog.Container(inner_half_m=(0.01, 0.01), floor_z_m=0.01, rim_z_m=0.04))


def test_containers_that_cannot_hold_what_a_task_puts_in_them(tmp_path):
    """Fixed task into a too-small cavity or over a too-high rim: refused at the task's line; open
    proposal with a container that fits none of the objects: refused at the container."""
    _tall_bin(tmp_path / "objects")
    _cup_holder(tmp_path / "objects")
    cube = 'name = "red_cube"\nkind = "cube"\ny_m = [-0.28, -0.10]'

    def write(*objects, tail=""):
        p = tmp_path / "s.toml"
        p.write_text(_scene(*objects, tail=tail))
        return p

    holder = 'name = "holder"\ncatalog = "holder"\nx_m = [0.5, 0.6]\ny_m = [0.1, 0.2]'
    tall = 'name = "tall_bin"\ncatalog = "tall_bin"\nx_m = [0.5, 0.6]\ny_m = [0.1, 0.2]'
    task = '\n[[task]]\nforward = ["pick_place(red_cube, {})"]\n'
    with pytest.raises(SceneError, match=r"task\[0\].forward: step 0 pick_place\(red_cube, holder\): red_cube "
                                         r"\(5.0 x 5.0 cm\) does not fit into holder \(region 2.0 x 2.0 cm"):
        scene_file.load(write(cube, holder, tail=task.format("holder")))
    with pytest.raises(SceneError, match=r"red_cube is carried with its bottom 17.8 cm above the table, not clear "
                                         r"of tall_bin's top at 30.0 cm"):
        scene_file.load(write(cube, tall, tail=task.format("tall_bin")))
    with pytest.raises(SceneError, match=r"object\[1\].catalog: container 'holder' can hold none of the scene's "
                                         r"graspable objects: red_cube \(5.0 x 5.0 cm\) does not fit"):
        scene_file.load(write(cube, holder, 'name = "cup"\nkind = "cup"\ny_m = [-0.05, 0.0]'))
    # A distractor holder is scenery: no task has to use it.
    spare = 'name = "holder"\ncatalog = "holder"\ndistractor = true\nx_m = [0.36, 0.40]\ny_m = [0.0, 0.02]'
    big = 'name = "bin"\nkind = "container"\nx_m = [0.55, 0.62]\ny_m = [0.15, 0.25]'
    scene_file.load(write(cube.replace("-0.10", "-0.15"), spare, big))


def test_a_tray_slot_takes_only_what_fits_inside_its_rim(tmp_path):
    """The tray's 'other' slot is 9.5 cm off its centre, 17 cm to the rim: a 16 x 6 cm plank (17.1 cm
    across at some yaw) fits the tray's region but not that slot."""
    make_entry(tmp_path / "objects", "plank", trimesh.creation.box(extents=(0.16, 0.06, 0.03)), shape="slab",
               tags=("graspable",))
    plank = 'name = "plank"\ncatalog = "plank"\ny_m = [-0.28, -0.2]'
    tray = 'name = "tray"\nkind = "tray"\nx_m = [0.46, 0.54]\ny_m = [0.12, 0.18]'
    p = tmp_path / "s.toml"
    p.write_text(_scene(plank, tray, tail='\n[[task]]\nforward = ["pick_place(plank, tray)"]\n'))
    with pytest.raises(SceneError, match=r"plank \(17.1 cm across, at any yaw\) does not fit the tray's slot \+9.5 cm"):
        scene_file.load(p)


SHIPPED = sorted(glob.glob(os.path.join(ROOT, "envs", "scenes", "*.toml"))
                 + glob.glob(os.path.join(ROOT, "examples", "scenes", "*.toml")))


@pytest.mark.parametrize("path", SHIPPED, ids=[os.path.basename(p)[:-5] for p in SHIPPED])
def test_shipped_scenes_pass_every_check(path):
    """The ten registry scenes and the four examples load with the checks on, and each world finds a
    valid layout at least 99 % of the time."""
    s = scene_file.load(path)
    assert scene_check.fixed_problem(s.base) is None and scene_check.spawn_problem(s.base) is None
    assert s.tasks or s.proposals


def test_imported_objects_default_to_red_as_documented(tmp_path):
    """README "Make a scene": colour ... (default red), for built-in and imported objects alike."""
    readme = open(os.path.join(ROOT, "README.md")).read()
    assert "white brown (default red)" in readme
    make_entry(tmp_path / "objects", "pot", trimesh.creation.cylinder(radius=0.03, height=0.05, sections=16),
               shape="cylinder", tags=("graspable",))
    p = tmp_path / "s.toml"
    p.write_text(_scene('name = "pot"\ncatalog = "pot"\ny_m = [0.15, 0.25]', BIN))
    pot = scene_file.load(p).base.objects[0]
    assert pot.color == "red" and pot.label == "red pot"
