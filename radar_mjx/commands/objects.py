"""`radar-mjx objects import|list|show`: the object catalog (imported meshes and articulated MJCF).

    radar-mjx objects import examples/objects/mug.obj --name mug --unit m
    radar-mjx objects import scan.stl --name bunny --unit mm --density 400 --tags graspable,pushable
    radar-mjx objects import examples/objects/drawer.xml --name drawer --joint drawer_slide --handle drawer_handle_site
    radar-mjx objects list
    radar-mjx objects show mug

`import` checks units (an unclear guess is refused: pass --unit) and size, repairs or refuses the mesh, decomposes it into convex parts
(CoACD), computes mass and inertia, adds a resting foot, samples the surface, guesses tags and
shape class when not given, checks the object on MJX (put_model) and at rest on MuJoCo C, and
writes `<catalog>/<name>/` atomically (see envs/catalog.py for the layout). Entries land in
--out, default: the first folder of $RADAR_MJX_OBJECTS, else ./objects.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Annotated, Literal, Union

import tyro

from radar_mjx.errors import UsageError

MESH_SUFFIXES = (".obj", ".stl", ".glb", ".gltf", ".ply", ".off")


def _default_out() -> str:
    from radar_mjx.envs import catalog

    return catalog.catalog_dirs()[0]


@dataclasses.dataclass(frozen=True)
class ImportConfig:
    """Import a mesh (.obj .stl .glb .gltf .ply .off) or an articulated MJCF (.xml) as a catalog entry."""

    file: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="FILE")]
    """The mesh or MJCF file."""
    name: str
    """Catalog id: lower-case letters, digits, underscores (e.g. mug, red_bowl)."""
    unit: Literal["auto", "mm", "cm", "m"] = "auto"
    """Length unit of the file; auto guesses it from the bounding box (glTF: metres) and refuses (exit 2) when
    the guess is cm or mm and another unit would make a plausible object too."""
    scale: float = 1.0
    """Extra scale factor applied after the unit."""
    up: Literal["auto", "z", "y"] = "auto"
    """The file's up axis (y: rotated to z up); auto: y for .glb/.gltf (their spec), else z."""
    yaw_align: bool = True
    """Turn the footprint's long side onto x (tight bounding box; the narrow side is the grasp side)."""
    density: float | None = None
    """Density in kg/m^3 (default 700); or give --mass-kg."""
    mass_kg: float | None = None
    """Total mass in kg (uniform density)."""
    tags: str = "auto"
    """Affordances, comma-separated (graspable, container, surface, lid, pushable), `auto` to guess, `none`."""
    shape: str = ""
    """Shape class for grounding and retrieval (e.g. mug, bowl, cuboid); empty: guessed."""
    label: str = ""
    """Noun used in prompts (default: the name with spaces)."""
    role: Literal["movable", "fixture"] = "movable"
    """movable (free body) or fixture (placed, never moves); MJCF files are articulated."""
    friction: float = 1.0
    """Sliding friction coefficient."""
    out: str = ""
    """Catalog folder (default: first of $RADAR_MJX_OBJECTS, else ./objects)."""
    overwrite: bool = False
    """Replace an entry of the same name in --out."""
    fill_holes: Literal["small", "all", "none"] = "small"
    """Repair: small = missing triangles/quads and holes under 25 % of the object's size; all; none."""
    foot: Literal["auto", "off"] = "auto"
    """Add a thin box foot under a flat bottom (MJX rests boxes still; convex meshes chatter)."""
    coacd_threshold: float = 0.05
    """CoACD concavity threshold (0.01-1; lower: more, tighter parts)."""
    max_parts: int = 16
    """Most convex collision parts (1-16)."""
    effort: Literal["full", "fast"] = "full"
    """Decomposition search: full (CoACD's defaults) or fast (~4x quicker, slightly looser parts)."""
    samples: int = 2048
    """Surface samples stored for point clouds."""
    seed: int = 0
    """Seed of the decomposition and the surface samples."""
    mjx_step: Literal["auto", "on", "off"] = "auto"
    """Also run the rest check on MJX: auto = when JAX sees a GPU/TPU (on a CPU it takes about a minute)."""
    joint: str = ""
    """MJCF only: the hinge or slide joint of the moving part."""
    handle: str = ""
    """MJCF only: the site the gripper pulls or pushes."""
    closed: float | None = None
    """MJCF only: closed set point (rad or m; default: the range end nearest 0)."""
    open: float | None = None
    """MJCF only: open set point (default: the other range end)."""
    tolerance: float | None = None
    """MJCF only: how near a set point counts (default 0.1 rad / 0.01 m)."""

    @property
    def is_mjcf(self) -> bool:
        return os.path.splitext(self.file)[1].lower() == ".xml"

    def catalog_dir(self) -> str:
        return self.out or _default_out()

    def tag_tuple(self) -> tuple[str, ...] | None:
        if self.tags.strip().lower() == "auto":
            return None
        if self.tags.strip().lower() in ("", "none"):
            return ()
        return tuple(t.strip() for t in self.tags.split(",") if t.strip())

    def validate(self) -> None:
        from radar_mjx.envs import catalog

        ext = os.path.splitext(self.file)[1].lower()
        if ext not in MESH_SUFFIXES + (".xml",):
            raise UsageError(f"{self.file}: unsupported file type {ext or '(none)'!r}; give a mesh "
                             f"({', '.join(MESH_SUFFIXES)}) or an MJCF .xml")
        if not os.path.isfile(self.file):
            raise UsageError(f"{self.file}: no such file")
        if not catalog._NAME.match(self.name):
            raise UsageError(f"--name: {self.name!r} is not a lower-case identifier (a-z, 0-9, _; <= 40 chars, "
                             "starting with a letter)")
        tags = self.tag_tuple()
        for t in tags or ():
            if t not in catalog.AFFORDANCES:
                raise UsageError(f"--tags: unknown affordance {t!r}; known: {', '.join(catalog.AFFORDANCES)}")
        if self.density is not None and self.mass_kg is not None:
            raise UsageError("--density and --mass-kg: give one of them")
        for flag, v in (("--density", self.density), ("--mass-kg", self.mass_kg)):
            if v is not None and not v > 0:
                raise UsageError(f"{flag} must be > 0, got {v}")
        if not self.scale > 0:
            raise UsageError(f"--scale must be > 0, got {self.scale}")
        if not self.friction > 0:
            raise UsageError(f"--friction must be > 0, got {self.friction}")
        if not 1 <= self.max_parts <= 16:
            raise UsageError(f"--max-parts must be 1-16, got {self.max_parts}")
        if not 0.01 <= self.coacd_threshold <= 1:
            raise UsageError(f"--coacd-threshold must be 0.01-1, got {self.coacd_threshold}")
        if not 64 <= self.samples <= 100_000:
            raise UsageError(f"--samples must be 64-100000, got {self.samples}")
        if self.shape and not catalog._NAME.match(self.shape.replace(" ", "_")):
            raise UsageError(f"--shape: {self.shape!r} is not a lower-case word")
        if self.is_mjcf:
            if not self.joint:
                raise UsageError("--joint: an MJCF object needs the name of its hinge or slide joint")
            if not self.handle:
                raise UsageError("--handle: an MJCF object needs the name of its handle site")
        else:
            for flag, v in (("--joint", self.joint), ("--handle", self.handle), ("--closed", self.closed),
                            ("--open", self.open), ("--tolerance", self.tolerance)):
                if v not in ("", None):
                    raise UsageError(f"{flag} is for articulated MJCF (.xml) files, not meshes")
        final = os.path.join(self.catalog_dir(), self.name)
        if os.path.exists(final) and not self.overwrite:
            raise UsageError(f"--name: {self.name!r} already exists in {self.catalog_dir()} (pass --overwrite to replace it)")


