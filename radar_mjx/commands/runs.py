"""`radar-mjx runs merge|drop|check|repair`: edit run folders, keeping ledger, manifest and files consistent.

    radar-mjx runs merge runs/a runs/b --out runs/ab            # new run: the episodes of both
    radar-mjx runs drop runs/a --where "kind=forward,storage=E"   # forward episodes whose reverse failed
    radar-mjx runs drop runs/a --where "false_success=true" --dry-run
    radar-mjx runs check runs/a                                 # manifest vs ledger vs files (read only)
    radar-mjx runs repair runs/a                                # crash recovery without resuming

`--where` is a comma-separated conjunction of `key=value` / `key!=value` tests on manifest rows;
`value` may list alternatives with `|` (`task=push_block|stack_block`). Keys: task, world, seed,
kind, loop_index, verdict, ground_truth, vqa_received, episode_index, plus `storage` (D or E: the
FSM path's last letter) and `false_success` (verdict true, ground truth false).

`drop` appends a "drop" row per episode to the ledger (fsynced) before it moves the file to
`<run>/dropped/` and rewrites the manifest atomically; a resumed run does not write dropped
episodes again. `merge` builds the new run under a temporary folder name (ledger row before each
file's rename, as generate does) and renames the folder at the end, so no partial run is ever
visible; episodes get new consecutive indices (the manifest row keeps `source`: run and index;
the file itself is copied byte for byte), and files with the same sha256 are stored once.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from typing import Annotated, Union

import tyro

from radar_mjx.datasets import ledger as L
from radar_mjx.errors import UsageError

WHERE_KEYS = ("task", "world", "seed", "kind", "loop_index", "verdict", "ground_truth", "vqa_received",
              "episode_index", "storage", "false_success")


def _is_run(path: str) -> bool:
    return os.path.isdir(path) and os.path.exists(os.path.join(path, "config.json"))


def _require_run(verb: str, path: str) -> None:
    if not _is_run(path):
        raise UsageError(f"runs {verb}: {path!r} is not a run folder (no config.json)")


def _need_consistent(run: str, flag: str) -> None:
    c = L.check(run)
    if not c["manifest_equals_files"] or c["files_not_in_ledger"] or c["temp_files"]:
        raise UsageError(f"{flag}: {run} is not consistent (manifest {c['manifest_rows']} rows, {c['files']} files, "
                         f"{c['temp_files']} temporary files); run `radar-mjx runs repair {run}` "
                         f"or `radar-mjx generate --resume {run}` first")


@dataclasses.dataclass(frozen=True)
class MergeConfig:
    """Merge run folders into a new one."""

    sources: Annotated[tuple[str, ...], tyro.conf.Positional]
    """Two or more run folders."""
    out: str
    """The new run folder (must not exist)."""

    def validate(self) -> None:
        if len(self.sources) < 2:
            raise UsageError(f"runs merge: give at least two run folders, got {len(self.sources)}")
        for s in self.sources:
            _require_run("merge", s)
        if len({os.path.realpath(s) for s in self.sources}) != len(self.sources):
            raise UsageError("runs merge: a run folder is named twice")
        if os.path.exists(self.out) and os.listdir(self.out):
            raise UsageError(f"--out: {self.out!r} already exists")


@dataclasses.dataclass(frozen=True)
class DropConfig:
    """Remove the episodes a filter selects from a run."""

    run: Annotated[str, tyro.conf.Positional]
    where: str
    """Filter, e.g. `kind=forward,storage=E` (see the module docstring)."""
    dry_run: bool = False
    """Only list what would be dropped."""

    def validate(self) -> None:
        _require_run("drop", self.run)
        parse_where(self.where)


@dataclasses.dataclass(frozen=True)
class CheckConfig:
    """Report manifest vs ledger vs files (read only)."""

    run: Annotated[str, tyro.conf.Positional]

    def validate(self) -> None:
        _require_run("check", self.run)


@dataclasses.dataclass(frozen=True)
class RepairConfig:
    """Crash recovery from the ledger (what `generate --resume` does first), without generating."""

    run: Annotated[str, tyro.conf.Positional]

    def validate(self) -> None:
        _require_run("repair", self.run)


RunsConfig = Union[
    Annotated[MergeConfig, tyro.conf.subcommand("merge")],
    Annotated[DropConfig, tyro.conf.subcommand("drop")],
    Annotated[CheckConfig, tyro.conf.subcommand("check")],
    Annotated[RepairConfig, tyro.conf.subcommand("repair")],
]


def _value(text: str):
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text)
    except ValueError:
        return text.strip()


def parse_where(where: str) -> list[tuple[str, bool, tuple]]:
    """`k=v1|v2,k2!=v` -> [(key, negated, values)]; UsageError naming --where on bad input."""
    tests = []
    for part in [p for p in where.split(",") if p.strip()]:
        neg = "!=" in part
        if not neg and "=" not in part:
            raise UsageError(f"--where: {part!r} is not key=value or key!=value")
        k, v = part.split("!=" if neg else "=", 1)
        k = k.strip()
        if k not in WHERE_KEYS:
            raise UsageError(f"--where: unknown key {k!r}; keys: {', '.join(WHERE_KEYS)}")
        tests.append((k, neg, tuple(_value(x) for x in v.split("|"))))
    if not tests:
        raise UsageError("--where: empty filter (give e.g. kind=forward,storage=E)")
    return tests


def _field(row: dict, key: str):
    if key == "storage":
        return row["fsm_path"][-1] if row["fsm_path"] else ""
    if key == "false_success":
        return bool(row["verdict"] and not row["ground_truth"])
    return row.get(key)


def matches(row: dict, tests) -> bool:
    return all((_field(row, k) in vals) != neg for k, neg, vals in tests)


def drop(cfg: DropConfig) -> dict:
    run = os.path.abspath(cfg.run)
    if not cfg.dry_run:
        L.recover(run)      # a crash (of generate, or of an earlier drop) is repaired first
    tests = parse_where(cfg.where)
    state = L.load_state(run)
    hit = [r for r in state.committed.values() if matches(r, tests)]
    if cfg.dry_run:
        return {"run": run, "would_drop": len(hit), "of": len(state.committed),
                "files": [r["file"] for r in hit]}
    led = L.Ledger(run)
    os.makedirs(os.path.join(run, L.DROPPED), exist_ok=True)
    for r in hit:
        led.drop(r["episode_index"], r["file"], f"--where {cfg.where}")
        src = os.path.join(run, r["file"])
        if os.path.exists(src):
            os.replace(src, os.path.join(run, L.DROPPED, os.path.basename(r["file"])))
    state = L.load_state(run)
    L.write_manifest(run, list(state.committed.values()))
    return {"run": run, "dropped": len(hit), "remaining": len(state.committed), **_consistency(run)}


def _consistency(run: str) -> dict:
    c = L.check(run)
    return {"manifest_equals_files": c["manifest_equals_files"], "ledger_committed": c["ledger_committed"]}


def merge(cfg: MergeConfig) -> dict:
    for s in cfg.sources:
        _need_consistent(s, "runs merge")
    out = os.path.abspath(cfg.out)
    tmp = f"{out}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(os.path.join(tmp, L.EPISODES))
    configs = []
    for s in cfg.sources:
        with open(os.path.join(s, "config.json")) as f:
            configs.append(json.load(f))
    with open(os.path.join(tmp, "config.json"), "w") as f:
        json.dump({"merged_from": [os.path.abspath(s) for s in cfg.sources], "configs": configs}, f, indent=1)
    led = L.Ledger(tmp)
    led.session(pid=os.getpid(), merged_from=[os.path.abspath(s) for s in cfg.sources])
    seen, rows, dup = set(), [], 0
    for s in cfg.sources:
        for r in L.load_state(s).committed.values():
            if r["sha256"] in seen:
                dup += 1
                continue
            seen.add(r["sha256"])
            idx = len(rows)
            rel = os.path.join(L.EPISODES, f"episode_{idx:06d}.mcap")
            row = dict(r, episode_index=idx, file=rel,
                       source={"run": os.path.abspath(s), "episode_index": r["episode_index"], "file": r["file"]})
            final = os.path.join(tmp, rel)
            part = final + ".tmp-" + str(os.getpid())
            shutil.copyfile(os.path.join(s, r["file"]), part)
            with open(part, "rb") as f:
                os.fsync(f.fileno())
            if L.file_sha256(part) != r["sha256"]:
                raise UsageError(f"runs merge: {s}/{r['file']} differs from its ledger sha256 (damaged); "
                                 f"run `radar-mjx runs repair {s}`")
            led.commit(row)
            os.replace(part, final)
            rows.append(row)
    L.write_manifest(tmp, rows)
    if os.path.isdir(out):
        os.rmdir(out)       # validate() allowed only an empty folder
    os.replace(tmp, out)
    return {"out": out, "episodes": len(rows), "duplicates_skipped": dup,
            "from": {os.path.abspath(s): len(L.load_state(s).committed) for s in cfg.sources}, **_consistency(out)}


def run(cfg) -> dict:
    if isinstance(cfg, MergeConfig):
        return merge(cfg)
    if isinstance(cfg, DropConfig):
        return drop(cfg)
    run_dir = os.path.abspath(cfg.run)
    if isinstance(cfg, RepairConfig):
        return {"run": run_dir, **L.recover(run_dir).report(), **_consistency(run_dir)}
    return {"run": run_dir, **L.check(run_dir)}
