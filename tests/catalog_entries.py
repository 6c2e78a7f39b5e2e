"""Catalog entries for tests, made from trimesh primitives (a uniquely named helper module).

`make_entry` writes what `radar-mjx objects import` would (envs/catalog.py's layout) for a primitive
mesh: the mesh as visual.obj, its convex hull as the single collision part, surface samples from
trimesh.sample, mass properties from a density, and `catalog.save`. `drawer_entry` adds an
articulated cabinet with a sliding drawer (MJCF) for open/close.
"""

from __future__ import annotations

import os

import numpy as np
import trimesh

from radar_mjx.envs import catalog, shapes


def _to_body_frame(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Origin on the centre of the bottom face of the bounding box, z up."""
    lo, hi = mesh.bounds
    m = mesh.copy()
    m.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return m


def make_entry(root, name: str, mesh: trimesh.Trimesh, *, shape: str, tags=("graspable",), role: str = "movable",
               density: float = 400.0, container: catalog.Container | None = None, label: str | None = None,
               foot: bool = False, friction: float = 1.0) -> str:
    """Write catalog entry `name` under `root` (returns its folder)."""
    folder = os.path.join(os.fspath(root), name)
    os.makedirs(folder, exist_ok=True)
    mesh = _to_body_frame(mesh)
    mesh.export(os.path.join(folder, "visual.obj"))
    hull = mesh.convex_hull
    hull.export(os.path.join(folder, "collision_0.obj"))
    pts, face = trimesh.sample.sample_surface(mesh, 2048, seed=0)
    samples = np.concatenate([pts, mesh.face_normals[face]], 1).astype(np.float32)
    np.save(os.path.join(folder, "samples.npy"), samples)
    size = tuple(float(x) for x in mesh.extents)
    solid = hull.copy()
    solid.density = density
    mp = solid.mass_properties
    inertia = tuple(float(max(x, 1e-7)) for x in np.diag(mp.inertia))
    half_min = min(size[:2]) / 2
    entry = catalog.CatalogObject(
        name=name, label=label or name, shape=shape, role=role, tags=tuple(tags), size_m=size,
        mass_kg=float(mp.mass), com_m=tuple(float(x) for x in mp.center_mass), inertia_kgm2=inertia,
        friction=friction, grasp_width_m=min(size[:2]) if "graspable" in tags else 0.0,
        foot_half_m=(0.6 * half_min, 0.6 * half_min, 0.001) if foot else None,
        collision_meshes=("collision_0.obj",), descriptor=tuple(float(x) for x in shapes.descriptor(pts)),
        container=container,
        source={"file": f"trimesh primitive {shape}", "unit": "m", "scale": 1.0})
    catalog.save(entry, folder)
    return folder


def can_entry(root) -> str:
    """A 5.6 cm x 9 cm can (16-sided cylinder, 32 hull vertices) with a box foot: graspable, pushable."""
    return make_entry(root, "can", trimesh.creation.cylinder(radius=0.028, height=0.09, sections=16),
                      shape="cylinder", tags=("graspable", "pushable"), foot=True)


def brick_entry(root) -> str:
    """A 12 x 4.5 x 4 cm brick: graspable across its 4.5 cm side, a flat top."""
    return make_entry(root, "brick", trimesh.creation.box(extents=(0.12, 0.045, 0.04)), shape="cuboid",
                      tags=("graspable", "surface"))


def bin_entry(root) -> str:
    """A fixed 16 x 16 x 5 cm bin: a floor and four walls, each a convex box part; "in" inside its walls."""
    folder = os.path.join(os.fspath(root), "bin")
    os.makedirs(folder, exist_ok=True)
    h, t, w = 0.07, 0.01, 0.05
    parts = [((2 * (h + t), 2 * (h + t), t), (0, 0, t / 2))]
    parts += [((t, 2 * (h + t), w), (sx * (h + t / 2), 0, w / 2)) for sx in (-1, 1)]
    parts += [((2 * h, t, w), (0, sy * (h + t / 2), w / 2)) for sy in (-1, 1)]
    meshes = []
    for i, (ext, pos) in enumerate(parts):
        m = trimesh.creation.box(extents=ext)
        m.apply_translation(pos)
        m.export(os.path.join(folder, f"collision_{i}.obj"))
        meshes.append(m)
    visual = trimesh.util.concatenate(meshes)
    visual.export(os.path.join(folder, "visual.obj"))
    pts, face = trimesh.sample.sample_surface(visual, 2048, seed=0)
    np.save(os.path.join(folder, "samples.npy"), np.concatenate([pts, visual.face_normals[face]], 1).astype(np.float32))
    entry = catalog.CatalogObject(
        name="bin", label="bin", shape="bin", role="fixture", tags=("container",), size_m=(0.16, 0.16, w),
        mass_kg=1.0, com_m=(0.0, 0.0, 0.02), inertia_kgm2=(0.004, 0.004, 0.004),
        collision_meshes=tuple(f"collision_{i}.obj" for i in range(len(parts))),
        container=catalog.Container(inner_half_m=(h, h), floor_z_m=t, rim_z_m=w),
        source={"file": "tests/catalog_entries.py", "unit": "m", "scale": 1.0})
    catalog.save(entry, folder)
    return folder


DRAWER_MJCF = """<mujoco>
  <worldbody>
    <body name="cabinet">
      <inertial pos="0 0 0.035" mass="3" diaginertia="0.02 0.02 0.02"/>
      <geom name="bottom" type="box" size="0.09 0.08 0.005" pos="0 0 0.005"/>
      <geom name="top" type="box" size="0.08 0.08 0.005" pos="0.01 0 0.065"/>
      <geom name="left" type="box" size="0.09 0.005 0.025" pos="0 0.075 0.035"/>
      <geom name="right" type="box" size="0.09 0.005 0.025" pos="0 -0.075 0.035"/>
      <geom name="back" type="box" size="0.005 0.07 0.025" pos="0.085 0 0.035"/>
      <body name="drawer" pos="0 0 0.012">
        <joint name="slide" type="slide" axis="-1 0 0" range="0 0.08" damping="4" armature="0.2"/>
        <geom name="tray" type="box" size="0.07 0.065 0.004" pos="0 0 0.004" mass="0.2"/>
        <geom name="front" type="box" size="0.005 0.07 0.02" pos="-0.075 0 0.023" mass="0.1"/>
        <geom name="stalk" type="box" size="0.012 0.006 0.006" pos="-0.092 0 0.023" mass="0.005"/>
        <geom name="knob" type="box" size="0.012 0.012 0.012" pos="-0.115 0 0.023" mass="0.01"/>
        <site name="handle" pos="-0.115 0 0.023" size="0.005"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def drawer_entry(root) -> str:
    """An articulated 18 x 16 x 7 cm cabinet whose drawer slides out 8 cm along -x, towards the robot
    (a 2.4 cm knob 3.5 cm above the table, handle site 'handle')."""
    folder = os.path.join(os.fspath(root), "cabinet")
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "cabinet.xml"), "w") as f:
        f.write(DRAWER_MJCF)
    box = trimesh.creation.box(extents=(0.18, 0.16, 0.07))
    box.apply_translation([0, 0, 0.035])
    box.export(os.path.join(folder, "visual.obj"))
    pts, face = trimesh.sample.sample_surface(box, 512, seed=0)
    np.save(os.path.join(folder, "samples.npy"), np.concatenate([pts, box.face_normals[face]], 1).astype(np.float32))
    entry = catalog.CatalogObject(
        name="cabinet", label="cabinet", shape="cabinet", role="articulated", tags=("lid",),
        size_m=(0.22, 0.16, 0.07), mass_kg=3.0, com_m=(0.0, 0.0, 0.035), inertia_kgm2=(0.02, 0.02, 0.02),
        articulation=catalog.Articulation(mjcf="cabinet.xml", joint="slide", kind="slide", range=(0.0, 0.08),
                                          closed=0.0, open=0.07, tolerance=0.01, handle_site="handle"),
        source={"file": "tests/envs/catalog_entries.py", "unit": "m", "scale": 1.0})
    catalog.save(entry, folder)
    return folder