@dataclasses.dataclass(frozen=True)
class ListConfig:
    """List the catalog entries of every catalog folder (or of --dir)."""

    dir: str = ""
    """Only this catalog folder."""


@dataclasses.dataclass(frozen=True)
class ShowConfig:
    """Show one entry: its fields, files, checks and guesses."""

    name: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="NAME")]
    dir: str = ""
    """Look only in this catalog folder (default: the search path)."""


ObjectsConfig = Union[
    Annotated[ImportConfig, tyro.conf.subcommand("import")],
    Annotated[ListConfig, tyro.conf.subcommand("list")],
    Annotated[ShowConfig, tyro.conf.subcommand("show")],
]


def _print_report(report: dict) -> None:
    for k, v in report.items():
        print(f"  {k}: {v}")


def _mjx_step(choice: str) -> bool:
    if choice != "auto":
        return choice == "on"
    import jax

    return jax.default_backend() != "cpu"


def _run_import(cfg: ImportConfig) -> dict:
    from radar_mjx.envs import mesh_import, mjx_checks

    out_dir = cfg.catalog_dir()
    try:
        if cfg.is_mjcf:
            from radar_mjx.envs import mjcf_import

            opt = mjcf_import.MjcfOptions(name=cfg.name, joint=cfg.joint, handle=cfg.handle, closed=cfg.closed,
                                          open=cfg.open, tolerance=cfg.tolerance, tags=cfg.tag_tuple() or (),
                                          shape=cfg.shape, label=cfg.label, num_samples=cfg.samples, seed=cfg.seed)
            result = mjcf_import.import_mjcf(cfg.file, opt)
            checks: dict = {}

            def check(folder):
                checks.update(mjcf_import.check_entry(result, folder))

            folder = mesh_import.write_entry(result.entry, out_dir, cfg.overwrite, mjcf_import.fill_entry(result), check)
        else:
            opt = mesh_import.ImportOptions(
                name=cfg.name, unit=cfg.unit, scale=cfg.scale, up=cfg.up, yaw_align=cfg.yaw_align,
                density=cfg.density, mass_kg=cfg.mass_kg, tags=cfg.tag_tuple(), shape=cfg.shape.replace(" ", "_"),
                label=cfg.label, role=cfg.role, friction=cfg.friction, fill_holes=cfg.fill_holes, foot=cfg.foot,
                coacd_threshold=cfg.coacd_threshold, max_parts=cfg.max_parts, effort=cfg.effort, num_samples=cfg.samples,
                seed=cfg.seed)
            result = mesh_import.import_mesh(cfg.file, opt)
            checks = {}

            def check(folder):
                checks.update(mjx_checks.check_mesh_entry(result.entry, folder, _mjx_step(cfg.mjx_step)))

            folder = mesh_import.write_entry(result.entry, out_dir, cfg.overwrite, mesh_import.fill_mesh_entry(result),
                                             check)
    except mesh_import.MeshImportError as e:
        raise UsageError(str(e)) from None
    except mjx_checks.CheckError as e:
        raise UsageError(f"{cfg.file}: {e}") from None
    e = result.entry
    print(f"imported {e.name} ({e.label}) -> {folder}")
    _print_report({**result.report, "checks": checks})
    return {"name": e.name, "folder": folder, "role": e.role, "shape": e.shape, "tags": list(e.tags),
            "guessed": e.source.get("guessed", []), "size_m": list(e.size_m), "mass_kg": e.mass_kg,
            "parts": len(e.collision_meshes), "foot_half_m": list(e.foot_half_m) if e.foot_half_m else None,
            "container": dataclasses.asdict(e.container) if e.container else None,
            "articulation": dataclasses.asdict(e.articulation) if e.articulation else None,
            "checks": checks, "report": result.report}


