"""Child of test_lerobot_loader.py, run in a lerobot virtual environment (not by pytest). One script for
every checked release (0.4.4 and 0.6.1: `lerobot.datasets.lerobot_dataset.LeRobotDataset` and its `meta`
read our export the same way in both).

    python lerobot_check.py ROOT EXPECTED.npz BACKEND REPORT.json

Loads the export ROOT with `LeRobotDataset(repo_id, root=ROOT, video_backend=BACKEND)`, reads every
frame (`ds[i]`) and compares it with EXPECTED.npz (written by the test from the MCAP source): state,
ee_pose, action, episode_index, frame_index, timestamp, task string, optional points and camera
images. Writes what it found to REPORT.json (largest errors, counts, versions); the test asserts.
"""

import json
import sys
import time


def main(root: str, expected: str, backend: str, report: str) -> None:
    import numpy as np

    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    exp = np.load(expected, allow_pickle=False)
    tasks = json.loads(str(exp["tasks_json"]))
    cams = [k[len("image:"):] for k in exp.files if k.startswith("image:")]
    t0 = time.perf_counter()
    ds = LeRobotDataset("radar-mjx/check", root=root, video_backend=backend)
    out = {"lerobot": lerobot.__version__, "backend": backend, "num_frames": len(ds), "num_episodes": ds.num_episodes,
           "fps": ds.fps, "expected_frames": int(len(exp["state"])), "features": sorted(ds.features)}
    err = {k: 0.0 for k in ("observation.state", "observation.ee_pose", "action", "timestamp")}
    err.update({"image:" + c: [] for c in cams})
    mism = {"episode_index": 0, "frame_index": 0, "task": 0, "points_mask": 0, "points": 0.0}
    first_bad_task = None
    for i in range(len(ds)):
        it = ds[i]
        for k, e in (("observation.state", "state"), ("observation.ee_pose", "ee_pose"), ("action", "action")):
            err[k] = max(err[k], float(np.abs(it[k].numpy() - exp[e][i]).max()))
        err["timestamp"] = max(err["timestamp"], abs(float(it["timestamp"]) - float(exp["timestamp"][i])))
        mism["episode_index"] += int(it["episode_index"]) != int(exp["episode_index"][i])
        mism["frame_index"] += int(it["frame_index"]) != int(exp["frame_index"][i])
        if it["task"] != tasks[i]:
            mism["task"] += 1
            first_bad_task = first_bad_task or (i, it["task"], tasks[i])
        if "points" in exp.files:
            mask = exp["points_mask"][i]
            mism["points_mask"] += int((it["observation.points_mask"].numpy() != mask).sum())
            mism["points"] = max(mism["points"], float(np.abs(it["observation.points"].numpy()[mask]
                                                              - exp["points"][i][mask]).max(initial=0.0)))
        for c in cams:                          # decoded (3, H, W) float in [0, 1] -> (H, W, 3) in 0..255
            err["image:" + c].append(it[f"observation.images.{c}"].permute(1, 2, 0).numpy() * 255.0)
    for c in cams:
        dec = np.stack(err.pop("image:" + c))
        ref = exp["image:" + c].astype(np.float64)
        e = np.abs(dec - ref).mean((1, 2, 3))   # mean |error| per frame, of 255
        out["image:" + c] = {"frames": int(len(e)), "max_mean_abs_err": float(e.max()), "mean_abs_err": float(e.mean()),
                             # the decoded frames against the rendering 5 steps earlier: what misalignment costs
                             "shift5_mean_abs_err": float(np.abs(dec[5:] - ref[:-5]).mean())}
    out.update({"max_abs_err": err, "mismatches": mism, "first_bad_task": first_bad_task,
                "tasks": [ds.meta.tasks.iloc[j].name for j in range(len(ds.meta.tasks))],
                "episode_columns": sorted(ds.meta.episodes.column_names),
                "stats_keys": sorted(ds.meta.stats), "seconds": time.perf_counter() - t0})
    with open(report, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
