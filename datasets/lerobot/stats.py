"""Feature statistics of a LeRobot v3.0 export: per episode (meta/episodes) and global (meta/stats.json).

Each feature gets min, max, mean, std, count and the quantiles q01, q10, q50, q90, q99 (newer
LeRobot policies normalise with them). Shapes follow LeRobot: a vector feature [D] gets [D] per
statistic, a scalar [1], a camera (3, 1, 1) per channel with values in [0, 1], count is [1].
Per episode every statistic is exact (images: from the 256-bin histogram of all their pixels).
Global statistics aggregate the episodes' as LeRobot's own writer does: min/max exact, mean and
std exact (weighted by count), quantiles the count-weighted mean of the episodes' quantiles.
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
STAT_KEYS = ("min", "max", "mean", "std", "count") + QUANTILE_KEYS

Stats = dict[str, np.ndarray]


def vector_stats(x: np.ndarray) -> Stats:
    """x [N] or [N, D] samples -> each statistic [1] or [D] (count [1] = N). N = 0 gives zeros, count 0."""
    x = np.asarray(x, np.float64)
    x = x.reshape(len(x), -1)
    if len(x) == 0:
        z = np.zeros(x.shape[1])
        return {**{k: z.copy() for k in STAT_KEYS if k != "count"}, "count": np.array([0])}
    q = np.quantile(x, QUANTILES, axis=0)
    return {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0), "count": np.array([len(x)]),
            **dict(zip(QUANTILE_KEYS, q))}


def image_stats(frames: np.ndarray) -> Stats:
    """frames [T, H, W, 3] uint8 -> per channel (3, 1, 1) in [0, 1]; count [1] = T frames.

    Quantiles are the inverted CDF of the pixel histogram (exact for 8-bit values)."""
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [T, H, W, 3] uint8, got {list(frames.shape)} {frames.dtype}")
    levels = np.arange(256, dtype=np.float64)
    hist = np.stack([np.bincount(frames[..., c].ravel(), minlength=256) for c in range(3)]).astype(np.float64)
    n = hist.sum(1)                                                     # pixels per channel
    mean = hist @ levels / n
    std = np.sqrt(np.maximum(hist @ levels ** 2 / n - mean ** 2, 0.0))
    cdf = np.cumsum(hist, 1)
    out = {"min": np.argmax(hist > 0, 1).astype(np.float64), "max": 255.0 - np.argmax(hist[:, ::-1] > 0, 1),
           "mean": mean, "std": std}
    for key, q in zip(QUANTILE_KEYS, QUANTILES):
        out[key] = np.array([np.searchsorted(cdf[c], q * n[c]) for c in range(3)], np.float64)
    out = {k: (v / 255.0).reshape(3, 1, 1) for k, v in out.items()}
    out["count"] = np.array([len(frames)])
    return out


def aggregate(per_episode: list[Stats]) -> Stats:
    """Global statistics of one feature from its per-episode ones (episodes with count 0 are skipped)."""
    s = [e for e in per_episode if int(e["count"][0]) > 0]
    if not s:
        return dict(per_episode[0]) if per_episode else {}
    counts = np.array([float(e["count"][0]) for e in s])
    shape = (-1,) + (1,) * np.ndim(s[0]["mean"])
    w = (counts / counts.sum()).reshape(shape)
    mean = (np.stack([e["mean"] for e in s]) * w).sum(0)
    var = ((np.stack([e["std"] for e in s]) ** 2 + (np.stack([e["mean"] for e in s]) - mean) ** 2) * w).sum(0)
    out = {"min": np.min([e["min"] for e in s], 0), "max": np.max([e["max"] for e in s], 0), "mean": mean,
           "std": np.sqrt(var), "count": np.array([int(counts.sum())])}
    for k in QUANTILE_KEYS:
        out[k] = (np.stack([e[k] for e in s]) * w).sum(0)
    return out


def to_json(stats: dict[str, Stats]) -> dict[str, dict[str, list]]:
    """{feature: {stat: nested list}} for stats.json (count as int, the rest float)."""
    return {f: {k: (v.astype(int) if k == "count" else v.astype(float)).tolist() for k, v in st.items()}
            for f, st in stats.items()}
