"""rerun recordings of stored episodes: one entity path per world, `step` and `sim_time` timelines.

Per episode: the EE pose (Transform3D + a point), the segmented cloud coloured by object id,
the executor's EE targets, and the task / FSM path / VQA verdict next to the ground truth as
text. Written headless to an .rrd file (a file sink), opened later with `rerun FILE.rrd`.
"""

from __future__ import annotations

import colorsys
import os

import numpy as np

from radar_mjx.datasets.episode import read_episode


def _palette(n: int) -> np.ndarray:
    return np.array([[int(255 * c) for c in colorsys.hsv_to_rgb(i / max(n, 1), 0.75, 0.95)] for i in range(n + 1)],
                    np.uint8)


def _xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrix [3,3] -> quaternion (x, y, z, w)."""
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return np.array([x, y, z, w])


def episodes_to_rrd(paths: list[str], out: str, *, app_id: str = "radar_mjx", max_episodes: int | None = None) -> dict:
    """Write an .rrd of the given episode files; returns counts."""
    import rerun as rr

    rec = rr.RecordingStream(app_id, recording_id=os.path.basename(out))
    tmp = out + ".tmp"
    rec.save(tmp)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    n_ep = 0
    for path in paths[: max_episodes or len(paths)]:
        ep = read_episode(path)
        m = ep.meta
        base = f"world_{m['world']}/{m['kind']}_{m['episode_index']:06d}"
        pal = _palette(len(m["objects"]))
        rec.log(f"{base}/info", rr.TextLog(
            f"{m['task']} {m['kind']} loop {m['loop_index']} path {'->'.join(m['fsm_path'])}: {m['text']} | "
            f"VQA {m['vqa']['verdict']} ({m['vqa']['question']} -> {m['vqa']['answer']}) | ground truth {m['ground_truth']}"),
            static=True)
        cloud_at = {int(s): i for i, s in enumerate(ep.points_step)}
        for k in range(ep.num_steps):
            rec.set_time("step", sequence=k)
            rec.set_time("sim_time", duration=float(ep.time_s[k]))
            T = ep.ee_pose[k]
            rec.log(f"{base}/ee", rr.Transform3D(translation=T[:3, 3], quaternion=_xyzw(T[:3, :3])))
            tgt = ep.action_ee[k] if ep.action_ee.ndim == 3 else ep.action_ee[k, 0]
            rec.log(f"{base}/target", rr.Points3D([tgt[:3, 3]], radii=0.008, colors=[[255, 60, 60]]))
            rec.log(f"{base}/gripper", rr.Scalars(float(ep.gripper[k])))
            if k in cloud_at:
                i = cloud_at[k]
                ids = ep.point_ids[i]
                ok = ids > 0
                rec.log(f"{base}/cloud", rr.Points3D(ep.points[i][ok].astype(np.float32), radii=0.003,
                                                      colors=pal[np.clip(ids[ok], 0, len(pal) - 1)],
                                                      class_ids=ids[ok]))
        n_ep += 1
    rec.flush()
    rec.disconnect()
    os.replace(tmp, out)
    return {"rrd": os.path.abspath(out), "episodes": n_ep}
