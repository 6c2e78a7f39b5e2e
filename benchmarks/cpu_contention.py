"""What a busy sibling process costs the `cpu` engine's physics, by the sibling's CPU priority.

    python benchmarks/cpu_contention.py --worlds 64 --nice 0,10,19 --repeats 4

The factory's MCAP encoders are such siblings (`datasets/encoder.py`). In one process, the cpu engine
steps W worlds of the task's scene holding a pose for `--window-s` seconds at a time, with no sibling,
then with one CPU-bound sibling (zlib compression in a loop: pure CPU, like an encoder) at each
`--nice` value; the conditions are cycled `--repeats` times so the machine's drift hits them alike.
Prints physics steps/s per window and the median per condition; writes JSON with the machine and
versions.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from _common import environment, int_list, seeded_worlds, write_json

BURNER = "import os, zlib\nos.nice({nice})\nb = os.urandom(1 << 20)\nwhile True:\n    zlib.compress(b, 6)\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="container_block")
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--nice", default="0,10,19", help="the sibling's niceness values, a comma list")
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--window-s", type=float, default=3.0)
    ap.add_argument("--out", default="benchmarks/results/cpu_contention.json")
    args = ap.parse_args()
    nices = int_list(ap, args.nice, "--nice")
    if args.worlds < 1 or args.repeats < 1 or args.window_s <= 0:
        ap.error("--worlds and --repeats must be >= 1 and --window-s > 0")

    from radar_mjx.envs import scene

    _, _, _, eng, init = seeded_worlds(args.task, "cpu", args.worlds, 0)
    sim = eng.reset(init)

    def rate(window_s: float) -> float:
        nonlocal sim
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < window_s:
            sim = eng.step(sim, init.ctrl, scene.N_SUBSTEPS)
            n += 1
        return args.worlds * scene.N_SUBSTEPS * n / (time.perf_counter() - t0)

    conditions = ["none"] + [f"nice {n}" for n in nices]
    windows: dict[str, list[float]] = {c: [] for c in conditions}
    rate(1.0)   # warm-up
    for _ in range(args.repeats):
        for c, nice in zip(conditions, [None] + nices):
            sib = None
            if nice is not None:
                sib = subprocess.Popen([sys.executable, "-c", BURNER.format(nice=nice)])
                time.sleep(0.3)   # let it start burning
            try:
                windows[c].append(rate(args.window_s))
            finally:
                if sib is not None:
                    sib.kill()
                    sib.wait()
    rows = [{"sibling": c, "physics_steps_per_s": [round(x, 1) for x in v],
             "median_physics_steps_per_s": round(statistics.median(v), 1)} for c, v in windows.items()]
    print("| sibling | physics steps/s (median) | windows |\n|---|---|---|")
    for r in rows:
        print(f"| {r['sibling']} | {r['median_physics_steps_per_s']:,.0f} | "
              f"{', '.join(f'{x:,.0f}' for x in r['physics_steps_per_s'])} |")
    out = {"benchmark": "cpu_contention", "task": args.task, "worlds": args.worlds, "engine": "cpu",
           "nthread": eng.nthread, "window_s": args.window_s, **environment(), "rows": rows}
    write_json(args.out, out)
    print(f'{{"out": "{args.out}", "rows": {len(rows)}}}')
    return 0


if __name__ == "__main__":
    sys.exit(main())
