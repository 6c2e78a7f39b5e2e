"""Scene assembly: robot + table + a task's objects -> one MJCF model, and its index maps.

`build_scene(objects)` returns the MJCF text and a `SceneInfo` of static index arrays (names
become indices once, here, as in MuJoCo Playground), so that engines, predicates and
observations only index. All read-outs go through MuJoCo sensors declared here, which both
engines fill for every world: `tcp_pos/tcp_quat`, `q_<joint>` for the arm and fingers, and for
every object `<name>_pos`, `<name>_quat`, `<name>_linvel` (world frame), plus `<box>_hinge_q`,
`<box>_hinge_qd` for lids.

Physics settings (the same for every scene): dt = 5 ms, implicitfast, Newton with 5
iterations / 8 line-search iterations, Euler damping off, pyramidal cone; a control step is
4 substeps (20 ms, 50 Hz). The contact cap `max_contact_points` is sized per scene so that all
resting objects (4 contacts each) plus the gripper (8) always fit.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import xml.etree.ElementTree as ET

import jax.numpy as jnp
import mujoco
import numpy as np

from radar_mjx.envs import imported, objects as objs, observation

ASSETS = os.path.join(os.path.dirname(__file__), "assets")
PANDA_XML = os.path.join(ASSETS, "panda.xml")

SIM_DT_S = 0.005
CTRL_DT_S = 0.02
N_SUBSTEPS = round(CTRL_DT_S / SIM_DT_S)

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
Q_HOME = np.array([0.0, 0.3, 0.0, -1.57079, 0.0, 2.0, -0.7853])
GRIPPER_OPEN = 0.04    # actuator target per finger (m): 8 cm opening
GRIPPER_CLOSED = 0.0


@dataclasses.dataclass(frozen=True)
class JointFrame:
    """An imported articulation's joint in its base body's frame (m), at joint value q0: kind
    ("hinge" | "slide"), anchor [3] and unit axis [3] of the joint, handle [3] = the handle site,
    handle_half [3] = half extents along the base axes of the handle geom's bounding box (the
    moving geom nearest the site; zeros when the moving part has no geom)."""

    kind: str
    anchor: np.ndarray
    axis: np.ndarray
    handle: np.ndarray
    q0: float
    handle_half: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """Static index maps of one compiled scene.

    objects: the scene's ObjectSpecs; object id k+1 is objects[k] (0 = none / robot).
    arm_qadr [7], finger_qadr [2]: qpos addresses. free_qadr [K]: qpos address of each
    movable object's free joint (-1 for fixtures). mocap_id [K]: mocap index of fixtures
    (-1 for movable; for a welded fixture, the index of its anchor). weld_qadr [K]: qpos address
    of a welded fixture's free joint, set to the anchor pose at spawn (-1 otherwise).
    hinge_qadr: {articulated object name: qpos address of its joint (the box lid hinge, an imported
    hinge or drawer slide)}.
    sensors: {sensor name: (adr, dim)} into sensordata.
    joints: {imported articulated object name: JointFrame} (the static geometry its expert follows).
    """

    objects: tuple[objs.ObjectSpec, ...]
    nq: int
    nv: int
    nu: int
    nmocap: int
    arm_qadr: np.ndarray
    finger_qadr: np.ndarray
    free_qadr: np.ndarray
    mocap_id: np.ndarray
    weld_qadr: np.ndarray
    hinge_qadr: dict
    sensors: dict
    nsensordata: int
    max_contact_points: int
    joints: dict = dataclasses.field(default_factory=dict)

    def object_index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise KeyError(f"no object {name!r} in scene; objects: {[o.name for o in self.objects]}")

    def sensor(self, sensordata: np.ndarray, name: str) -> np.ndarray:
        """Slice sensor `name` out of sensordata [..., nsensordata] -> [..., dim]."""
        adr, dim = self.sensors[name]
        return sensordata[..., adr:adr + dim]

    def boxes(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects if o.kind == "box")

    def object_bodies(self) -> dict[int, list[str]]:
        """Object id (1..K, in `objects` order) -> names of the MuJoCo bodies that make it up."""
        return {k + 1: [o.name] + list(imported.moving_bodies(o)) for k, o in enumerate(self.objects)}

    def tracked_bodies(self) -> tuple[str, ...]:
        """Every object body with pose sensors, in object order (the body axis of `body_poses`)."""
        return tuple(b for bodies in self.object_bodies().values() for b in bodies)

    def body_poses(self, sensordata, names: tuple[str, ...] | None = None):
        """World poses of bodies from sensors: pos [..., B, 3], quat [..., B, 4] (w,x,y,z)."""
        names = self.tracked_bodies() if names is None else names
        xp = np if isinstance(sensordata, np.ndarray) else jnp
        pos = xp.stack([self.sensor(sensordata, f"{b}_pos") for b in names], -2)
        quat = xp.stack([self.sensor(sensordata, f"{b}_quat") for b in names], -2)
        return pos, quat


def _contact_cap(objects: tuple[objs.ObjectSpec, ...]) -> int:
    builtin = [o for o in objects if not o.imported]
    movable = sum(o.movable for o in builtin)
    return (4 * movable + 8 + 4 * sum(o.kind in ("container", "tray") for o in builtin)
            + sum(imported.contact_points(o) for o in objects if o.imported))


def build_mjcf(objects: tuple[objs.ObjectSpec, ...], model_name: str = "radar_scene") -> str:
    """MJCF text of the robot on a table with the given objects."""
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise ValueError(f"object names must be unique: {names}")
    panda = ET.parse(PANDA_XML).getroot()
    root = ET.Element("mujoco", {"model": model_name})
    ET.SubElement(root, "compiler", {"angle": "radian", "autolimits": "true"})
    opt = ET.SubElement(root, "option", {"timestep": f"{SIM_DT_S}", "integrator": "implicitfast",
                                         "iterations": "5", "ls_iterations": "8", "cone": "pyramidal",
                                         "solver": "Newton"})
    ET.SubElement(opt, "flag", {"eulerdamp": "disable"})
    custom = ET.SubElement(root, "custom")
    ET.SubElement(custom, "numeric", {"name": "max_contact_points", "data": str(_contact_cap(objects))})
    vis = ET.SubElement(root, "visual")
    ET.SubElement(vis, "headlight", {"diffuse": "0.6 0.6 0.6", "ambient": "0.3 0.3 0.3", "specular": "0 0 0"})
    ET.SubElement(vis, "global", {"azimuth": "150", "elevation": "-30", "offwidth": "640", "offheight": "480"})
    ET.SubElement(vis, "quality", {"shadowsize": "2048"})
    for child in panda:
        if child.tag in ("default",):
            root.append(child)
    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", {"name": "grid", "type": "2d", "builtin": "checker", "rgb1": "0.82 0.8 0.76",
                                     "rgb2": "0.76 0.74 0.7", "width": "512", "height": "512"})
    ET.SubElement(asset, "material", {"name": "table", "texture": "grid", "texrepeat": "8 8", "reflectance": "0.05"})
    for a in objs.assets_xml(objects) + imported.assets_xml(objects):
        asset.append(a)
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", {"name": "key", "pos": "0.4 -0.6 1.6", "dir": "0 0.3 -1", "directional": "true"})
    ET.SubElement(world, "geom", {"name": "table", "type": "plane", "size": "1.2 1.2 0.05", "material": "table",
                                  "contype": "1", "conaffinity": "6", "condim": "3", "friction": "0.8 0.005 0.0001"})
    ET.SubElement(world, "camera", {"name": "scene", "pos": "1.25 0.0 0.85", "xyaxes": "0 1 0 -0.55 0 0.84",
                                    "fovy": "50"})
    ET.SubElement(world, "camera", {"name": "front_left", "pos": "0.9 0.75 0.7", "mode": "targetbody",
                                    "target": "link0"})
    for child in panda.find("worldbody"):
        world.append(child)
    for o in objects:
        world.append(imported.body_xml(o) if o.imported else objs.body_xml(o))
        anchor = objs.anchor_xml(o)
        if anchor is not None:
            world.append(anchor)
    equality = panda.find("equality")
    if equality is None:
        equality = ET.Element("equality")
    for o in objects:
        weld = objs.weld_xml(o)
        if weld is not None:
            equality.append(weld)
    if len(equality):
        root.append(equality)
    el = panda.find("actuator")
    if el is not None:
        root.append(el)
    sensor = ET.SubElement(root, "sensor")
    ET.SubElement(sensor, "framepos", {"name": "tcp_pos", "objtype": "site", "objname": "tcp"})
    ET.SubElement(sensor, "framequat", {"name": "tcp_quat", "objtype": "site", "objname": "tcp"})
    for j in ARM_JOINTS + FINGER_JOINTS:
        ET.SubElement(sensor, "jointpos", {"name": f"q_{j}", "joint": j})
    for o in objects:
        ET.SubElement(sensor, "framepos", {"name": f"{o.name}_pos", "objtype": "xbody", "objname": o.name})
        ET.SubElement(sensor, "framequat", {"name": f"{o.name}_quat", "objtype": "xbody", "objname": o.name})
        if o.movable:
            ET.SubElement(sensor, "framelinvel", {"name": f"{o.name}_linvel", "objtype": "xbody", "objname": o.name})
        if o.articulated:
            for b in imported.moving_bodies(o):
                ET.SubElement(sensor, "framepos", {"name": f"{b}_pos", "objtype": "xbody", "objname": b})
                ET.SubElement(sensor, "framequat", {"name": f"{b}_quat", "objtype": "xbody", "objname": b})
            ET.SubElement(sensor, "jointpos", {"name": f"{o.name}_hinge_q", "joint": imported.joint_name(o)})
            ET.SubElement(sensor, "jointvel", {"name": f"{o.name}_hinge_qd", "joint": imported.joint_name(o)})
            ET.SubElement(sensor, "framepos", {"name": f"{o.name}_knob_pos", "objtype": "site",
                                               "objname": imported.handle_site(o)})
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def scene_info(m: mujoco.MjModel, objects: tuple[objs.ObjectSpec, ...]) -> SceneInfo:
    """Index maps of a compiled scene (names -> addresses, once)."""
    def qadr(joint: str) -> int:
        return int(m.jnt_qposadr[m.joint(joint).id])

    free = np.array([qadr(f"{o.name}_joint") if o.movable else -1 for o in objects], np.int32)
    weld = np.array([qadr(f"{o.name}_joint") if objs.welded(o) else -1 for o in objects], np.int32)

    def mocap_body(o):
        return f"{o.name}_anchor" if objs.welded(o) else o.name

    mocap = np.array([-1 if o.movable else int(m.body_mocapid[m.body(mocap_body(o)).id]) for o in objects],
                     np.int32)
    hinges = {o.name: qadr(imported.joint_name(o)) for o in objects if o.articulated}
    sensors = {m.sensor(i).name: (int(m.sensor_adr[i]), int(m.sensor_dim[i])) for i in range(m.nsensor)}
    return SceneInfo(joints=_joint_frames(m, objects),
        objects=tuple(objects), nq=m.nq, nv=m.nv, nu=m.nu, nmocap=m.nmocap,
        arm_qadr=np.array([qadr(j) for j in ARM_JOINTS], np.int32),
        finger_qadr=np.array([qadr(j) for j in FINGER_JOINTS], np.int32),
        free_qadr=free, mocap_id=mocap, weld_qadr=weld, hinge_qadr=hinges, sensors=sensors, nsensordata=m.nsensordata,
        max_contact_points=_contact_cap(objects),
    )


def _joint_frames(m: mujoco.MjModel, objects) -> dict:
    """JointFrame of every imported articulated object, read at qpos0 with its base at the origin."""
    arts = [o for o in objects if o.imported and o.articulated]
    if not arts:
        return {}
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    out = {}
    for o in arts:
        j = m.joint(imported.joint_name(o)).id
        base = m.body(o.name).id
        R = d.xmat[base].reshape(3, 3)
        p0 = d.xpos[base]
        to_base = lambda v: R.T @ (v - p0)  # noqa: E731
        kind = "hinge" if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE else "slide"
        site = d.site_xpos[m.site(imported.handle_site(o)).id].copy()
        out[o.name] = JointFrame(kind=kind, anchor=to_base(d.xanchor[j].copy()), axis=R.T @ d.xaxis[j],
                                 handle=to_base(site), q0=float(m.qpos0[m.jnt_qposadr[j]]),
                                 handle_half=_handle_half(m, d, int(m.jnt_bodyid[j]), site, R))
    return out


def _handle_half(m: mujoco.MjModel, d: mujoco.MjData, body: int, site: np.ndarray, R_base: np.ndarray) -> np.ndarray:
    """Half extents [3] (m, base axes) of the bounding box of the geom that moves with `body` (or
    its subtree) and lies nearest the world point `site` (distance to its box; 0 inside)."""
    moving = {body} | {b for b in range(m.nbody) if _descends(m, b, body)}
    best, best_dist = np.zeros(3), np.inf
    for g in range(m.ngeom):
        if int(m.geom_bodyid[g]) not in moving:
            continue
        Rg = d.geom_xmat[g].reshape(3, 3)
        centre = d.geom_xpos[g] + Rg @ m.geom_aabb[g, :3]
        half_world = np.abs(Rg) @ m.geom_aabb[g, 3:]
        dist = np.linalg.norm(np.maximum(np.abs(site - centre) - half_world, 0.0))
        if dist < best_dist:
            best, best_dist = np.abs(R_base.T @ Rg) @ m.geom_aabb[g, 3:], dist
    return best


def _descends(m: mujoco.MjModel, b: int, ancestor: int) -> bool:
    while b > 0:
        b = int(m.body_parentid[b])
        if b == ancestor:
            return True
    return False


def cloud_spec(m: mujoco.MjModel, info: SceneInfo, samples_per_object: int = 1024,
               seed: int = 0) -> observation.CloudSpec:
    """The scene's point-cloud spec: geom surface samples of every object (imported rigid objects:
    their entry's samples.npy)."""
    return observation.CloudSpec.from_model(m, info.object_bodies(), samples_per_object=samples_per_object, seed=seed,
                                            surfaces=imported.cloud_surfaces(info.objects, samples_per_object, seed))


@functools.lru_cache(maxsize=32)
def build_scene(objects: tuple[objs.ObjectSpec, ...], model_name: str = "radar_scene"):
    """Compile a scene: returns (MjModel, SceneInfo, mjcf_text). Cached per object tuple."""
    xml = build_mjcf(objects, model_name)
    m = mujoco.MjModel.from_xml_string(xml)
    return m, scene_info(m, objects), xml
