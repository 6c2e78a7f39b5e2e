"""Scene checks that need the objects' geometry: what a scene file asks for that cannot work is refused
when the file is read (envs/scene_file.py turns a Problem into its one-line SceneError), so no command
writes anything for it.

  reach_problem      an origin range (or fixed spot) farther from the robot's base than REACH_RADIUS_M
  fixed_problem      two fixed placements (single-valued x_m and y_m) whose footprints overlap, or come
                     closer than FIXED_MARGIN_M, at any yaw their ranges allow
  spawn_problem      spawn ranges so tight that the spawner (envs/spawn.py) would often find no layout:
                     over SPAWN_DRAWS seeded draws of its own constraints, the chance that all N_TRY
                     candidates of a world fail must stay under MAX_WORLD_MISS (a world without a valid
                     layout spawns its objects inside each other)
  container_problem  open proposal: a container (not a distractor) that holds none of the scene's
                     graspable objects, so no proposed task could use it (compose.step_problem says why)

Footprints are the objects' real outlines from above (objects.ObjectSpec.footprint_half: the built-in
sizes, an imported entry's bounding box), turned by the placement's yaw. Frames: world, metres, radians.

Reach model (derived from the Panda's kinematics, envs/assets/panda.xml, with the project's IK,
envs/ik.py): the TCP pointing straight down, at every yaw, was reached from the home posture out to
0.80-0.83 m from the base axis at heights 0.02-0.20 m and 0.78-0.81 m at 0.30 m, for azimuths 0-90 deg
(tests/envs/test_scene_check.py repeats this at REACH_RADIUS_M and beyond). REACH_RADIUS_M = 0.78 m
keeps every spawn origin inside that; the rectangle REACH_X x REACH_Y of envs/scene_file.py still
applies (its corners, 0.85 m out, are cut off by the radius). The table (a 2.4 m square plane around
the base) extends beyond the reach everywhere, so an object in reach is on the table.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from radar_mjx.envs import compose
from radar_mjx.envs import objects as objs
from radar_mjx.envs.tasks import Placement, Subtask, TaskSpec

REACH_RADIUS_M = 0.78        # farthest spawn origin from the base axis (see the module docstring)
FIXED_MARGIN_M = 0.005       # fixed placements keep at least this much between footprints
YAW_SAMPLES = 73             # yaws tried per fixed placement with a yaw range (5 deg steps over a full turn)
SPAWN_DRAWS = 4096           # seeded candidate draws that estimate how often the spawn constraints hold
MAX_WORLD_MISS = 0.01        # refuse when more than 1 % of worlds would find no valid layout


@dataclasses.dataclass(frozen=True)
class Problem:
    """What cannot work: `index` of the object (file order) and its `key` the message points at, and one line."""

    index: int
    key: str
    text: str


def reach_problem(p: Placement) -> str | None:
    """Why an absolute placement's origin range leaves the arm's reach (None if it does not)."""
    if p.relative_to:
        return None
    x = max(p.x, key=abs)
    y = max(p.y, key=abs)
    r = math.hypot(x, y)
    if r <= REACH_RADIUS_M:
        return None
    what = "the fixed spot" if p.fixed else "the spawn range's far corner"
    return (f"{what} ({x:.3g}, {y:.3g}) is {r:.2f} m from the robot's base; the arm reaches {REACH_RADIUS_M:g} m "
            "pointing down (envs/scene_check.py): bring x_m / y_m nearer")


# ------------------------------------------------------------------------------------ footprints


def outline(o: objs.ObjectSpec, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Footprint corners [..., 4, 2] (m, world, counter-clockwise) of `o` at xy [..., 2], yaw [...] (rad)."""
    hx, hy = o.footprint_half
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    return np.stack([xy[..., None, 0] + c * local[:, 0] - s * local[:, 1],
                     xy[..., None, 1] + s * local[:, 0] + c * local[:, 1]], -1)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance [...] of points p [..., 2] to segments a -> b [..., 2]."""
    d = b - a
    t = np.clip(np.sum((p - a) * d, -1) / np.maximum(np.sum(d * d, -1), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * d), axis=-1)


def gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed gap [...] (m) between convex polygons a, b [..., 4, 2] (counter-clockwise): their distance
    when apart, minus the depth of overlap (the shortest move that separates them) when they overlap."""
    axes = []
    for poly in (a, b):
        e = np.roll(poly, -1, -2) - poly
        axes.append(np.stack([e[..., 1], -e[..., 0]], -1) / np.linalg.norm(e, axis=-1, keepdims=True))
    n = np.concatenate(axes, -2)                                      # [..., 8, 2] edge normals
    pa, pb = np.einsum("...ij,...kj->...ki", a, n), np.einsum("...ij,...kj->...ki", b, n)   # [..., 8, 4]
    sep = np.maximum(pb.min(-1) - pa.max(-1), pa.min(-1) - pb.max(-1)).max(-1)
    dist = np.full(sep.shape, np.inf)
    for p, q in ((a, b), (b, a)):
        ends = np.roll(q, -1, -2)
        d = _point_segment(p[..., :, None, :], q[..., None, :, :], ends[..., None, :, :])   # [..., 4, 4]
        dist = np.minimum(dist, d.min((-1, -2)))
    return np.where(sep > 0, dist, sep)


