"""Encoder-process CPU per stored episode in real `generate` runs: the episode package as of
`--old` (from git) against the current one, runs alternating old, new, old, new (issue 23).

    python benchmarks/factory_encoding.py                      # 64 worlds, container_block, 2 pairs
    python benchmarks/factory_encoding.py --worlds 8 --episodes 8 --pairs 1

Each run is a fresh `python` running `radar-mjx generate` on the `cpu` engine (seed 0, stopped by
stored episodes) with the factory's default encoder processes. "old" runs import a copy of the
package tree in which only `datasets/episode` is replaced by its files at `--old`; everything
else (factory, physics, policy) is the current code, so the runs differ only in the encoder.
Per run: the encoder processes' CPU (`RUSAGE_CHILDREN` after the run: the pool is shut down, so
its processes are reaped; their start-up, ~0.25 CPU-s each, is included), the summary's
`encoding` phase (wall seconds the encoder threads spent building and encoding, the figure the
factory reports) and `drain`, and whether every run's manifest (sha256 of every file) is the same.
Writes JSON (`--out`, default benchmarks/results/factory_encoding_cpu.json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from _common import environment, write_json

OLD_COMMIT = "e230256"


def _git(*args: str, root: str) -> bytes:
    return subprocess.run(["git", *args], capture_output=True, cwd=root, check=True).stdout


def old_site(root: str, commit: str, tmp: str) -> str:
    """A folder with a `radar_mjx` package: the current tree, `datasets/episode` as of `commit`."""
    pkg = os.path.join(tmp, "site", "radar_mjx")
    os.makedirs(os.path.join(pkg, "datasets", "episode"))
    for f in os.listdir(os.path.join(root, "radar_mjx")):
        os.symlink(os.path.join(root, "radar_mjx", f), os.path.join(pkg, f))
    for d in ("envs", "policy", "planner"):
        os.symlink(os.path.join(root, d), os.path.join(pkg, d))
    for f in os.listdir(os.path.join(root, "datasets")):
        if f != "episode":
            os.symlink(os.path.join(root, "datasets", f), os.path.join(pkg, "datasets", f))
    for f in _git("ls-tree", "--name-only", f"{commit}:datasets/episode", root=root).decode().split():
        with open(os.path.join(pkg, "datasets", "episode", f), "wb") as out:
            out.write(_git("show", f"{commit}:datasets/episode/{f}", root=root))
    return os.path.dirname(pkg)


def child(site: str, out: str, gen: list[str]) -> None:
    """One generate run in this process; prints its measurements as one JSON line."""
    import resource

    if site != "-":
        sys.path.insert(0, site)
    import radar_mjx.datasets.episode as epm
    from radar_mjx import cli

    rc = cli.main(["generate", *gen, "--out", out, "--no-progress"])
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    print(json.dumps({"episode_package": os.path.dirname(epm.__file__), "rc": rc,
                      "encoder_cpu_s": ch.ru_utime + ch.ru_stime, "episodes": s["episodes_stored"],
                      "encoding_phase_s": s["time_by_phase_s"]["encoding"], "drain_s": s["time_by_phase_s"]["drain"],
                      "wall_s": s["wall_s"]}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--task", default="container_block")
    ap.add_argument("--episodes", type=int, default=48, help="stop after this many stored episodes")
    ap.add_argument("--pairs", type=int, default=2, help="old, new runs, this many times")
    ap.add_argument("--old", default=OLD_COMMIT, help="commit of the old episode package")
    ap.add_argument("--out", default="benchmarks/results/factory_encoding_cpu.json")
    ap.add_argument("--child", nargs=2, metavar=("SITE", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    gen = ["--worlds", str(args.worlds), "--task", args.task, "--episodes", str(args.episodes), "--duration", "0",
           "--engine", "cpu", "--seed", "0"]
    if args.child:
        child(*args.child, gen)
        return 0
    here = os.path.dirname(os.path.abspath(__file__))
    root = _git("rev-parse", "--show-toplevel", root=here).decode().strip()
    tmp = tempfile.mkdtemp(prefix="factory_encoding_")
    rows, manifests = [], []
    try:
        site = old_site(root, args.old, tmp)
        for i in range(args.pairs):
            for variant, where in (("old", site), ("new", "-")):
                out = os.path.join(tmp, f"{variant}{i}")
                # cwd outside the repository: its radar_mjx/ folder would shadow the old site's.
                r = subprocess.run([sys.executable, os.path.abspath(__file__), *sys.argv[1:], "--child", where, out],
                                   cwd=tmp, capture_output=True, text=True)
                if r.returncode != 0:
                    sys.exit(f"factory_encoding: the {variant} run failed:\n{r.stderr[-3000:]}")
                row = json.loads(r.stdout.strip().splitlines()[-1])
                row |= {"variant": variant, "encoder_cpu_s_per_episode": row["encoder_cpu_s"] / row["episodes"],
                        "encoding_phase_s_per_episode": row["encoding_phase_s"] / row["episodes"]}
                rows.append(row)
                print(json.dumps(row), flush=True)
                with open(os.path.join(out, "manifest.jsonl")) as f:
                    manifests.append([json.loads(line) for line in f if line.strip()])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    mean = {v: {k: sum(r[k] for r in rows if r["variant"] == v) / args.pairs
                for k in ("encoder_cpu_s_per_episode", "encoding_phase_s_per_episode", "drain_s")}
            for v in ("old", "new")}
    out = {"benchmark": "factory_encoding", "date": time.strftime("%Y-%m-%d %H:%M:%S"), "env": environment(),
           "old_commit": args.old, "generate": gen, "rows": rows, "mean": mean,
           "old_over_new_encoder_cpu": mean["old"]["encoder_cpu_s_per_episode"]
           / mean["new"]["encoder_cpu_s_per_episode"],
           "manifests_identical": all(m == manifests[0] for m in manifests)}
    write_json(args.out, out)
    print(json.dumps({k: out[k] for k in ("mean", "old_over_new_encoder_cpu", "manifests_identical")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
