"""`radar-mjx view RUN`: write an .rrd (rerun) of a run's stored episodes, headless.

    radar-mjx view runs/20261213-150000 --out run.rrd --worlds 0,1
    rerun run.rrd
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Annotated

import tyro

from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    run: Annotated[str, tyro.conf.Positional]
    """Run folder written by `radar-mjx generate`."""
    out: str = ""
    """Output .rrd (default: RUN/run.rrd)."""
    worlds: str = ""
    """Comma-separated world indices to include (default: all)."""
    max_episodes: int = 50
    """At most this many episodes (files are large in rerun's format)."""

    def validate(self) -> None:
        if not os.path.exists(os.path.join(self.run, "manifest.jsonl")):
            raise UsageError(f"RUN: {self.run!r} has no manifest.jsonl (not a run folder, or nothing stored yet)")
        if self.out and not self.out.endswith(".rrd"):
            raise UsageError(f"--out must end in .rrd, got {self.out!r}")
        if self.max_episodes <= 0:
            raise UsageError("--max-episodes must be positive")


def run(cfg: ViewConfig) -> dict:
    from radar_mjx.viz import episodes_to_rrd

    with open(os.path.join(cfg.run, "manifest.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    if cfg.worlds:
        keep = {int(w) for w in cfg.worlds.split(",")}
        rows = [r for r in rows if r["world"] in keep]
    if not rows:
        raise UsageError("no stored episodes match")
    out = cfg.out or os.path.join(cfg.run, "run.rrd")
    return episodes_to_rrd([os.path.join(cfg.run, r["file"]) for r in rows], out, max_episodes=cfg.max_episodes)
