"""Episode MCAP encodings side by side on the same episodes: protobuf vs JSON (issue 15 item 3).

    python benchmarks/mcap_encoding.py                          # makes its own small cpu run first
    python benchmarks/mcap_encoding.py --run runs/20261217-1200 --episodes 16 --repeats 7

The episodes are a run's stored episodes (read once). Without `--run`, a small `generate` run on
the `cpu` engine with JAX on the CPU is made first (container_block + stack_block, seed 0, 4
worlds, stopped by work: the same episodes on any machine up to floating-point differences between
CPUs, so rows of different machines compare the same data; `per_episode.json.bytes` in the JSON
shows whether they did).

For each episode and each encoding, in one process, the encodings alternating in order per repeat:
- encode CPU-s: `time.process_time()` around `encode_episode(ep, encoding)` (messages, zstd
  chunks, the MCAP container), the median of `--repeats`; also the message-building share alone;
- bytes: the file's size;
- read-back CPU-s: `read_episode(path)` (CRCs checked, every array decoded), median of repeats;
  the arrays read back are checked bit-equal to the episode's.
Then `rerun mcap check --full`, `rerun mcap convert` and `rerun rrd verify` on one file of each
encoding, with what the converter made of each topic (its data columns). Prints a table and writes
JSON (`--out`, default benchmarks/results/mcap_encoding_cpu.json).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")   # CPU work only; the made run's executor runs on CPU too

from _common import environment, write_json  # noqa: E402

GEN_ARGS = ["--worlds", "4", "--task", "container_block,stack_block", "--episodes", "8", "--duration-s", "0",
            "--max-control-steps", "8000", "--engine", "cpu", "--seed", "0", "--mcap-encoding", "json",
            "--no-progress"]


def make_run(out: str) -> str:
    from radar_mjx import cli

    if cli.main(["generate", *GEN_ARGS, "--out", out]) != 0:
        sys.exit("mcap_encoding: the generate run failed")
    return out


def load_episodes(run: str, n: int):
    from radar_mjx.datasets.episode import read_episode

    d = os.path.join(run, "episodes")
    files = sorted(f for f in os.listdir(d) if f.endswith(".mcap"))[:n]
    if not files:
        sys.exit(f"mcap_encoding: no episodes in {d}")
    return [read_episode(os.path.join(d, f)) for f in files]


def cpu_s(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        out.append(time.process_time() - t)
    return out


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
    ap.add_argument("--run", default="", help="run folder whose episodes are measured (default: make one)")
    ap.add_argument("--episodes", type=int, default=16, help="at most this many episodes of the run")
    ap.add_argument("--repeats", type=int, default=7, help="timed repeats per episode and encoding")
    ap.add_argument("--out", default="benchmarks/results/mcap_encoding_cpu.json")
    args = ap.parse_args()

    from radar_mjx.datasets.episode import MCAP_ENCODINGS, encode_episode, read_episode, write_episode
    from radar_mjx.datasets.episode.model import CODECS

    tmp = tempfile.mkdtemp(prefix="mcap_encoding_")
    try:
        run = args.run or make_run(os.path.join(tmp, "run"))
        eps = load_episodes(run, args.episodes)
        codecs = {e: CODECS[e]() for e in MCAP_ENCODINGS}
        for e in MCAP_ENCODINGS:                 # warm-up: imports, schema caches
            encode_episode(eps[0], e)
        rows = {e: {"encode_cpu_s": [], "messages_cpu_s": [], "bytes": [], "read_cpu_s": [], "exact": []}
                for e in MCAP_ENCODINGS}
        files = {}
        for i, ep in enumerate(eps):
            order = MCAP_ENCODINGS if i % 2 == 0 else MCAP_ENCODINGS[::-1]
            for e in order:
                r = rows[e]
                r["encode_cpu_s"].append(statistics.median(cpu_s(lambda: encode_episode(ep, e), args.repeats)))
                r["messages_cpu_s"].append(statistics.median(
                    cpu_s(lambda: list(codecs[e].messages(ep)), args.repeats)))
                path = os.path.join(tmp, f"{e}_{i:03d}.mcap")
                res = write_episode(path, ep, encoding=e)
                files.setdefault(e, path)
                r["bytes"].append(res.num_bytes)
                r["read_cpu_s"].append(statistics.median(cpu_s(lambda: read_episode(path), args.repeats)))
                r["exact"].append(same_arrays(ep, read_episode(path)))
        summary = {}
        for e, r in rows.items():
            n = len(r["bytes"])
            summary[e] = {"episodes": n,
                          "encode_cpu_s_per_episode": sum(r["encode_cpu_s"]) / n,
                          "messages_cpu_s_per_episode": sum(r["messages_cpu_s"]) / n,
                          "bytes_per_episode": sum(r["bytes"]) / n,
                          "read_cpu_s_per_episode": sum(r["read_cpu_s"]) / n,
                          "all_exact": all(r["exact"])}
        j, p = summary["json"], summary["protobuf"]
        ratio = {"encode_json_over_protobuf": j["encode_cpu_s_per_episode"] / p["encode_cpu_s_per_episode"],
                 "bytes_protobuf_over_json": p["bytes_per_episode"] / j["bytes_per_episode"],
                 "read_json_over_protobuf": j["read_cpu_s_per_episode"] / p["read_cpu_s_per_episode"]}
        rerun = {e: rerun_checks(files[e], tmp) for e in MCAP_ENCODINGS}
        steps = [ep.num_steps for ep in eps]
        out = {"benchmark": "mcap_encoding", "date": time.strftime("%Y-%m-%d %H:%M:%S"), "env": environment(),
               "versions": _versions(), "run": os.path.abspath(args.run) if args.run else "generated: " + " ".join(GEN_ARGS),
               "repeats": args.repeats, "episode_steps": {"min": min(steps), "max": max(steps),
                                                          "mean": sum(steps) / len(steps)},
               "points_per_cloud": eps[0].num_points, "clouds_per_episode": eps[0].points.shape[0],
               "summary": summary, "ratios": ratio, "rerun": rerun, "per_episode": rows}
        write_json(args.out, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"{len(eps)} episodes, {min(steps)}-{max(steps)} steps, {args.repeats} repeats, CPU-s = process time")
    print(f"{'encoding':<9} {'encode CPU-s/ep':>16} {'(messages)':>11} {'bytes/ep':>10} {'read CPU-s/ep':>14} exact")
    for e, s in summary.items():
        print(f"{e:<9} {s['encode_cpu_s_per_episode']:>16.4f} {s['messages_cpu_s_per_episode']:>11.4f} "
              f"{s['bytes_per_episode']:>10.0f} {s['read_cpu_s_per_episode']:>14.4f} {s['all_exact']}")
    print(f"encode json/protobuf {ratio['encode_json_over_protobuf']:.2f}x, bytes protobuf/json "
          f"{ratio['bytes_protobuf_over_json']:.2f}, read json/protobuf {ratio['read_json_over_protobuf']:.2f}x")
    for e, r in rerun.items():
        print(f"rerun {r.get('rerun')} {e}: check --full rc={r.get('check_full_rc')} convert rc={r.get('convert_rc')} "
              f"verify rc={r.get('rrd_verify_rc')}; " + ", ".join(f"{t}: {' '.join(c)}" for t, c in
                                                               sorted(r.get("columns", {}).items())))
    print(f"wrote {args.out}")


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("mcap", "protobuf", "foxglove-schemas-protobuf", "zstandard", "rerun-sdk", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    from google.protobuf.internal import api_implementation

    out["protobuf_backend"] = api_implementation.Type()
    return out


if __name__ == "__main__":
    main()
