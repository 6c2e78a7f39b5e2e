"""Soak: run `radar-mjx generate` for a long time and sample its memory, to show it stays flat.

    python benchmarks/soak.py --minutes 30 --worlds 64 --engine cpu

Starts `generate` as a child process (cpu engine by default, every task, no episode bound) and
reads its resident set size (VmRSS from /proc) every --every-s seconds. Reports RSS after the
warm-up (--warmup-min), at the end, the least-squares slope over the post-warm-up samples (MB per
10 minutes), the episodes stored, and writes every sample to JSON. Flat means the slope is small
against the RSS itself; a slope that stays positive over a long run is a leak.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import environment, write_json  # noqa: E402


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except FileNotFoundError:
        return None
    return None


def stored(run: str) -> int:
    try:
        with open(os.path.join(run, "manifest.jsonl")) as f:
            return sum(1 for line in f if line.strip())
    except FileNotFoundError:
        return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--task", default="all")
    ap.add_argument("--engine", default="cpu", choices=["cpu", "mjx"])
    ap.add_argument("--every-s", type=float, default=10.0)
    ap.add_argument("--warmup-min", type=float, default=5.0)
    ap.add_argument("--out", default="benchmarks/results/soak_cpu.json")
    args = ap.parse_args(argv)
    if args.minutes <= args.warmup_min:
        ap.error("--minutes must exceed --warmup-min")

    with tempfile.TemporaryDirectory() as tmp:
        run = os.path.join(tmp, "run")
        cmd = [sys.executable, "-m", "radar_mjx.cli", "generate", "--worlds", str(args.worlds), "--task", args.task,
               "--engine", args.engine, "--episodes", "0", "--duration", str(60 * args.minutes), "--no-progress",
               "--out", run]
        t0 = time.time()
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        samples = []
        result = {"benchmark": "soak", **environment(), "cmd": cmd[2:], "samples": samples}
        while p.poll() is None:
            r = rss_mb(p.pid)
            if r is not None:
                samples.append({"t_min": round((time.time() - t0) / 60, 3), "rss_mb": round(r, 1),
                                "episodes": stored(run)})
            if len(samples) % 6 == 0:
                write_json(args.out, result)
            time.sleep(args.every_s)
        summary = json.loads((p.stdout.read() or "{}").strip().splitlines()[-1] or "{}")
        result["generate_summary"] = summary
        result["returncode"] = p.returncode
        post = [s for s in samples if s["t_min"] >= args.warmup_min]
        if len(post) >= 2:
            import numpy as np

            t = np.array([s["t_min"] for s in post])
            m = np.array([s["rss_mb"] for s in post])
            slope = float(np.polyfit(t, m, 1)[0]) * 10
            result.update(rss_after_warmup_mb=post[0]["rss_mb"], rss_end_mb=post[-1]["rss_mb"],
                          rss_max_mb=float(m.max()), rss_slope_mb_per_10min=round(slope, 2),
                          episodes_stored=summary.get("episodes_stored"), minutes=round((time.time() - t0) / 60, 2))
        write_json(args.out, result)
        print(json.dumps({k: v for k, v in result.items() if k not in ("samples", "cmd")}, default=str))
    return 0 if result.get("returncode") == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
