"""Episode MCAP encoding CPU on the same episodes: the encoder before 2026-12-22 against the current
one (issue 23), in both message encodings (protobuf, the default, and JSON; issue 15 item 3).

    python benchmarks/mcap_encoding.py                                   # makes its own small cpu run first
    python benchmarks/mcap_encoding.py --run runs/a --run runs/b --episodes 32 --repeats 5

The episodes are stored episodes of one or more runs (read once). Without `--run`, a small
`generate` run on the `cpu` engine is made first (container_block + close_open_box, seed 0, 8
worlds, bounded by control steps: the same episodes on any machine up to floating-point
differences between CPUs).

"old" is the episode package as of commit `--old` (default e230256, the last before the fast
encoder), extracted with `git show` into a temporary package and imported beside the current one;
"new" is `encode_episode`. For each episode, encoding and variant, in one process, variants
alternating in order per episode:
- encode CPU-s: `time.process_time()` around the whole `encode_episode(ep, encoding)` (checks,
  messages, MCAP container, zstd, sha256), the median of `--repeats`;
- identical: whether old and new gave the same bytes (they must: resumed runs compare sha256);
- transfer CPU-s: pickling the Episode to an encoder process and its result back (the same for both);
- a breakdown (one extra pass, not in the totals): messages, zstd, sha256 and checks, the container
  as the rest; per topic, the message-building CPU of each (old: attributed per yielded message, of
  which upb SerializeToString; new: each topic builder);
- compression options on the new chunks (information: other settings change the bytes);
- read-back CPU-s of the new file (`read_episode`, CRCs checked), arrays checked bit-equal.
Then `rerun mcap check --full`, `convert` and `rrd verify` on one new file of each encoding.
Prints a table and writes JSON (`--out`, default benchmarks/results/mcap_encoding_cpu.json).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import os
import pickle
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")   # CPU work only; the made run's executor runs on CPU too

from _common import environment, write_json  # noqa: E402

GEN_ARGS = ["--worlds", "8", "--task", "container_block,close_open_box", "--episodes", "0", "--duration-s", "0",
            "--max-control-steps", "2000", "--engine", "cpu", "--seed", "0", "--no-progress"]
OLD_COMMIT = "e230256"
OLD_FILES = ["__init__.py", "schemas.py", "protobuf_schemas.py", "rotations.py"]


def make_run(out: str) -> str:
    from radar_mjx import cli

    if cli.main(["generate", *GEN_ARGS, "--out", out]) != 0:
        sys.exit("mcap_encoding: the generate run failed")
    return out


def load_episodes(runs: list[str], n: int):
    from radar_mjx.datasets.episode import read_episode

    paths = []
    for run in runs:
        d = os.path.join(run, "episodes")
        if not os.path.isdir(d):
            sys.exit(f"mcap_encoding: no episodes folder in {run}")
        paths += [os.path.join(d, f) for f in sorted(os.listdir(d)) if f.endswith(".mcap")][:n]
    if not paths:
        sys.exit(f"mcap_encoding: no episodes in {', '.join(runs)}")
    return paths, [read_episode(p) for p in paths]


def load_old(commit: str, tmp: str):
    """The episode package as of `commit`, importable as `radar_datasets_old.episode`."""
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.abspath(__file__)), check=True).stdout.strip()
    listing = subprocess.run(["git", "ls-tree", "--name-only", f"{commit}:datasets/episode"], capture_output=True,
                             text=True, cwd=root, check=True).stdout.split()
    pkg = os.path.join(tmp, "old", "radar_datasets_old")
    os.makedirs(os.path.join(pkg, "episode"))
    for rel in OLD_FILES + [f"episode/{f}" for f in listing if f.endswith(".py")]:
        src = subprocess.run(["git", "show", f"{commit}:datasets/{rel}"], capture_output=True, cwd=root, check=True)
        with open(os.path.join(pkg, rel), "wb") as f:
            f.write(src.stdout)
    sys.path.insert(0, os.path.join(tmp, "old"))
    return importlib.import_module("radar_datasets_old.episode")


def as_old(old, ep):
    """The same episode as an Episode of the old package (its encode_episode checks the class)."""
    import dataclasses

    fields = {f.name: getattr(ep, f.name) for f in dataclasses.fields(ep)}
    if ep.replay is not None:
        fields["replay"] = old.Replay(**{f.name: getattr(ep.replay, f.name) for f in dataclasses.fields(ep.replay)})
    return old.Episode(**fields)


def cpu_s(fn, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        out.append(time.process_time() - t)
    return statistics.median(out)


def same_arrays(a, b) -> bool:
    aa, bb = a.arrays(), b.arrays()
    return aa.keys() == bb.keys() and all(aa[k].dtype == bb[k].dtype and aa[k].shape == bb[k].shape
                                          and aa[k].tobytes() == bb[k].tobytes() for k in aa)


def rerun_checks(path: str, tmp: str) -> dict:
    """rerun's verdicts on one file and, per topic, the data columns of the converted recording."""
    exe = shutil.which("rerun") or os.path.join(os.path.dirname(sys.executable), "rerun")
    if not os.path.exists(exe):
        return {"rerun": "not installed"}
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    rrd = os.path.join(tmp, os.path.basename(path) + ".rrd")

    def run(*args):
        r = subprocess.run([exe, *args], capture_output=True, text=True, timeout=120, env=env)
        return r.returncode, re.sub(r"\x1b\[[0-9;]*m", "", r.stdout + r.stderr)

    version = run("--version")[1].split()[1]
    check_rc, check_out = run("mcap", "check", "--full", path)
    conv_rc, _ = run("mcap", "convert", path, "-o", rrd)
    verify_rc, _ = run("rrd", "verify", rrd) if conv_rc == 0 else (None, "")
    columns: dict[str, list[str]] = {}
    if conv_rc == 0:
        for m in re.finditer(r"- (/\S+) - data columns: \[([^\]]*)\]", run("rrd", "print", rrd)[1]):
            topic, cols = m.group(1), m.group(2).split()
            if not topic.startswith("/__") and not any(c.startswith("McapChannel:") for c in cols):
                columns[topic] = sorted(set(columns.get(topic, [])) | set(cols))
    issues = [ln.strip() for ln in check_out.splitlines() if ln.strip().startswith(("warn", "error", "fail"))]
    return {"rerun": version, "check_full_rc": check_rc, "check_issues": issues, "convert_rc": conv_rc,
            "rrd_verify_rc": verify_rc, "rrd_bytes": os.path.getsize(rrd) if conv_rc == 0 else None,
            "columns": columns}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", action="append", default=[], help="run folder whose episodes are measured (repeatable; "
                                                               "default: make one)")
    ap.add_argument("--episodes", type=int, default=16, help="at most this many episodes of each run")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats per episode, encoding and variant")
    ap.add_argument("--old", default=OLD_COMMIT, help="commit of the old encoder")
    ap.add_argument("--out", default="benchmarks/results/mcap_encoding_cpu.json")
    args = ap.parse_args()

    from mcap_profile import breakdown, compression_options

    from radar_mjx.datasets.episode import MCAP_ENCODINGS, encode_episode, read_episode, write_episode

    tmp = tempfile.mkdtemp(prefix="mcap_encoding_")
    try:
        old = load_old(args.old, tmp)
        runs = args.run or [make_run(os.path.join(tmp, "run"))]
        paths, eps = load_episodes(runs, args.episodes)
        olds = [as_old(old, ep) for ep in eps]
        variants = {"old": lambda i, e: old.encode_episode(olds[i], e), "new": lambda i, e: encode_episode(eps[i], e)}
        for e in MCAP_ENCODINGS:                 # warm-up: imports, schema caches
            for fn in variants.values():
                fn(0, e)
        rows = {e: {v: [] for v in variants} | {"identical": [], "bytes": [], "transfer_cpu_s": [],
                                                "read_cpu_s": [], "exact": []} for e in MCAP_ENCODINGS}
        files = {}
        for i, ep in enumerate(eps):
            for e in MCAP_ENCODINGS:
                r = rows[e]
                order = list(variants) if i % 2 == 0 else list(variants)[::-1]
                for v in order:
                    r[v].append(cpu_s(lambda: variants[v](i, e), args.repeats))
                data, res = encode_episode(ep, e)
                r["identical"].append(data == old.encode_episode(olds[i], e)[0])
                r["bytes"].append(res.num_bytes)
                r["transfer_cpu_s"].append(cpu_s(lambda: pickle.loads(pickle.dumps((data, res))) and
                                                 pickle.loads(pickle.dumps(ep)), args.repeats))
                path = os.path.join(tmp, f"{e}_{i:03d}.mcap")
                write_episode(path, encoded=(data, res))
                files.setdefault(e, path)
                r["read_cpu_s"].append(cpu_s(lambda: read_episode(path), args.repeats))
                r["exact"].append(same_arrays(ep, read_episode(path)))
        summary = {}
        for e, r in rows.items():
            n = len(r["bytes"])
            s = {f"{v}_encode_cpu_s_per_episode": sum(r[v]) / n for v in variants}
            s |= {"episodes": n, "old_over_new": s["old_encode_cpu_s_per_episode"] / s["new_encode_cpu_s_per_episode"],
                  "all_identical": all(r["identical"]), "bytes_per_episode": sum(r["bytes"]) / n,
                  "transfer_cpu_s_per_episode": sum(r["transfer_cpu_s"]) / n,
                  "read_cpu_s_per_episode": sum(r["read_cpu_s"]) / n, "all_exact": all(r["exact"])}
            summary[e] = s
        sample = eps[:: max(1, len(eps) // 6)]
        parts = {e: breakdown(old, [as_old(old, x) for x in sample], sample, e) for e in MCAP_ENCODINGS}
        comp = compression_options(sample)
        rerun = {e: rerun_checks(files[e], tmp) for e in MCAP_ENCODINGS}
        steps = [ep.num_steps for ep in eps]
        out = {"benchmark": "mcap_encoding", "date": time.strftime("%Y-%m-%d %H:%M:%S"), "env": environment(),
               "versions": _versions(), "old_commit": args.old,
               "runs": [os.path.abspath(r) for r in args.run] or ["generated: " + " ".join(GEN_ARGS)],
               "repeats": args.repeats, "episodes": [os.path.relpath(p, os.path.dirname(os.path.dirname(p)))
                                                     for p in paths],
               "episode_steps": {"min": min(steps), "max": max(steps), "mean": sum(steps) / len(steps)},
               "episode_sha256": [hashlib.sha256(encode_episode(ep)[0]).hexdigest()[:16] for ep in eps],
               "summary": summary, "breakdown": parts, "compression_options": comp, "rerun": rerun,
               "per_episode": rows}
        write_json(args.out, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _print(eps, steps, args, summary, parts, comp, rerun)


def _print(eps, steps, args, summary, parts, comp, rerun) -> None:
    print(f"{len(eps)} episodes, {min(steps)}-{max(steps)} steps, {args.repeats} repeats, CPU-s = process time")
    print(f"{'encoding':<9} {'old CPU-s/ep':>13} {'new CPU-s/ep':>13} {'old/new':>8} {'identical':>9} "
          f"{'bytes/ep':>10} {'transfer':>9} {'read':>8} exact")
    for e, s in summary.items():
        print(f"{e:<9} {s['old_encode_cpu_s_per_episode']:>13.4f} {s['new_encode_cpu_s_per_episode']:>13.4f} "
              f"{s['old_over_new']:>7.2f}x {str(s['all_identical']):>9} {s['bytes_per_episode']:>10.0f} "
              f"{s['transfer_cpu_s_per_episode']:>9.4f} {s['read_cpu_s_per_episode']:>8.4f} {s['all_exact']}")
    for e, p in parts.items():
        for v in ("old", "new"):
            b = p[v]
            print(f"{e} {v} ms/ep: " + ", ".join(f"{k} {x * 1e3:.2f}" for k, x in b["stages"].items())
                  + " | topics: " + ", ".join(f"{t} {x * 1e3:.2f}" for t, x in b["topics"].items()))
    print("compression of the new chunks (ms/ep, bytes/ep): " + ", ".join(
        f"{k} {c['cpu_s_per_episode'] * 1e3:.2f} / {c['bytes_per_episode']:.0f}" for k, c in comp.items()))
    for e, r in rerun.items():
        print(f"rerun {r.get('rerun')} {e}: check --full rc={r.get('check_full_rc')} convert rc={r.get('convert_rc')} "
              f"verify rc={r.get('rrd_verify_rc')}")
    print(f"wrote {args.out}")


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("mcap", "protobuf", "foxglove-schemas-protobuf", "zstandard", "lz4", "rerun-sdk", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    from google.protobuf.internal import api_implementation

    out["protobuf_backend"] = api_implementation.Type()
    return out


if __name__ == "__main__":
    main()