def _yaws(p: Placement) -> np.ndarray:
    return np.linspace(p.yaw[0], p.yaw[1], YAW_SAMPLES) if p.yaw[1] > p.yaw[0] else np.array([p.yaw[0]])


def _cm(o: objs.ObjectSpec) -> str:
    return " x ".join(f"{2 * h * 100:.3g}" for h in o.footprint_half) + " cm"


def fixed_problem(task: TaskSpec) -> Problem | None:
    """The first pair of fixed placements (file order) whose footprints overlap or nearly touch."""
    places = {p.obj: p for p in task.placements}
    fixed = [(i, o) for i, o in enumerate(task.objects) if places[o.name].fixed]
    for n, (i, a) in enumerate(fixed):
        for j, b in fixed[n + 1:]:
            pa, pb = places[a.name], places[b.name]
            ya, yb = np.meshgrid(_yaws(pa), _yaws(pb), indexing="ij")
            g = float(gap(outline(a, np.array([pa.x[0], pa.y[0]]), ya.ravel()),
                          outline(b, np.array([pb.x[0], pb.y[0]]), yb.ravel())).min())
            if g >= FIXED_MARGIN_M:
                continue
            where = (f"fixed placements of {a.name!r} ({_cm(a)}) and {b.name!r} ({_cm(b)}) at "
                     f"({pa.x[0]:.3g}, {pa.y[0]:.3g}) and ({pb.x[0]:.3g}, {pb.y[0]:.3g})")
            turn = " (at the worst yaws their yaw_deg allow)" if len(ya.ravel()) > 1 else ""
            if g < 0:
                text = (f"{where} overlap by {-g * 100:.1f} cm{turn}; move them at least "
                        f"{(FIXED_MARGIN_M - g) * 100:.1f} cm further apart")
            else:
                text = (f"{where} are only {g * 100:.1f} cm apart{turn}; keep at least {FIXED_MARGIN_M * 100:g} cm "
                        "between their footprints")
            return Problem(j, "x_m", text)
    return None


# ---------------------------------------------------------------------------------- spawn draws


def spawn_problem(task: TaskSpec) -> Problem | None:
    """Spawn ranges the spawner would often fail on (see the module docstring), naming the tightest
    constraint; None when a world finds a valid layout with probability >= 1 - MAX_WORLD_MISS."""
    from radar_mjx.envs import spawn

    checks = spawn.check_draws(task, SPAWN_DRAWS)
    if not checks:
        return None
    every = np.logical_and.reduce(list(checks.values()))
    p = float(every.mean())
    miss = (1.0 - p) ** spawn.N_TRY
    if miss <= MAX_WORLD_MISS:
        return None
    key, ok = min(checks.items(), key=lambda kv: float(kv[1].mean()))
    names = [o.name for o in task.objects]
    places = {pl.obj: pl for pl in task.placements}
    got = f"in {float(ok.mean()):.1%} of {SPAWN_DRAWS} draws" if ok.any() else f"in none of {SPAWN_DRAWS} draws"
    tail = (f"; all spawn rules hold in {p:.1%}, so {miss:.0%} of worlds would find no layout and spawn objects "
            "inside each other")
    if key[0] == "apart":
        a, b = task.objects[key[1]], task.objects[key[2]]
        need = a.footprint_radius + b.footprint_radius + task.spawn_gap
        idx = max(key[1], key[2])
        text = (f"spawn ranges too tight: {a.name!r} and {b.name!r} need {need * 100:.1f} cm between their origins "
                f"(footprint radii + spawn_gap_m) and get it {got}{tail}; widen or separate their x_m / y_m")
    elif key[0] == "inside":
        idx = key[1]
        pl = places[names[idx]]
        text = (f"{names[idx]!r}, placed {pl.distance:g} m from {pl.relative_to!r}, must land in x "
                f"{spawn.REL_BOUNDS_X[0]:g}-{spawn.REL_BOUNDS_X[1]:g}, y {spawn.REL_BOUNDS_Y[0]:g}-"
                f"{spawn.REL_BOUNDS_Y[1]:g} m (relative placements) and lands there {got}{tail}; shorten distance_m, "
                f"narrow direction_deg or move {pl.relative_to!r}")
    else:
        idx = key[3]
        text = (f"{names[idx]!r} must stay off the push path {names[key[1]]} -> {names[key[2]]} (clear_paths) and "
                f"does so {got}{tail}; move its x_m / y_m away from the path")
    return Problem(idx, "distance_m" if places[names[idx]].relative_to else "x_m", text)


# ----------------------------------------------------------------------------------- containers


def container_problem(task: TaskSpec, proposals: tuple[TaskSpec, ...]) -> Problem | None:
    """Open proposal: a non-distractor container that no proposal uses although the scene has graspable
    objects, because none of them fits (compose.step_problem's reasons, joined)."""
    used = {n for t in proposals for s in t.forward for n in (s.obj, s.dest)}
    for i, d in enumerate(task.objects):
        if d.distractor or d.region() is None or d.name in used:
            continue
        parts = [o for o in task.objects if not o.distractor and o.name != d.name and "graspable" in o.tags]
        why = [compose.step_problem(task.objects, Subtask("pick_place", o.name, d.name)) for o in parts]
        if parts and all(why):
            return Problem(i, "catalog" if d.imported else "kind",
                           f"container {d.name!r} can hold none of the scene's graspable objects: {'; '.join(why)}; "
                           "use a larger container or smaller objects, or mark it distractor = true")
    return None
