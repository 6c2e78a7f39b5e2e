"""`<run>/progress.jsonl`: the run's timeline, one appended JSON row every few seconds of the loop.

    {"session": 0, "wall_s": 12.3, "unix_s": 1765634400.1, "control_steps": 800, "stored": 40, "D": 18,
     "E": 4, "discarded_forward": 3, "gated": 0, "forward_attempts": 25, "forward_successes": 22,
     "reverse_attempts": 22, "reverse_successes": 18, "rss_mb": 912.4, "children_rss_mb": 310.2,
     "device_bytes_in_use": null, "final": false}

wall_s counts from the start of `Factory.run` (the origin of summary.json's wall_s); control_steps
is per world; stored counts episodes queued for writing (the progress bar's number); D / E are
dual / single storage events; rss_mb is the factory process's resident memory and children_rss_mb
its encoder processes' (MiB); device_bytes_in_use sums `Device.memory_stats()` over the local
devices (None where JAX does not report it, e.g. CPU). The last row of a session has final=true.
A resumed run appends rows with the next session number (a resume re-derives the run from its
start, so its wall_s starts again at 0). A diagnostic file: rows are flushed, not fsynced, and a
torn last line is skipped by `read_progress`.
"""

from __future__ import annotations

import json
import os
import time

PROGRESS = "progress.jsonl"
EVERY_S = 5.0   # seconds of wall time between rows


def rss_mb(pid: int | str = "self") -> float | None:
    """Resident memory of a process (MiB) from /proc; None where /proc is not there."""
    try:
        with open(f"/proc/{pid}/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def children_rss_mb() -> float | None:
    """Summed resident memory of this process's direct children (MiB); None where /proc lacks it."""
    total, found = 0.0, False
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return None
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/children") as f:
                pids = f.read().split()
        except OSError:
            continue
        found = True
        total += sum(m for m in (rss_mb(p) for p in pids) if m is not None)
    return total if found else None


def device_bytes_in_use() -> int | None:
    """Bytes in use summed over JAX's local devices; None where no device reports memory stats (CPU)."""
    try:
        import jax

        stats = [d.memory_stats() for d in jax.local_devices()]
    except Exception:   # a backend without the call: memory is "not known", never an error
        return None
    used = [s["bytes_in_use"] for s in stats if s and "bytes_in_use" in s]
    return int(sum(used)) if used else None


class ProgressLog:
    """Appends a row to `<run_dir>/progress.jsonl` at most every `every_s` seconds (and at `final`)."""

    def __init__(self, run_dir: str, t_start: float, every_s: float = EVERY_S):
        """t_start: `time.perf_counter()` at the start of the run (the origin of wall_s)."""
        self.path = os.path.join(run_dir, PROGRESS)
        self.t_start = t_start
        self.every_s = every_s
        self.last = -float("inf")
        rows = read_progress(run_dir)
        self.session = int(rows[-1].get("session", 0)) + 1 if rows else 0
        # A torn last line (killed mid-append) must not swallow the next row.
        self._newline = os.path.exists(self.path) and os.path.getsize(self.path) > 0 and not _ends_with_newline(self.path)

    def tick(self, control_steps: int, counts, state, final: bool = False) -> None:
        """Write a row if `every_s` passed since the last one (always when final).

        counts: the factory's records.RunCounters (stored, D, E, discarded_forward, gated); state: its GroupStates
        (their fwd_ok / rev_ok lists of finished forward / reverse outcomes)."""
        now = time.perf_counter()
        if not final and now - self.last < self.every_s:
            return
        self.last = now
        fo = [ok for s in state for ok in s.fwd_ok]
        ro = [ok for s in state for ok in s.rev_ok]
        row = {"session": self.session, "wall_s": round(now - self.t_start, 3), "unix_s": round(time.time(), 3),
               "control_steps": int(control_steps),
               **{k: int(getattr(counts, k)) for k in ("stored", "D", "E", "discarded_forward", "gated")},
               "forward_attempts": len(fo), "forward_successes": int(sum(fo)),
               "reverse_attempts": len(ro), "reverse_successes": int(sum(ro)),
               "rss_mb": _round(rss_mb()), "children_rss_mb": _round(children_rss_mb()),
               "device_bytes_in_use": device_bytes_in_use(), "final": bool(final)}
        try:
            with open(self.path, "a") as f:
                f.write(("\n" if self._newline else "") + json.dumps(row) + "\n")
            self._newline = False
        except OSError:   # a diagnostic: a full disk must not end the run (its episodes fail loudly on their own)
            pass


def read_progress(run_dir: str) -> list[dict]:
    """The rows of `<run_dir>/progress.jsonl` ([] if absent); lines that are not JSON objects are skipped."""
    path = os.path.join(run_dir, PROGRESS)
    if not os.path.exists(path):
        return []
    rows = []
    with open(path) as f:
        for line in f:
            try:
                r = json.loads(line)
            except ValueError:
                continue   # a torn line
            if isinstance(r, dict) and "wall_s" in r:
                rows.append(r)
    return rows


def _ends_with_newline(path: str) -> bool:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 1)