def _entries(dirs: list[str]):
    from radar_mjx.envs import catalog

    seen = {}
    for d in dirs:
        if not os.path.isdir(d):
            continue
        for name in sorted(os.listdir(d)):
            folder = os.path.join(d, name)
            if name.startswith(".") or not os.path.isfile(os.path.join(folder, catalog.ENTRY_FILE)):
                continue
            try:
                entry = catalog.load(folder)
                yield name, folder, entry, None, seen.get(name)
            except catalog.CatalogError as err:
                yield name, folder, None, str(err), seen.get(name)
            seen.setdefault(name, folder)


def _run_list(cfg: ListConfig) -> dict:
    from radar_mjx.envs import catalog

    dirs = [cfg.dir] if cfg.dir else catalog.catalog_dirs()
    names, errors = [], 0
    for name, folder, entry, err, shadow in _entries(dirs):
        note = f"  (shadowed by {shadow})" if shadow else ""
        if err:
            errors += 1
            print(f"{name:<20} ERROR {err}{note}")
            continue
        names.append(name)
        size = " x ".join(f"{v * 100:.3g}" for v in entry.size_m)
        print(f"{name:<20} {entry.role:<11} {entry.shape:<10} {','.join(entry.tags) or '-':<28} {size} cm  "
              f"{entry.mass_kg:.3g} kg  {folder}{note}")
    return {"objects": names, "count": len(names), "errors": errors, "dirs": dirs}


