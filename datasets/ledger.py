"""The run ledger: an append-only record of every episode a run commits, and crash recovery.

A run folder's `ledger.jsonl` gets one fsynced JSON line per event, in this order per episode:

    1. the episode is written to `episodes/episode_NNNNNN.mcap.tmp-<pid>` and fsynced
    2. ledger row {"event": "commit", "episode_index", "seed", "world", "task", "kind", "loop_index",
       "outcome": {verdict, ground_truth, fsm_path}, "file", "sha256", "manifest": <manifest row>}
    3. rename to the final name (atomic), fsync the folder
    4. the manifest row is appended to `manifest.jsonl`

so whatever instant a process dies at, the ledger names every file that can exist under a final
name (the reverse need not hold for one episode: killed between 2 and 3), and the manifest lists
a prefix of the ledger's episodes (killed between 3 and 4: one behind). `recover(run)` brings
the folder back to `manifest == committed ledger rows == final files`:

- a torn last line (killed mid-append) of the ledger or the manifest is cut off;
- a committed episode whose final file is missing but whose complete temporary file is there
  (killed between 2 and 3) is renamed into place; if neither is there, an "abort" row says so;
- every other temporary file is deleted (killed during 1: never committed);
- a final-named file of an episode the ledger drops (killed mid `runs drop`) goes to `dropped/`;
- a final-named file the ledger does not commit, or whose SHA-256 differs from the ledger's, is
  moved to `quarantine/` (nothing this package writes can produce one);
- `manifest.jsonl` is rewritten (atomically) as the committed rows in ledger order.

Other events: "drop" (`radar-mjx runs drop` removed the episode), "abort" (see above),
"session" (a generate process started: its pid, whether it resumed).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil

from .files import write_jsonl_atomic
from .library import file_sha256

LEDGER = "ledger.jsonl"
MANIFEST = "manifest.jsonl"
EPISODES = "episodes"
FAILURES = "failures.jsonl"   # one row per attempt that stored nothing (radar_mjx/outcomes.py)
QUARANTINE = "quarantine"
DROPPED = "dropped"
_TMP_INFIX = ".tmp-"


def read_jsonl(path: str) -> tuple[list[dict], int]:
    """Rows of a JSON-lines file and the byte length of its complete prefix.

    A last line without its newline is a torn append (the process died mid-write; each row is
    one write of JSON + newline) and is not returned; a bad complete line raises ValueError.
    """
    if not os.path.exists(path):
        return [], 0
    with open(path, "rb") as f:
        data = f.read()
    rows, pos = [], 0
    lines = data.split(b"\n")
    for i, line in enumerate(lines[:-1]):   # lines[-1]: text after the final newline = torn (or empty)
        if line.strip():
            try:
                rows.append(json.loads(line))
            except ValueError:
                raise ValueError(f"{path}: line {i + 1} is not JSON (damaged, not a torn append)")
        pos += len(line) + 1
    return rows, pos


def _cut_torn_tail(path: str) -> bool:
    """Truncate a JSON-lines file to its complete prefix; True if something was cut."""
    if not os.path.exists(path):
        return False
    _, good = read_jsonl(path)
    if good == os.path.getsize(path):
        return False
    with open(path, "r+b") as f:
        f.truncate(good)
        f.flush()
        os.fsync(f.fileno())
    return True


def _append(path: str, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _index_of(name: str) -> int | None:
    """episode_000042.mcap -> 42 (None for other names)."""
    stem = name[len("episode_"):-len(".mcap")] if name.startswith("episode_") and name.endswith(".mcap") else ""
    return int(stem) if stem.isdigit() else None


@dataclasses.dataclass
class LedgerState:
    """What a ledger says now. committed: episode_index -> manifest row, in ledger order.
    dropped: indices removed by `runs drop` (a resumed run does not write them again).
    aborted: indices committed by a process that died before its file existed."""

    committed: dict[int, dict]
    dropped: set[int]
    aborted: set[int]


def load_state(run_dir: str) -> LedgerState:
    rows, _ = read_jsonl(os.path.join(run_dir, LEDGER))
    committed: dict[int, dict] = {}
    dropped: set[int] = set()
    aborted: set[int] = set()
    for r in rows:
        ev, idx = r.get("event"), r.get("episode_index")
        if ev == "commit":
            committed[int(idx)] = r["manifest"]
            aborted.discard(int(idx))
        elif ev == "drop":
            committed.pop(int(idx), None)
            dropped.add(int(idx))
        elif ev == "abort":
            committed.pop(int(idx), None)
            aborted.add(int(idx))
    return LedgerState(committed, dropped, aborted)


class Ledger:
    """Appends fsynced rows to `<run>/ledger.jsonl` (thread-safe enough for one writer thread)."""

    def __init__(self, run_dir: str):
        self.run_dir = run_dir
        self.path = os.path.join(run_dir, LEDGER)

    def commit(self, manifest_row: dict) -> None:
        """Record an episode as committed; call after its temporary file is fsynced, before the rename."""
        r = manifest_row
        _append(self.path, {
            "event": "commit", "episode_index": r["episode_index"], "seed": r["seed"], "world": r["world"],
            "task": r["task"], "kind": r["kind"], "loop_index": r["loop_index"],
            "outcome": {"verdict": r["verdict"], "ground_truth": r["ground_truth"], "fsm_path": r["fsm_path"]},
            "file": r["file"], "sha256": r["sha256"], "manifest": r})

    def drop(self, index: int, file: str, reason: str) -> None:
        _append(self.path, {"event": "drop", "episode_index": int(index), "file": file, "reason": reason})

    def abort(self, index: int, reason: str) -> None:
        _append(self.path, {"event": "abort", "episode_index": int(index), "reason": reason})

    def session(self, **info) -> None:
        _append(self.path, {"event": "session", **info})


def write_manifest(run_dir: str, rows: list[dict]) -> None:
    """Replace `manifest.jsonl` atomically with `rows` (temp file, fsync, rename)."""
    write_jsonl_atomic(os.path.join(run_dir, MANIFEST), rows)


@dataclasses.dataclass(frozen=True)
class Recovery:
    """What `recover` found and did (counts), and the ledger state after it."""

    state: LedgerState
    torn_lines_cut: int
    renamed_into_place: int
    temp_files_removed: int
    quarantined: tuple[str, ...]
    aborted: int
    manifest_rows_added: int
    migrated_from_manifest: int

    def report(self) -> dict:
        return {"committed": len(self.state.committed), "dropped": len(self.state.dropped),
                "torn_lines_cut": self.torn_lines_cut, "renamed_into_place": self.renamed_into_place,
                "temp_files_removed": self.temp_files_removed, "quarantined": list(self.quarantined),
                "aborted": self.aborted, "manifest_rows_added": self.manifest_rows_added,
                "migrated_from_manifest": self.migrated_from_manifest}


def recover(run_dir: str) -> Recovery:
    """Make `manifest == committed ledger rows == final files` after a crash (see module docstring)."""
    ledger = Ledger(run_dir)
    man_path = os.path.join(run_dir, MANIFEST)
    ep_dir = os.path.join(run_dir, EPISODES)
    torn = int(_cut_torn_tail(ledger.path)) + int(_cut_torn_tail(man_path))
    manifest, _ = read_jsonl(man_path)
    migrated = 0
    if not os.path.exists(ledger.path) and manifest:
        # A run folder from before the ledger: its manifest rows become commit rows (if the file is intact).
        for r in manifest:
            p = os.path.join(run_dir, r["file"])
            if os.path.exists(p) and file_sha256(p) == r["sha256"]:
                ledger.commit(r)
                migrated += 1
    state = load_state(run_dir)
    renamed = aborted = 0
    temps = sorted(f for f in os.listdir(ep_dir) if _TMP_INFIX in f) if os.path.isdir(ep_dir) else []
    for idx, row in list(state.committed.items()):
        final = os.path.join(run_dir, row["file"])
        if os.path.exists(final):
            continue
        base = os.path.basename(final) + _TMP_INFIX
        for t in [t for t in temps if t.startswith(base)]:
            tp = os.path.join(ep_dir, t)
            if file_sha256(tp) == row["sha256"]:
                os.replace(tp, final)
                temps.remove(t)
                renamed += 1
                break
        else:
            ledger.abort(idx, "file missing after a crash (never renamed into place)")
            del state.committed[idx]
            state.aborted.add(idx)
            aborted += 1
    removed = 0
    for t in temps:
        try:
            os.unlink(os.path.join(ep_dir, t))
            removed += 1
        except FileNotFoundError:
            pass
    quarantined = []
    listed = {os.path.basename(r["file"]): r for r in state.committed.values()}
    if os.path.isdir(ep_dir):
        for f in sorted(os.listdir(ep_dir)):
            if not f.endswith(".mcap"):
                continue
            row = listed.get(f)
            p = os.path.join(ep_dir, f)
            if row is None and _index_of(f) in state.dropped:   # killed mid `runs drop`: finish the move
                os.makedirs(os.path.join(run_dir, DROPPED), exist_ok=True)
                os.replace(p, os.path.join(run_dir, DROPPED, f))
                continue
            if row is None or file_sha256(p) != row["sha256"]:
                os.makedirs(os.path.join(run_dir, QUARANTINE), exist_ok=True)
                shutil.move(p, os.path.join(run_dir, QUARANTINE, f))
                quarantined.append(f)
                if row is not None:
                    idx = int(row["episode_index"])
                    ledger.abort(idx, "file differs from the ledger's sha256 (moved to quarantine/)")
                    del state.committed[idx]
                    state.aborted.add(idx)
                    aborted += 1
    rows = list(state.committed.values())
    added = max(0, len(rows) - len(manifest))
    if rows != manifest:
        write_manifest(run_dir, rows)
    if os.path.isdir(ep_dir):
        fd = os.open(ep_dir, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    return Recovery(state, torn, renamed, removed, tuple(quarantined), aborted, added, migrated)


def check(run_dir: str) -> dict:
    """Read-only consistency report: manifest rows vs ledger commits vs files under final names."""
    manifest, man_good = read_jsonl(os.path.join(run_dir, MANIFEST))
    state = load_state(run_dir)
    ep_dir = os.path.join(run_dir, EPISODES)
    files = sorted(f for f in os.listdir(ep_dir) if f.endswith(".mcap")) if os.path.isdir(ep_dir) else []
    temps = sorted(f for f in os.listdir(ep_dir) if _TMP_INFIX in f) if os.path.isdir(ep_dir) else []
    man_files = sorted(os.path.basename(r["file"]) for r in manifest)
    led_files = sorted(os.path.basename(r["file"]) for r in state.committed.values())
    return {"manifest_rows": len(manifest), "ledger_committed": len(state.committed), "files": len(files),
            "temp_files": len(temps), "manifest_equals_files": man_files == files,
            "files_not_in_ledger": sorted(set(files) - set(led_files)),
            "manifest_not_in_ledger": sorted(set(man_files) - set(led_files))}
