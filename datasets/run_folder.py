"""The run folder's one writer: episodes, ledger and manifest (`RunWriter`: open / add / discard / finalize).

    <run>/config.json         the resolved config (written by the factory's run setup, `write_json_atomic`)
    <run>/ledger.jsonl        append-only: a commit row per episode, fsynced BEFORE its rename (ledger.py)
    <run>/manifest.jsonl      one row per stored episode (written after the file is in place)
    <run>/episodes/*.mcap     one file per stored trajectory (atomic: temp name, then rename)
    <run>/failures.jsonl      append-only: one row per attempt that stored nothing, with its cause
                              (radar_mjx/outcomes.py; a resumed run rewrites it from its first row)
    <run>/planner_stats.json  per-task / per-skill success statistics
    <run>/summary.json        counts, yield, throughput, time by phase
    <run>/progress.jsonl      append-only timeline: a row every few seconds of the loop (wall time, control
                              steps, stored episodes, attempts, host RSS, device memory; radar_mjx/progress.py)
    <run>/report.html         plots and tables of the run (`radar-mjx report`; generate writes it at the end)

Per episode, in this order (crash safety, see ledger.py): temp file written and fsynced ->
ledger commit row fsynced -> rename -> manifest row appended and fsynced.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import threading
import time
from typing import Callable

from . import ledger as ledger_lib
from .episode import Episode, encode_episode, write_episode
from .episode.model import DEFAULT_ENCODING, MCAP_ENCODINGS

# build(index) -> (episode, manifest row without the file fields); run in an encoder thread.
Build = Callable[[int], tuple[Episode, dict]]

IN_FLIGHT_BYTES = 1 << 30   # episodes queued between add and commit hold at most this much (and at least one)


class _ByteBudget:
    """A counting semaphore over bytes: acquire(n) waits while others hold more than limit - n."""

    def __init__(self, limit: int):
        self.limit = int(limit)
        self.used = 0
        self.count = 0
        self.cond = threading.Condition()

    def acquire(self, n: int) -> float:
        """Take n bytes (always granted when nothing is held); returns the seconds waited."""
        t0 = time.perf_counter()
        with self.cond:
            while self.count and self.used + n > self.limit:
                self.cond.wait()
            self.used += n
            self.count += 1
        return time.perf_counter() - t0

    def release(self, n: int) -> None:
        with self.cond:
            self.used -= n
            self.count -= 1
            self.cond.notify_all()


class RunWriter:
    """Writes a run's episodes in the background; manifest order is episode-index order.

    Lifecycle (LeRobot's): `RunWriter.open(run_dir, ...)`, then `add(build)` per stored episode
    (returns its index), `discard(reason)` per recording that is not stored (counted only: nothing
    of it reached the writer), and `finalize()` (waits for every file, stops the pools; idempotent).

    On a resumed run, `committed` (index -> manifest row, from the ledger) are episodes already on
    disk: the re-derived episode is encoded and its sha256 compared, nothing is written; `dropped`
    indices (`runs drop`) are skipped.

    Two stages: encoders build and encode episodes concurrently (MCAP encoding is Python message
    building, protobuf or JSON serialization and zstd: with `processes` > 0 it runs in that many
    spawned processes, so it neither holds the stepping loop's GIL nor caps a 1,000-world run at one
    core), in the writer's `encoding` ("protobuf" or "json"); one commit thread then writes,
    commits and appends in episode-index order, so the manifest is the same whatever the number of
    encoders.
    """

    def __init__(self, run_dir: str, start_index: int = 0, committed: dict[int, dict] | None = None,
                 dropped: set[int] | None = None, processes: int = 0, encoding: str = DEFAULT_ENCODING,
                 in_flight_bytes: int = IN_FLIGHT_BYTES):
        if encoding not in MCAP_ENCODINGS:
            raise ValueError(f"unknown MCAP encoding {encoding!r}; known: {', '.join(MCAP_ENCODINGS)}")
        self.run_dir = run_dir
        self.encoding = encoding
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="radar-writer")
        self.encoders = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, processes),
                                                              thread_name_prefix="radar-encoder")
        self.procs = None
        if processes > 0:
            import multiprocessing

            from . import encoder

            # spawn, not fork: the parent holds JAX (and CUDA) threads that a forked child must not inherit.
            self.procs = concurrent.futures.ProcessPoolExecutor(
                max_workers=processes, mp_context=multiprocessing.get_context("spawn"), initializer=encoder.init_worker)
        self.lock = threading.Lock()
        # Backpressure by bytes, not count: lockstep worlds finish in bursts (64 worlds, 128 episodes
        # in one tick), and a count bound made the loop wait out each burst while the encoders then idled.
        self.in_flight = _ByteBudget(in_flight_bytes)
        self.next_index = start_index
        self.futures: list[concurrent.futures.Future] = []
        self.bytes = 0
        self.write_s = 0.0
        self.encode_s = 0.0
        self.wait_s = 0.0
        self.ledger = ledger_lib.Ledger(run_dir)
        self.committed = dict(committed or {})
        self.dropped = set(dropped or ())
        self.resume_counts = {"verified": 0, "mismatched": 0, "skipped_dropped": 0}
        self.discarded: dict[str, int] = {}
        self._finalized = False
        os.makedirs(os.path.join(run_dir, ledger_lib.EPISODES), exist_ok=True)

    @classmethod
    def open(cls, run_dir: str, *, committed: dict[int, dict] | None = None, dropped: set[int] | None = None,
             processes: int = 0, encoding: str = DEFAULT_ENCODING,
             in_flight_bytes: int = IN_FLIGHT_BYTES) -> "RunWriter":
        """A writer for `run_dir` (made if absent); `committed`/`dropped` come from `ledger.recover` on resume;
        `encoding`: the episodes' MCAP message encoding ("protobuf" or "json"); `in_flight_bytes`: how
        much the episodes queued between add and commit may hold before `add` blocks."""
        return cls(run_dir, 0, committed=committed, dropped=dropped, processes=processes, encoding=encoding,
                   in_flight_bytes=in_flight_bytes)

    def add(self, build: Build, nbytes: int = 1 << 20) -> int:
        """Queue one episode whose arrays hold about `nbytes`; blocks the caller while the queued
        episodes hold more than the writer's `in_flight_bytes` (the time blocked adds up in
        `wait_s`). Returns its episode index."""
        self._require_open("add")
        self.wait_s += self.in_flight.acquire(nbytes)
        with self.lock:
            idx = self.next_index
            self.next_index += 1
        enc = None if idx in self.dropped else self.encoders.submit(self._encode, build, idx)
        self.futures.append(self.pool.submit(self._write, idx, enc, nbytes))
        return idx

    def discard(self, reason: str) -> None:
        """Count a recording that is not stored (e.g. 'forward': a failed forward; 'gated')."""
        self._require_open("discard")
        self.discarded[reason] = self.discarded.get(reason, 0) + 1

    def _require_open(self, what: str) -> None:
        if self._finalized:
            raise RuntimeError(f"RunWriter.{what}: the writer of {self.run_dir} is finalized")

    def _encode(self, build: Build, idx: int):
        """(num_steps, manifest row without file fields, (bytes, WriteResult)) of episode idx."""
        t0 = time.perf_counter()
        ep, row = build(idx)
        if self.procs is not None:
            encoded = self.procs.submit(encode_episode, ep, self.encoding).result()
        else:
            encoded = encode_episode(ep, self.encoding)
        with self.lock:
            self.encode_s += time.perf_counter() - t0
        return ep.num_steps, row, encoded

    def _write(self, idx: int, enc, nbytes: int):
        try:
            return self._commit(idx, enc)
        finally:
            self.in_flight.release(nbytes)

    def _commit(self, idx: int, enc):
        t0 = time.perf_counter()
        if enc is None:
            self.resume_counts["skipped_dropped"] += 1
            return None
        num_steps, row, (data, res) = enc.result()
        rel = os.path.join(ledger_lib.EPISODES, f"episode_{idx:06d}.mcap")
        if idx in self.committed:     # resumed run: this episode is on disk already
            same = res.sha256 == self.committed[idx]["sha256"]
            self.resume_counts["verified" if same else "mismatched"] += 1
            return self.committed[idx]

        def full(res):
            return dict(row, episode_index=idx, file=rel, num_steps=num_steps, message_counts=res.message_counts,
                        bytes=res.num_bytes, sha256=res.sha256)

        res = write_episode(os.path.join(self.run_dir, rel), encoded=(data, res),
                            before_rename=lambda r: self.ledger.commit(full(r)))
        row = full(res)
        with self.lock:
            with open(os.path.join(self.run_dir, ledger_lib.MANIFEST), "a") as f:
                f.write(json.dumps(row) + "\n")
                f.flush()
                os.fsync(f.fileno())
            self.bytes += res.num_bytes
            self.write_s += time.perf_counter() - t0
        return row

    def drain(self) -> list[dict]:
        """Wait for every queued episode; their manifest rows (committed or verified) in index order."""
        rows = [r for r in (f.result() for f in self.futures) if r is not None]
        self.futures = []
        return rows

    def finalize(self) -> list[dict]:
        """Drain, then stop the writer's threads and processes. Idempotent; add/discard raise after it."""
        rows = self.drain()
        if not self._finalized:
            self._finalized = True
            self.pool.shutdown(wait=True)
            self.encoders.shutdown(wait=True)
            if self.procs is not None:
                self.procs.shutdown(wait=True)
        return rows