def _run_show(cfg: ShowConfig) -> dict:
    import numpy as np

    from radar_mjx.envs import catalog

    if cfg.dir:
        folder = os.path.join(cfg.dir, cfg.name)
        if not os.path.isfile(os.path.join(folder, catalog.ENTRY_FILE)):
            raise UsageError(f"{cfg.name}: no catalog entry in {cfg.dir}")
    else:
        try:
            folder = catalog.find(cfg.name)
        except KeyError as err:
            raise UsageError(str(err.args[0])) from None
    try:
        e = catalog.load(folder)
    except catalog.CatalogError as err:
        raise UsageError(str(err)) from None
    samples = np.load(os.path.join(folder, e.samples), mmap_mode="r")
    print(f"{e.name}: {e.label} ({e.shape}, {e.role}) in {folder}")
    print(f"  tags        {', '.join(e.tags) or '-'}   (guessed: {', '.join(e.source.get('guessed', [])) or 'none'})")
    print(f"  size        {' x '.join(f'{v * 100:.3g}' for v in e.size_m)} cm, {e.mass_kg:.4g} kg, "
          f"COM {tuple(round(v * 100, 2) for v in e.com_m)} cm, friction {e.friction:g}")
    print(f"  inertia     {e.inertia_kgm2} kg m^2 (about the COM)")
    if e.grasp_width_m:
        print(f"  grasp       {e.grasp_width_m * 100:.3g} cm across the narrow side")
    print(f"  foot        {('box half ' + str(e.foot_half_m) + ' m, centre (0, 0, ' + str(e.foot_half_m[2]) + ')') if e.foot_half_m else 'none'}")
    if e.collision_meshes:
        print(f"  collision   {len(e.collision_meshes)} convex parts: {', '.join(e.collision_meshes)}")
    if e.container:
        print(f"  container   inner half {e.container.inner_half_m} m, floor z {e.container.floor_z_m}, "
              f"rim z {e.container.rim_z_m}")
    if e.articulation:
        a = e.articulation
        print(f"  articulated {a.kind} joint {a.joint} range {a.range}, closed {a.closed}, open {a.open} "
              f"(+-{a.tolerance}), handle site {a.handle_site}, MJCF {a.mjcf}")
    print(f"  samples     {e.samples} {tuple(samples.shape)}; descriptor {len(e.descriptor)} values")
    print(f"  source      {e.source}")
    preview = os.path.join(folder, "preview.xml")
    if os.path.isfile(preview):
        print(f"  preview     python -m mujoco.viewer --mjcf={preview}")
    d = dataclasses.asdict(e)
    d["folder"] = folder
    d["samples_shape"] = list(samples.shape)
    return d


def run(cfg) -> dict:
    if isinstance(cfg, ImportConfig):
        return _run_import(cfg)
    if isinstance(cfg, ListConfig):
        return _run_list(cfg)
    return _run_show(cfg)
