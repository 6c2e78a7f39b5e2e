"""Helpers of the factory tests (a uniquely named module: `conftest` names collide across folders)."""

import os

from radar_mjx.datasets.episode import read_episode
from radar_mjx.datasets.ledger import load_state, read_jsonl

# 2 worlds of one task, stopped after exactly 2 stored episodes (the tick that stores them finishes two D
# pairs at control step 800 with seed 0: world 0's is stored, world 1's dropped by the quota, radar_mjx/quotas.py).
# The step bound is a guard by work, never by the machine's speed.
ARGS = ["--worlds", "2", "--task", "container_block", "--episodes", "2", "--duration-s", "0",
        "--max-control-steps", "6000", "--no-progress", "--no-report"]


def manifest(run: str) -> list[dict]:
    return read_jsonl(os.path.join(run, "manifest.jsonl"))[0]


def final_files(run: str) -> list[str]:
    d = os.path.join(run, "episodes")
    return sorted(f for f in os.listdir(d) if f.endswith(".mcap")) if os.path.isdir(d) else []


def assert_crash_consistent(run: str) -> None:
    """What must hold at ANY instant, even right after a SIGKILL: every file under a final name is a
    complete episode (reads back, CRCs checked) that the ledger commits with that sha256; the manifest
    lists a prefix of the ledger's episodes, each on disk; at most one committed episode (the one being
    renamed) lacks its final file."""
    state = load_state(run)
    by_name = {os.path.basename(r["file"]): r for r in state.committed.values()}
    files = final_files(run)
    for f in files:
        assert f in by_name, f"{f} is under a final name but not committed in the ledger"
        read_episode(os.path.join(run, "episodes", f))
    rows = manifest(run)
    assert [r["episode_index"] for r in rows] == list(state.committed)[:len(rows)]
    assert all(os.path.basename(r["file"]) in files for r in rows)
    assert len(set(by_name) - set(files)) <= 1


def assert_consistent(run: str) -> None:
    """After a clean end or a recovery: manifest == committed ledger rows == final files, no temp files."""
    state = load_state(run)
    rows = manifest(run)
    assert rows == list(state.committed.values())
    assert final_files(run) == sorted(os.path.basename(r["file"]) for r in rows)
    assert not [f for f in os.listdir(os.path.join(run, "episodes")) if ".tmp-" in f]
