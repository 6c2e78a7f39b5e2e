"""Import-time physics checks of a catalog entry: a tiny scene of the object alone on a table.

`preview_mjcf(entry, folder)` is that scene (written into every imported entry as `preview.xml`,
so `python -m mujoco.viewer --mjcf=<entry>/preview.xml` shows it): the table plane, the object
body at the origin (free joint for movable objects, mocap for fixtures, fixed for articulated
ones), its explicit inertial (mass, COM, diagonal inertia from object.toml), the visual mesh (no
collision), the convex parts and the foot (box, centre (0, 0, foot_half_m[2])). Physics options
are the factory's (envs/scene.py): dt 5 ms, implicitfast, Newton 5 / 8 iterations, pyramidal
cone, Euler damping off. Collision classes are envs/objects.py's.

`mjx_compatibility(xml, folder)` compiles the scene plus far-away probes (a capsule and a box
with the robot's collision bits, a convex mesh with a movable object's, a box with a fixture's),
so that every geom pair type
the object meets in a real scene is a candidate pair, then runs `mujoco.mjx.put_model` (MJX-JAX,
CPU is fine): what MJX cannot collide is refused with the geom's name.

`rest_check(model)` steps MuJoCo C for 1 s from the resting pose and measures the residual
speed over the last 0.2 s: an object that chatters, tips over or explodes is refused.
`mjx_rest_check` does the same on MJX (slow on CPU: the `--mjx-step` flag).
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from radar_mjx.envs import catalog
from radar_mjx.envs.objects import COL_FIXTURE, COL_NONE, COL_OBJECT

COL_ROBOT = (4, 3)
SIM_DT_S = 0.005                 # envs/scene.py
REST_SECONDS = 1.0
REST_TAIL_S = 0.2
REST_MAX_SPEED_MPS = 0.005       # residual linear speed at rest (predicates settle at 2 cm/s)
REST_MAX_ANG_RADPS = 0.05
REST_MAX_TILT_DEG = 10.0
REST_MAX_JOINT_SPEED = 0.05      # rad/s or m/s for an articulated object's joint
# MJX's contact budget for one resting object in a scene (envs/scene.py: 4 per movable object).
# It matters: the example mug without its foot rests on MuJoCo C and on uncapped MJX, but with
# this cap MJX keeps flipping between its 16 parts' contacts and it chatters (0.9 cm/s, 0.8 rad/s
# after 1 s on MJX-JAX, CPU); with the foot it rests (0.007 cm/s).
CONTACTS_PER_OBJECT = 4
# Geom types MJX-JAX cannot collide with boxes, meshes or planes (the table, the robot's pads and
# hand, other objects' parts): mujoco docs, MJX feature parity, note [3].
MJX_BAD_TYPES = {int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder", int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
                 int(mujoco.mjtGeom.mjGEOM_SDF): "sdf"}


class CheckError(ValueError):
    """The object fails a physics check; the message names the geom / feature and the problem."""


@dataclasses.dataclass(frozen=True)
class RestReport:
    """Last REST_TAIL_S of REST_SECONDS on the engine: residual speeds (max), final tilt of the
    body z axis (deg), xy drift and z change of the body origin (m), joint speed (articulated)."""

    engine: str
    speed_mps: float
    ang_speed_radps: float
    tilt_deg: float
    drift_m: float
    dz_m: float
    joint_speed: float
    finite: bool

    @property
    def at_rest(self) -> bool:
        return (self.finite and self.speed_mps <= REST_MAX_SPEED_MPS and self.ang_speed_radps <= REST_MAX_ANG_RADPS
                and self.tilt_deg <= REST_MAX_TILT_DEG and self.joint_speed <= REST_MAX_JOINT_SPEED)

    def problem(self) -> str:
        if not self.finite:
            return f"the simulation blew up on {self.engine} (non-finite state)"
        if self.tilt_deg > REST_MAX_TILT_DEG:
            return (f"it tips over on {self.engine}: tilted {self.tilt_deg:.0f} deg after {REST_SECONDS:g} s (check --up; "
                    "the body frame must be z up, resting on its bottom)")
        if self.joint_speed > REST_MAX_JOINT_SPEED:
            return f"its joint does not come to rest on {self.engine}: {self.joint_speed:.3g} after {REST_SECONDS:g} s"
        return (f"it does not come to rest on {self.engine}: residual speed {self.speed_mps * 100:.2g} cm/s, "
                f"{self.ang_speed_radps:.2g} rad/s after {REST_SECONDS:g} s (chatter)")

    def as_dict(self) -> dict:
        d = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}
        d["at_rest"] = self.at_rest
        return d


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


def _col(parent, gtype, name, col, **attrs) -> ET.Element:
    a = {"name": name, "type": gtype, "contype": str(col[0]), "conaffinity": str(col[1])}
    a.update({k: str(v) for k, v in attrs.items()})
    return ET.SubElement(parent, "geom", a)


def _root(model_name: str, contacts: int = CONTACTS_PER_OBJECT) -> tuple[ET.Element, ET.Element, ET.Element]:
    root = ET.Element("mujoco", {"model": model_name})
    ET.SubElement(root, "compiler", {"angle": "radian", "inertiafromgeom": "false", "autolimits": "true"})
    opt = ET.SubElement(root, "option", {"timestep": f"{SIM_DT_S}", "integrator": "implicitfast", "solver": "Newton",
                                         "iterations": "5", "ls_iterations": "8", "cone": "pyramidal"})
    ET.SubElement(opt, "flag", {"eulerdamp": "disable"})
    custom = ET.SubElement(root, "custom")
    ET.SubElement(custom, "numeric", {"name": "max_contact_points", "data": str(contacts)})
    asset = ET.SubElement(root, "asset")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", {"pos": "0 -0.6 1.5", "dir": "0 0.4 -1", "directional": "true"})
    _col(world, "plane", "table", COL_FIXTURE, size="1 1 0.05", condim="3", friction="0.8 0.005 0.0001",
         rgba="0.8 0.78 0.74 1")
    return root, asset, world


def preview_mjcf(entry: catalog.CatalogObject) -> str:
    """MJCF text of a mesh entry alone on the table (mesh files relative to the entry folder)."""
    root, asset, world = _root(f"preview_{entry.name}")
    n = entry.name
    ET.SubElement(asset, "mesh", {"name": f"{n}_visual", "file": entry.visual_mesh})
    for i, f in enumerate(entry.collision_meshes):
        ET.SubElement(asset, "mesh", {"name": f"{n}_col{i}", "file": f})
    movable = entry.role == "movable"
    body = ET.SubElement(world, "body", {"name": n, "pos": "0 0 0", **({} if movable else {"mocap": "true"})})
    if movable:
        ET.SubElement(body, "freejoint", {"name": f"{n}_joint"})
    ET.SubElement(body, "inertial", {"pos": _fmt(entry.com_m), "mass": f"{entry.mass_kg:.9g}",
                                     "diaginertia": _fmt(entry.inertia_kgm2)})
    _col(body, "mesh", f"{n}_visual", COL_NONE, mesh=f"{n}_visual", group="2", rgba="0.75 0.55 0.35 1")
    col = COL_OBJECT if movable else COL_FIXTURE
    fr = f"{entry.friction:g} 0.005 0.0001"
    for i in range(len(entry.collision_meshes)):
        _col(body, "mesh", f"{n}_col{i}", col, mesh=f"{n}_col{i}", group="3", condim="3", friction=fr,
             rgba="0.3 0.6 0.9 0.4")
    if entry.foot_half_m is not None:
        _col(body, "box", f"{n}_foot", col, size=_fmt(entry.foot_half_m), pos=_fmt((0, 0, entry.foot_half_m[2])),
             group="3", condim="3", friction=fr, rgba="0.9 0.3 0.3 0.6")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def _add_probes(root: ET.Element) -> None:
    """Far-away mocap bodies with the robot's collision geoms (capsule, box), a movable object's
    convex mesh and a fixture's box, so that MJX's put_model sees every pair type a scene creates."""
    world = root.find("worldbody")
    robot = ET.SubElement(world, "body", {"name": "_probe_robot", "mocap": "true", "pos": "5 5 1"})
    _col(robot, "capsule", "_probe_hand", COL_ROBOT, size="0.02 0.05")
    _col(robot, "box", "_probe_pad", COL_ROBOT, size="0.01 0.01 0.01", pos="0.2 0 0")
    if root.find("asset") is None:
        root.insert(0, ET.Element("asset"))
    cube = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)])
    ET.SubElement(root.find("asset"), "mesh", {"name": "_probe_mesh", "vertex": _fmt(cube)})
    obj = ET.SubElement(world, "body", {"name": "_probe_object", "mocap": "true", "pos": "-5 5 1"})
    _col(obj, "mesh", "_probe_object_geom", COL_OBJECT, mesh="_probe_mesh")
    fix = ET.SubElement(world, "body", {"name": "_probe_fixture", "mocap": "true", "pos": "-5 -5 1"})
    _col(fix, "box", "_probe_fixture_geom", COL_FIXTURE, size="0.02 0.02 0.02")


def compile_in(folder: str, xml: str, name: str = "check") -> mujoco.MjModel:
    """Compile MJCF text as if it were a file in `folder` (relative mesh paths resolve there)."""
    path = os.path.join(folder, f".{name}-{os.getpid()}.xml")
    with open(path, "w") as f:
        f.write(xml)
    try:
        return mujoco.MjModel.from_xml_path(path)
    except ValueError as e:
        raise CheckError(f"MuJoCo cannot compile it: {str(e).strip().splitlines()[0]}") from None
    finally:
        os.remove(path)


def collision_geoms(m: mujoco.MjModel, bodies: set[int]) -> list[int]:
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] in bodies and (m.geom_contype[g] or m.geom_conaffinity[g])]


def mjx_compatibility(xml: str, folder: str, object_bodies: tuple[str, ...]) -> list[str]:
    """Compile the scene with probes and put it on MJX; returns MJX's warnings, raises CheckError
    naming an unsupported geom or feature."""
    root = ET.fromstring(xml)
    _add_probes(root)
    m = compile_in(folder, ET.tostring(root, encoding="unicode"), "mjx-check")
    ids = {m.body(b).id for b in object_bodies}
    for g in collision_geoms(m, ids):
        bad = MJX_BAD_TYPES.get(int(m.geom_type[g]))
        if bad:
            raise CheckError(f"geom {m.geom(g).name or '#' + str(g)!r} is a {bad}: MJX-JAX cannot collide it with boxes, "
                             "meshes or the table; make it a box, capsule, sphere or convex mesh, or turn its collision "
                             "off (contype=\"0\" conaffinity=\"0\")")
        if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_MESH) and (m.geom_margin[g] or m.geom_gap[g]):
            raise CheckError(f"geom {m.geom(g).name!r}: MJX-JAX does not implement margin/gap on mesh collisions")
    from radar_mjx.envs.engine_base import import_mjx   # imports JAX: only here

    mjx = import_mjx()

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            mjx.put_model(m)
        except NotImplementedError as e:
            raise CheckError(f"MJX-JAX does not support it: {e}") from None
    return sorted({str(w.message).splitlines()[0] for w in caught if "mujoco" in (w.filename or "") or "Mesh" in str(w.message)})


def _tilt_deg(quat) -> float:
    w, x, y, z = quat
    zz = 1 - 2 * (x * x + y * y)                     # body z axis . world z
    return math.degrees(math.acos(max(-1.0, min(1.0, zz))))


def rest_check(m: mujoco.MjModel, body: str, joint: str | None = None, seconds: float = REST_SECONDS) -> RestReport:
    """Step MuJoCo C from qpos0 (the object resting at the origin) and measure the tail."""
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    bid = m.body(body).id
    p0 = d.xpos[bid].copy()
    jadr = m.jnt_dofadr[m.joint(joint).id] if joint else None
    steps = int(round(seconds / m.opt.timestep))
    tail = int(round(REST_TAIL_S / m.opt.timestep))
    vel = np.zeros(6)
    speed = ang = jspeed = 0.0
    finite = True
    for i in range(steps):
        mujoco.mj_step(m, d)
        if not np.isfinite(d.qpos).all() or np.abs(d.qvel).max(initial=0) > 1e3:
            finite = False
            break
        if i >= steps - tail:
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bid, vel, 0)
            ang, speed = max(ang, float(np.linalg.norm(vel[:3]))), max(speed, float(np.linalg.norm(vel[3:])))
            if jadr is not None:
                jspeed = max(jspeed, abs(float(d.qvel[jadr])))
    p1 = d.xpos[bid]
    return RestReport("mujoco", speed, ang, _tilt_deg(d.xquat[bid]) if finite else 180.0,
                      float(np.linalg.norm(p1[:2] - p0[:2])), float(p1[2] - p0[2]), jspeed, finite)


def mjx_rest_check(m: mujoco.MjModel, body: str, seconds: float = REST_SECONDS) -> RestReport:
    """The same measurement on MJX-JAX (free-joint objects only; jit-compiles, slow on CPU)."""
    import jax

    from radar_mjx.envs.engine_base import import_mjx

    mjx = import_mjx()

    mx = mjx.put_model(m)
    dx = mjx.make_data(m)
    bid = m.body(body).id
    jid = int(m.body_jntadr[bid])
    qa, va = int(m.jnt_qposadr[jid]), int(m.jnt_dofadr[jid])
    steps = int(round(seconds / m.opt.timestep))
    tail = int(round(REST_TAIL_S / m.opt.timestep))

    def step(d, _):
        d = mjx.step(mx, d)
        return d, (d.qvel[va:va + 6], d.qpos[qa:qa + 7])

    d_end, (qv, qp) = jax.jit(lambda d: jax.lax.scan(step, d, None, length=steps))(dx)
    qv, qp = np.asarray(qv), np.asarray(qp)
    finite = bool(np.isfinite(qv).all() and np.isfinite(qp).all())
    lin = float(np.linalg.norm(qv[-tail:, :3], axis=1).max()) if finite else math.inf
    angv = float(np.linalg.norm(qv[-tail:, 3:], axis=1).max()) if finite else math.inf
    p0, p1 = qp[0, :3], qp[-1, :3]
    return RestReport("mjx", lin, angv, _tilt_deg(qp[-1, 3:7]) if finite else 180.0,
                      float(np.linalg.norm(p1[:2] - p0[:2])), float(p1[2] - p0[2]), 0.0, finite)


def check_mesh_entry(entry: catalog.CatalogObject, folder: str, mjx_step: bool = False) -> dict:
    """All checks of a mesh entry in `folder` (its files written): writes `preview.xml`, compiles
    it, MJX compatibility, rest on MuJoCo C (and MJX with mjx_step). Raises CheckError."""
    xml = preview_mjcf(entry)
    with open(os.path.join(folder, "preview.xml"), "w") as f:
        f.write(xml)
    m = compile_in(folder, xml)
    out = {"mjx_put_model": "ok", "mjx_warnings": mjx_compatibility(xml, folder, (entry.name,))}
    if entry.role != "movable":
        out["rest"] = "not stepped (fixture: a mocap body)"
        return out
    rest = rest_check(m, entry.name)
    out["rest"] = rest.as_dict()
    if not rest.at_rest:
        raise CheckError(rest.problem())
    if mjx_step:
        mrest = mjx_rest_check(m, entry.name)
        out["rest_mjx"] = mrest.as_dict()
        if not mrest.at_rest:
            raise CheckError(mrest.problem())
    return out
