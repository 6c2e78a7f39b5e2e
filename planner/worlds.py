"""What the planner is told about a world at a tick: `WorldState` (plan round) and `VqaCheck`
(success-check round). Both are per world, host-side, numpy.

The factory builds them from its batched read-outs with `world_states` / `vqa_checks`, which
convert device arrays to numpy once and slice per world (no per-world device transfers).
Images are optional: only backends with `needs_images` (the `openai` one) use them; render
them with `radar_mjx.envs.render.WorldRenderer` for exactly the worlds in the round.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import jax
import numpy as np

from radar_mjx.envs.predicates import Readout
from radar_mjx.envs.scene import SceneInfo
from radar_mjx.envs.tasks import Subtask, TaskSpec


@dataclasses.dataclass(frozen=True, eq=False)
class WorldState:
    """One world that needs a plan.

    world: the world's index in the run (seeds noise streams and labels results).
    info: the world's scene (objects; segment k+1 = info.objects[k]).
    readout: its current state, unbatched (obj_pos [K, 3], lid [K], ...).
    image: RGB [H, W, 3] uint8 from the fixed `scene` camera, or None.
    marks: pixel (x, y) [K, 2] of each object's centre in `image`, or None.
    tasks: task ids this world may be given (None = every registry task the scene supports).
    registry: the tasks those ids name ({id: TaskSpec}; None = the ten registry tasks, envs.tasks.TASKS).
    open_tasks: the scene proposes its own tasks (a scene file in propose mode): the plan may be any
    consistent chain of afforded subtasks over the scene's objects (envs.compose), not only a candidate.
    batch, row: the batched Readout `readout` was taken from and its row (world_states sets them), so
    that a round re-stacks many worlds with one gather per field (`stack_of`).
    """

    world: int
    info: SceneInfo
    readout: Readout
    image: np.ndarray | None = None
    marks: np.ndarray | None = None
    tasks: tuple[str, ...] | None = None
    registry: Mapping[str, TaskSpec] | None = None
    open_tasks: bool = False
    batch: Readout | None = None
    row: int = 0


@dataclasses.dataclass(frozen=True, eq=False)
class VqaCheck:
    """One world whose last subtask (or whole plan) needs a success verdict.

    command: the instruction to judge, e.g. 'put the red cup into the large container'; checks
    with the same command share one question (the planner caches command -> question).
    goal: the subtasks (scene object names) whose goals must hold; the scene-oracle answers
    from `predicates.plan_holds(goal)`. One subtask for a per-step check.
    readout: the final state; init: the state when the plan started (for 'back to initial').
    batch, init_batch, row: the batched Readouts `readout` / `init` were taken from and their row
    (vqa_checks sets them; `stack_of`).
    image: final RGB [H, W, 3] uint8 or None. init_image: RGB at plan start (sent before the
    final image, so a model can judge 'back where it started'), or None.
    """

    world: int
    info: SceneInfo
    command: str
    goal: tuple[Subtask, ...]
    readout: Readout
    init: Readout
    image: np.ndarray | None = None
    init_image: np.ndarray | None = None
    batch: Readout | None = None
    init_batch: Readout | None = None
    row: int = 0


def to_numpy(ro: Readout) -> Readout:
    """A Readout with every field as a numpy array (one transfer per field)."""
    return jax.tree.map(np.asarray, ro)


def take(ro: Readout, i: int) -> Readout:
    """World i of a batched numpy Readout."""
    return Readout(**{f.name: getattr(ro, f.name)[i] for f in dataclasses.fields(Readout)})


def stack(ros: Sequence[Readout]) -> Readout:
    """Per-world Readouts -> one with a leading world axis."""
    return Readout(**{f.name: np.stack([getattr(r, f.name) for r in ros]) for f in dataclasses.fields(Readout)})


def stack_of(items: Sequence, field: str = "readout", batch: str = "batch") -> Readout:
    """The Readouts `field` of WorldStates / VqaChecks stacked [n, ...]: where all were taken from one
    batched Readout (their `batch`), one gather per field; otherwise `stack`."""
    b = getattr(items[0], batch, None) if items else None
    if b is not None and all(getattr(x, batch) is b for x in items):
        rows = np.array([x.row for x in items])
        return Readout(**{f.name: getattr(b, f.name)[rows] for f in dataclasses.fields(Readout)})
    return stack([getattr(x, field) for x in items])


def world_states(info: SceneInfo, ro: Readout, worlds: Sequence[int], *, rows: Sequence[int] | None = None,
                 images: np.ndarray | None = None, marks: np.ndarray | None = None,
                 tasks: tuple[str, ...] | None = None, registry: Mapping[str, TaskSpec] | None = None,
                 open_tasks: bool = False) -> list[WorldState]:
    """WorldStates for `worlds` of one scene from a batched Readout [B, ...].

    rows: row of each world in `ro` (default: the world index itself). images [len(worlds),
    H, W, 3] and marks [len(worlds), K, 2] are per listed world, in order.
    """
    ro = to_numpy(ro)
    rows = worlds if rows is None else rows
    return [WorldState(int(w), info, take(ro, int(r)), None if images is None else images[i],
                       None if marks is None else marks[i], tasks, registry, open_tasks, batch=ro, row=int(r))
            for i, (w, r) in enumerate(zip(worlds, rows))]


def vqa_checks(info: SceneInfo, ro: Readout, init: Readout, worlds: Sequence[int], commands: Sequence[str],
               goals: Sequence[tuple[Subtask, ...]], *, rows: Sequence[int] | None = None,
               images: np.ndarray | None = None, init_images: np.ndarray | None = None) -> list[VqaCheck]:
    """VqaChecks for `worlds` of one scene from batched final and plan-start Readouts.

    images / init_images [len(worlds), H, W, 3] are per listed world, in order.
    """
    ro, init = to_numpy(ro), to_numpy(init)
    rows = worlds if rows is None else rows
    return [VqaCheck(int(w), info, c, tuple(g), take(ro, int(r)), take(init, int(r)),
                     None if images is None else images[i], None if init_images is None else init_images[i],
                     batch=ro, init_batch=init, row=int(r))
            for i, (w, r, c, g) in enumerate(zip(worlds, rows, commands, goals))]
