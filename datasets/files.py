"""Atomic file writes shared by the run folder, the library index and the factory's JSON files."""

from __future__ import annotations

import json
import os
from typing import Any, Iterable


def write_json_atomic(path: str, obj: Any, *, indent: int | None = 1) -> None:
    """Write `obj` as JSON to `path` atomically: `<path>.tmp`, fsync, rename (no torn file under `path`)."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=indent)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_jsonl_atomic(path: str, rows: Iterable[dict]) -> None:
    """Replace the JSON-lines file `path` with `rows`, one per line, atomically (temp file, fsync, rename)."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
