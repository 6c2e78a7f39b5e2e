"""LeRobot v3.0 export of a run's episodes (`radar-mjx export lerobot RUN --out DIR`).

```python
from radar_mjx.datasets import lerobot as lr
schema = lr.Schema.for_episode(first_ep, points=False)
with lr.LeRobotWriter("out/ds", schema) as w:           # writes out/ds.tmp-<pid>
    for row, ep in rows_and_episodes:
        w.add_episode(lr.episode_columns(ep, schema), lr.frame_tasks(ep), images={},
                      meta=lr.episode_record(ep, row))
    w.finalize(provenance={...})                        # meta/ last, then rename to out/ds
```

On disk (the layout of lerobot 0.4's LeRobotDataset; see schema.py for the features):

    meta/info.json                 codebase_version "v3.0", fps, robot_type, totals, paths, features
    meta/stats.json                per feature: min, max, mean, std, count, q01 .. q99
    meta/tasks.parquet             task strings (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, where its
                                   frames and video lie, stats/<feature>/<stat>, radar/* (below)
    meta/radar_export.json         radar-mjx's provenance: source run, episodes, options
    data/chunk-000/file-000.parquet             the frames of many episodes (a new file per 100 MB)
    videos/<key>/chunk-000/file-000.mp4         per camera, episodes one after another

Episode columns `radar/*` (per episode): kind (forward / reverse), storage (D: forward and
reverse stored, E: forward only), fsm_path, task_id, world, seed, loop_index, instruction (the
whole command), vqa_verdict (bool or None), vqa_question, vqa_answer, ground_truth (the held
predicate), false_success, subtask_verdicts, subtask_ground_truth, engine, run_episode_index,
source_file, source_sha256.
"""

from __future__ import annotations

from typing import Any

from ..episode import Episode
from .schema import (ACTION, CODEBASE_VERSION, EE_POSE, IMAGES, INDEX_KEYS, POINTS, POINTS_FRAME, POINTS_ID,
                     POINTS_MASK, STATE, Camera, Schema, episode_columns, episode_fps, frame_tasks)
from .video import CODECS, VideoOptions
from .writer import LeRobotWriter, read_provenance, remove_stale_temporaries


def episode_record(ep: Episode, row: dict) -> dict[str, Any]:
    """The `radar/*` columns of one episode: its metadata and its run-manifest row `row`."""
    m = ep.meta
    verdict = m["vqa"].get("verdict")
    return {
        "radar/kind": m["kind"],
        "radar/storage": m["fsm_path"][-1] if m["fsm_path"] else "",
        "radar/fsm_path": list(m["fsm_path"]),
        "radar/task_id": m["task"],
        "radar/world": m["world"],
        "radar/seed": m["seed"],
        "radar/loop_index": m["loop_index"],
        "radar/instruction": m["text"],
        "radar/vqa_verdict": verdict,
        "radar/vqa_question": m["vqa"].get("question", ""),
        "radar/vqa_answer": m["vqa"].get("answer", ""),
        "radar/ground_truth": m["ground_truth"],
        "radar/false_success": bool(verdict) and not m["ground_truth"],
        "radar/subtask_verdicts": [bool(v.get("verdict")) for v in m.get("subtask_vqa", [])],
        "radar/subtask_ground_truth": [bool(v) for v in m.get("subtask_ground_truth", [])],
        "radar/engine": m["engine"],
        "radar/run_episode_index": row["episode_index"],
        "radar/source_file": row["file"],
        "radar/source_sha256": row.get("sha256", ""),
    }


__all__ = ["ACTION", "CODEBASE_VERSION", "CODECS", "EE_POSE", "IMAGES", "INDEX_KEYS", "POINTS", "POINTS_FRAME",
           "POINTS_ID", "POINTS_MASK", "STATE", "Camera", "LeRobotWriter", "Schema", "VideoOptions",
           "episode_columns", "episode_fps", "episode_record", "frame_tasks", "read_provenance",
           "remove_stale_temporaries"]
