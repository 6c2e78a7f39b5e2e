"""Where demo sets come from: npz files (`demos.save`), affordance-library folders and factory run
folders (one demo per usable subtask, `subtasks.split`), alone or several merged, as the trainer's
`--real-demos` / `--heldout-demos` take them."""

from __future__ import annotations

import glob
import os

import numpy as np

from radar_mjx.policy import demos
from radar_mjx.policy.config import IPConfig


def source_episodes(path) -> list:
    """The demo episodes of an affordance-library folder (index.json: every demo) or of a run folder
    of factory episodes (*.mcap below it: each usable episode's subtasks, `subtasks.split`)."""
    from radar_mjx.datasets.episode import read_episode

    path = str(path)
    if not os.path.isdir(path):
        raise ValueError(f"{path}: no such folder")
    if os.path.exists(os.path.join(path, "index.json")):
        from radar_mjx.datasets.library import Library

        lib = Library.load(path)
        return [lib.episode(d.id) for d in lib.list()]
    from radar_mjx.policy import subtasks

    files = sorted(glob.glob(os.path.join(path, "**", "*.mcap"), recursive=True))
    return [d for f in files for d in subtasks.split(read_episode(f))]


def load_source(path, cfg: IPConfig, *, t_max: int = 256, compress: bool = True) -> dict:
    """A demo set from an npz (`save`), an affordance-library folder or a run folder of factory
    episodes (`source_episodes`; a subtask longer than t_max steps at 1 cm / 3 deg is left out);
    compress: waits at grip toggles shrunk to 1-2 steps (`compress_waits`), as the training data
    needs them."""
    path = str(path)
    if os.path.isfile(path):
        out = demos.fit_points(demos.load(path), cfg.n_points)
        return demos.compress_waits(out, cfg=cfg) if compress else out
    if not os.path.isdir(path):
        raise ValueError(f"--real-demos {path}: no such file or folder")
    eps = source_episodes(path)
    if not eps:
        raise ValueError(f"--real-demos {path}: no usable episodes found (expected a library folder, or a run "
                         "folder with stored episodes whose ground truth holds)")
    out = demos.from_episodes(eps, cfg, t_max=t_max, skip_long=True)
    out.pop("skipped_long", None)
    out["points"] = out["points"].astype(np.float32)
    return demos.compress_waits(out, cfg=cfg) if compress else out


def load_sources(paths: str, cfg: IPConfig, *, t_max: int = 256, compress: bool = True) -> dict:
    """Several demo sets (comma-separated `load_source` paths) as one (`merge`: task ids kept apart)."""
    items = [p.strip() for p in str(paths).split(",") if p.strip()]
    if not items:
        raise ValueError("no demo source given")
    return merge([load_source(p, cfg, t_max=t_max, compress=compress) for p in items])


def merge(sets: list[dict]) -> dict:
    """Concatenate demo sets along the demo axis: clouds padded to the largest P (invalid slots),
    steps to the largest Tn (the last pose and grip repeated), task ids offset per set so that
    contexts are never drawn across sets."""
    Tn = max(d["points"].shape[1] for d in sets)
    P = max(d["points"].shape[2] for d in sets)
    out, off = {k: [] for k in demos.KEYS}, 0
    for d in sets:
        d = demos.fit_points(d, P)
        pad = Tn - d["points"].shape[1]
        if pad:
            d = dict(d, points=np.pad(d["points"], [(0, 0), (0, pad), (0, 0), (0, 0)]),
                     valid=np.pad(d["valid"], [(0, 0), (0, pad), (0, 0)]),
                     poses=np.concatenate([d["poses"], np.repeat(d["poses"][:, -1:], pad, 1)], 1),
                     grips=np.concatenate([d["grips"], np.repeat(d["grips"][:, -1:], pad, 1)], 1))
        for k in demos.KEYS:
            out[k].append(np.asarray(d[k]) + off if k == "task" else np.asarray(d[k]))
        off += int(np.max(d["task"])) + 1
    return {k: np.concatenate(v) for k, v in out.items()}
