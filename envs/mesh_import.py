"""Mesh -> catalog entry: the pipeline behind `radar-mjx objects import FILE.obj|.stl|.glb|.ply`.

Each step is a function with a typed result; `import_mesh` runs them in this order and
`write_entry` publishes the folder (layout and body frame: envs/catalog.py):

  load_mesh .. to_body_frame   load (one mesh), units -> metres, z up, repair, size check, body
                 frame: envs/mesh_repair.py's docstring lists each
  mass_props     mass, centre of mass, inertia (diagonal in the body frame) from density or --mass-kg
  analyse        top-down / bottom-up heightmaps: cavity (container), flat top (surface), bottom patch
  plan_foot      the resting foot (the cup lesson: a convex mesh resting on a plane chattered on MJX,
                 a box does not): a box 2 mm thick, bottom at z = 0, centred at (0, 0) in xy, inside
                 the bottom contact patch; the mesh and its parts are lifted FOOT_GAP_M = 0.5 mm so
                 only the foot touches the table. foot_half_m = its half-sizes; its centre is
                 (0, 0, foot_half_m[2]).
  decompose      coacd convex parts (<= --max-parts), each cut to MJX's vertex limit MAX_PART_VERTICES
  surface_samples  [N, 6] float32: points (m) and outward normals, seeded
  guess          affordance tags and shape class when not given (reported as guesses)

Errors are MeshImportError: one line naming the file (or the flag) and the problem.

The steps live in envs/mesh_repair.py (load_mesh .. to_body_frame), envs/mesh_analysis.py
(mass_props, analyse, plan_foot, guesses) and envs/mesh_decompose.py (decompose, surface_samples);
this module runs them and writes the entry (write_entry, fill_mesh_entry, export_obj).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil

import numpy as np
import trimesh

from radar_mjx.envs import catalog, shape_descriptor
from radar_mjx.envs.mesh_analysis import analyse, guess_shape, guess_tags, mass_props, plan_foot
from radar_mjx.envs.mesh_decompose import MAX_PART_VERTICES, MAX_PARTS, decompose, surface_samples
from radar_mjx.envs.mesh_repair import (MeshImportError, check_size, choose_unit, load_mesh, orient, repair,
                                       resolve_up, to_body_frame)

IMPORTER_VERSION = 2               # 2: cavity from slices of the inner wall, tray by depth, unclear units refused
MAX_MOVABLE_MASS_KG = 3.0         # the Panda's payload
FOOT_GAP_M = 0.0005               # with a foot, the mesh and its parts are lifted this far (plan_foot)


@dataclasses.dataclass(frozen=True)
class ImportOptions:
    """What the user chose (None / "" / "auto" = guess). Units: metres, kg, kg/m^3."""

    name: str
    unit: str = "auto"
    scale: float = 1.0
    up: str = "auto"                # auto (glTF: y, its spec; other formats: z) | z | y
    yaw_align: bool = True
    density: float | None = None
    mass_kg: float | None = None
    tags: tuple[str, ...] | None = None
    shape: str = ""
    label: str = ""
    role: str = "movable"
    friction: float = 1.0
    fill_holes: str = "small"       # small | all | none
    foot: str = "auto"              # auto | off
    coacd_threshold: float = 0.05
    max_parts: int = MAX_PARTS
    effort: str = "full"            # full (CoACD's defaults) | fast (lighter tree search, ~4x quicker)
    num_samples: int = 2048
    seed: int = 0


@dataclasses.dataclass
class ImportResult:
    """An entry ready to write: the CatalogObject, the meshes and samples for its folder, and the
    report (checks done, guesses made) printed by the CLI."""

    entry: catalog.CatalogObject
    visual: trimesh.Trimesh
    parts: tuple[trimesh.Trimesh, ...]
    samples: np.ndarray
    report: dict


# ----------------------------------------------------------------------------------------- main


def file_sha256(path: str) -> str:
    """Hex sha256 of a (small) source file, for the entry's provenance."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def import_mesh(path: str, opt: ImportOptions) -> ImportResult:
    """Run the pipeline on one mesh file; nothing is written (see `write_entry`)."""
    raw = load_mesh(path)
    unit = choose_unit(path, raw.extents, opt.unit, opt.scale)
    scaled = raw.copy()
    scaled.apply_scale(unit.factor)
    repaired, rep = repair(scaled, path, opt.fill_holes)
    up = resolve_up(path, opt.up)
    oriented, yaw_deg = orient(repaired, up, opt.yaw_align)
    check_size(path, oriented.extents, unit, opt.tags)
    body, _ = to_body_frame(oriented)
    mp = mass_props(body, opt.density, opt.mass_kg)
    if opt.role == "movable" and mp.mass_kg > MAX_MOVABLE_MASS_KG:
        flag = "--mass-kg" if opt.mass_kg else "--density"
        raise MeshImportError(flag, f"{os.path.basename(path)} would weigh {mp.mass_kg:.3g} kg (volume "
                                    f"{mp.volume_m3 * 1e6:.4g} cm^3 at {mp.density:.4g} kg/m^3), over the Panda's "
                                    f"{MAX_MOVABLE_MASS_KG:g} kg payload; lower {flag} or import it as --role fixture")
    an = analyse(body)
    foot, foot_why = plan_foot(an, mp.com_m, opt.role, opt.foot)
    lift = FOOT_GAP_M if foot else 0.0
    if lift:
        body.apply_translation([0, 0, lift])
        mp = dataclasses.replace(mp, com_m=(mp.com_m[0], mp.com_m[1], mp.com_m[2] + lift))
        if an.container is not None:
            c = an.container
            an = dataclasses.replace(an, container=catalog.Container(c.inner_half_m, round(c.floor_z_m + lift, 5),
                                                                     round(c.rim_z_m + lift, 5)))
    parts = decompose(body, path, opt.coacd_threshold, opt.max_parts, opt.seed, opt.effort)
    samples = surface_samples(body, opt.num_samples, opt.seed)
    size = tuple(float(v) for v in (body.extents[0], body.extents[1], body.bounds[1, 2]))

    guessed = []
    if opt.tags is None:
        tags, tag_why = guess_tags(size, an, mp.mass_kg, opt.role, foot is not None)
        guessed.append("tags")
    else:
        tags, tag_why = opt.tags, {}
    if "container" in tags and an.container is None:
        raise MeshImportError("--tags container", f"{os.path.basename(path)} has no cavity open at the top that the "
                                                  "importer can measure (inner floor and rim); drop the tag")
    if opt.shape:
        shape, shape_why = opt.shape, "given"
    else:
        shape, shape_why = guess_shape(size, an, samples)
        guessed.append("shape")
    label = opt.label or opt.name.replace("_", " ")
    grasp = float(min(size[:2])) if "graspable" in tags else 0.0
    desc = shape_descriptor.descriptor(samples[:, :3], samples[:, 3:])
    entry = catalog.CatalogObject(
        name=opt.name, label=label, shape=shape, role=opt.role, tags=tuple(tags),
        size_m=tuple(round(v, 6) for v in size), mass_kg=round(mp.mass_kg, 6),
        com_m=tuple(round(v, 6) for v in mp.com_m), inertia_kgm2=tuple(float(f"{v:.6g}") for v in mp.inertia_kgm2),
        friction=opt.friction, grasp_width_m=round(grasp, 6), foot_half_m=foot,
        collision_meshes=tuple(f"collision_{i}.obj" for i in range(len(parts.meshes))),
        descriptor=tuple(float(f"{v:.6g}") for v in desc),
        container=an.container if "container" in tags else None,
        source={"file": os.path.basename(path), "sha256": file_sha256(path), "unit": unit.unit,
                "scale": float(opt.scale), "up": up, "yaw_deg": round(yaw_deg, 4), "density_kg_m3": round(mp.density, 4),
                "coacd_threshold": float(opt.coacd_threshold), "coacd_effort": opt.effort, "guessed": guessed, "importer_version": IMPORTER_VERSION})
    entry.check(f"{opt.name}/{catalog.ENTRY_FILE}")
    report = {
        "unit": {"unit": unit.unit, "guessed": unit.guessed, "also_plausible": list(unit.alternatives),
                 "factor_to_m": unit.factor,
                 "note": (f"guessed {unit.unit}: the only unit that makes it a plausible object "
                          f"({size[0] * 100:.3g} x {size[1] * 100:.3g} x {size[2] * 100:.3g} cm); --unit overrides")
                 if unit.guessed else f"{unit.unit} (--unit)"},
        "size_cm": [round(v * 100, 2) for v in size], "up": up, "yaw_deg": round(yaw_deg, 2),
        "repair": dataclasses.asdict(rep),
        "mass": {"kg": round(mp.mass_kg, 5), "volume_cm3": round(mp.volume_m3 * 1e6, 3), "density_kg_m3": round(mp.density, 2),
                 "inertia_offdiag_ratio": round(mp.offdiag_ratio, 4)},
        "foot": foot_why,
        "parts": {"count": len(parts.meshes), "vertices": list(parts.vertex_counts), "simplified": parts.simplified,
                  "limit": MAX_PART_VERTICES, "volume_ratio": round(parts.volume_ratio, 3)},
        "solidity": round(an.solidity, 3),
        "tags": {"value": list(tags), "guessed": "tags" in guessed, "why": tag_why},
        "shape": {"value": shape, "guessed": "shape" in guessed, "why": shape_why},
    }
    if an.container is not None:
        report["container"] = dataclasses.asdict(an.container)
    if mp.offdiag_ratio > 0.1:
        report.setdefault("warnings", []).append(
            f"inertia has off-diagonal terms {mp.offdiag_ratio:.0%} of the largest diagonal one: the stored principal "
            "diagonal is an approximation")
    if foot is None and opt.role == "movable":
        report.setdefault("warnings", []).append(f"no resting foot: {foot_why}")
    return ImportResult(entry, body, parts.meshes, samples, report)


def export_obj(mesh: trimesh.Trimesh, path: str) -> None:
    """`mesh` as a .obj of vertices and faces only (no normals, colours or texture)."""
    with open(path, "w") as f:
        f.write(trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_color=False, include_texture=False,
                                                header=None))


def write_entry(entry: catalog.CatalogObject, catalog_dir: str, overwrite: bool, fill, check=None) -> str:
    """Publish an entry folder atomically: `fill(tmp)` writes the files into a temporary folder,
    `catalog.save` + `catalog.load` check it, `check(tmp)` (optional) may raise to abort, then the
    folder is renamed to `<catalog_dir>/<name>` (an existing one is replaced only with `overwrite`).
    Returns the final folder. On any error the temporary folder is removed and nothing changes."""
    final = os.path.join(catalog_dir, entry.name)
    if os.path.exists(final) and not overwrite:
        raise MeshImportError("--name", f"{entry.name!r} already exists in {catalog_dir} (pass --overwrite to replace it)")
    os.makedirs(catalog_dir, exist_ok=True)
    tmp = os.path.join(catalog_dir, f".{entry.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    try:
        fill(tmp)
        try:
            catalog.save(entry, tmp)
            catalog.load(tmp)
        except catalog.CatalogError as e:
            raise MeshImportError(entry.name, f"the entry does not pass the catalog's checks: {e.field}: {e.problem}") from None
        if check is not None:
            check(tmp)
        for name in os.listdir(tmp):
            with open(os.path.join(tmp, name), "rb") as f:
                os.fsync(f.fileno())
        old = None
        if os.path.exists(final):
            old = os.path.join(catalog_dir, f".{entry.name}.old-{os.getpid()}")
            os.replace(final, old)
        os.replace(tmp, final)
        if old:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def fill_mesh_entry(result: ImportResult):
    """A `write_entry` filler that writes the visual mesh, the parts and the samples."""
    def fill(folder: str) -> None:
        export_obj(result.visual, os.path.join(folder, result.entry.visual_mesh))
        for name, part in zip(result.entry.collision_meshes, result.parts):
            export_obj(part, os.path.join(folder, name))
        np.save(os.path.join(folder, result.entry.samples), result.samples)
    return fill
