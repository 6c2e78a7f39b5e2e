"""What a run report shows, read from a run folder: pure functions returning typed dataclasses.

    data = read_run("runs/20261213-150000")        # RunFiles: config, summary, manifest, stats, timeline
    rep = build_report(data)                        # Report: totals, per-task rows, confusion, phases, timeline

Figures are report_figures.py's, the HTML page report_render.py's; `radar-mjx inspect` prints the same numbers as text.
Sources: manifest.jsonl (stored episodes: the counts), planner_stats.json (forward / reverse
attempts and VQA-judged successes per task), summary.json (verdict confusion of every subtask
check, time by phase, throughput), progress.jsonl (the timeline: progress.py). A run without
summary.json (killed, not yet resumed) or progress.jsonl still gets a report; what is missing is
marked "not recorded".
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

from radar_mjx.errors import UsageError
from radar_mjx.progress import PROGRESS, read_progress

# summary.json time_by_phase_s keys: the loop's phases (they add up to wall_s) and the writer's
# background threads (they overlap the loop).
LOOP_PHASES = ("setup", "compile_first_tick", "physics_and_control", "planner", "host_routing", "drain")
BACKGROUND_PHASES = ("writing", "encoding")


def check_run_folder(run: str, flag: str = "RUN") -> None:
    """UsageError naming `flag` unless `run` is a folder holding a manifest.jsonl or config.json."""
    if not os.path.isdir(run):
        raise UsageError(f"{flag}: {run!r} is not a folder")
    if not any(os.path.exists(os.path.join(run, f)) for f in ("manifest.jsonl", "config.json")):
        raise UsageError(f"{flag}: {run!r} is not a radar-mjx run folder (no manifest.jsonl or config.json)")


def _json(path: str) -> dict:
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return json.load(f)


def load_manifest(run: str) -> list[dict]:
    """Manifest rows; a torn last line (a killed run, not yet resumed or repaired) is left out."""
    from radar_mjx.datasets.ledger import read_jsonl

    return read_jsonl(os.path.join(run, "manifest.jsonl"))[0]


@dataclasses.dataclass(frozen=True)
class RunFiles:
    """A run folder's files, parsed. Absent files read as {} / []."""

    run: str                 # absolute path
    config: dict             # config.json
    summary: dict            # summary.json (written when the run ends)
    manifest: list[dict]     # manifest.jsonl rows
    planner_stats: dict      # planner_stats.json
    progress: list[dict]     # progress.jsonl rows (progress.py)
    failures: list[dict] | None = None   # failures.jsonl rows (outcomes.py); None: the run has no such file


def read_run(run: str) -> RunFiles:
    """Read the files of run folder `run` (check_run_folder first for a user-facing error)."""
    return RunFiles(run=os.path.abspath(run), config=_json(os.path.join(run, "config.json")),
                    summary=_json(os.path.join(run, "summary.json")), manifest=load_manifest(run),
                    planner_stats=_json(os.path.join(run, "planner_stats.json")), progress=read_progress(run),
                    failures=_failures(run))


def _failures(run: str) -> list[dict] | None:
    """failures.jsonl rows (a torn last line left out); None where the run has none (made before it)."""
    from radar_mjx.datasets.ledger import FAILURES, read_jsonl

    path = os.path.join(run, FAILURES)
    return read_jsonl(path)[0] if os.path.exists(path) else None


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval (95% for z = 1.96) of a success rate k / n; (nan, nan) for n = 0."""
    if n <= 0:
        return math.nan, math.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def _rate(k: int | None, n: int | None) -> float | None:
    return round(k / n, 4) if k is not None and n else None


@dataclasses.dataclass(frozen=True)
class TaskStats:
    """One task's row. Stored counts are the manifest's; attempts and VQA-judged successes are
    planner_stats.json's (None when the run has none)."""

    task: str
    forward_dual: int        # stored forward episodes whose reverse was stored too (path ends in D)
    forward_single: int      # stored forward episodes whose reverse failed (E)
    reverse: int             # stored reverse episodes
    agree: int               # stored episodes whose VQA verdict equals the held ground-truth predicate
    false_successes: int     # stored episodes with verdict success but ground truth failure
    forward_successes: int | None = None
    forward_attempts: int | None = None
    reverse_successes: int | None = None
    reverse_attempts: int | None = None

    @property
    def stored(self) -> int:
        return self.forward_dual + self.forward_single + self.reverse

    @property
    def attempts(self) -> int | None:
        """Forward + reverse trajectories attempted (None when not recorded)."""
        if self.forward_attempts is None and self.reverse_attempts is None:
            return None
        return (self.forward_attempts or 0) + (self.reverse_attempts or 0)

    @property
    def successes(self) -> int | None:
        if self.forward_successes is None and self.reverse_successes is None:
            return None
        return (self.forward_successes or 0) + (self.reverse_successes or 0)

    @property
    def forward_rate(self) -> float | None:
        return _rate(self.forward_successes, self.forward_attempts)

    @property
    def reverse_rate(self) -> float | None:
        return _rate(self.reverse_successes, self.reverse_attempts)

    @property
    def success_rate(self) -> float | None:
        """Forward and reverse trajectories pooled: VQA-judged successes per attempt."""
        return _rate(self.successes, self.attempts)

    @property
    def yield_(self) -> float | None:
        """Stored episodes per attempted trajectory (forward + reverse)."""
        return _rate(self.stored, self.attempts)


def _storage(row: dict) -> str:
    return "D" if "D" in row["fsm_path"] else "E"


def task_order(data: RunFiles) -> list[str]:
    """The run's tasks in its own order (summary.json's: registry order), then any other task a file
    names (manifest, planner statistics, verdict confusion), sorted."""
    first = list(data.summary.get("tasks", []))
    rest = ({r["task"] for r in data.manifest} | set(data.planner_stats.get("tasks", {}))
            | set(data.summary.get("verdict_confusion", {}))) - set(first)
    return first + sorted(rest)


def task_stats(data: RunFiles) -> list[TaskStats]:
    """A row per task of the run (task_order), stored episodes or not."""
    stats = data.planner_stats.get("tasks", {})
    out = []
    for t in task_order(data):
        rs = [r for r in data.manifest if r["task"] == t]
        fw = [r for r in rs if r["kind"] == "forward"]
        # With planner statistics, a task they do not name finished no forward / reverse yet: 0 attempts.
        none = (0, 0) if "tasks" in data.planner_stats else (None, None)
        st = stats.get(t, {})
        fs, fa = st.get("forward", none)
        rsucc, ra = st.get("reverse", none)
        out.append(TaskStats(
            task=t, forward_dual=sum(_storage(r) == "D" for r in fw), forward_single=sum(_storage(r) == "E" for r in fw),
            reverse=sum(r["kind"] == "reverse" for r in rs), agree=sum(r["verdict"] == r["ground_truth"] for r in rs),
            false_successes=sum(bool(r["verdict"]) and not r["ground_truth"] for r in rs),
            forward_successes=fs, forward_attempts=fa, reverse_successes=rsucc, reverse_attempts=ra))
    return out


@dataclasses.dataclass(frozen=True)
class Confusion:
    """VQA verdict against the held ground-truth predicate: tp = both success, fp = verdict success
    but ground truth failure, fn = verdict failure but ground truth success, tn = both failure;
    no_verdict: checks the VLM never answered (not in the matrix)."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0
    no_verdict: int = 0

    def __add__(self, o: "Confusion") -> "Confusion":
        return Confusion(*(a + b for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(o))))

    @property
    def total(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    @property
    def accuracy(self) -> float | None:
        return _rate(self.tp + self.tn, self.total)

    @property
    def precision(self) -> float | None:
        return _rate(self.tp, self.tp + self.fp)

    @property
    def recall(self) -> float | None:
        return _rate(self.tp, self.tp + self.fn)


@dataclasses.dataclass(frozen=True)
class Confusions:
    """Confusion per task and over all tasks; `source` says what was counted."""

    source: str              # "subtask checks" (summary.json) or "stored episodes" (manifest: no summary)
    per_task: dict[str, Confusion]
    overall: Confusion


def confusions(data: RunFiles) -> Confusions:
    """From summary.json's verdict_confusion (every subtask VQA check, forward and reverse); a run
    without it (killed before its summary) falls back to the stored episodes of the manifest."""
    vc = data.summary.get("verdict_confusion")
    per: dict[str, Confusion] = {}
    if vc is not None:
        source = "subtask checks"
        for t, phases in vc.items():
            per[t] = sum((Confusion(**{k: int(v) for k, v in ph.items() if k in Confusion.__dataclass_fields__})
                          for ph in phases.values()), Confusion())
    else:
        source = "stored episodes"
        for r in data.manifest:
            v, g = bool(r["verdict"]), bool(r["ground_truth"])
            key = ("tp" if g else "fp") if v else ("fn" if g else "tn")
            per[r["task"]] = per.get(r["task"], Confusion()) + Confusion(**{key: 1})
    per = {t: per[t] for t in task_order(data) if t in per}
    return Confusions(source=source, per_task=per, overall=sum(per.values(), Confusion()))


@dataclasses.dataclass(frozen=True)
class Phase:
    """Wall time of one phase (s); background phases ran in writer threads, overlapping the loop."""

    name: str
    seconds: float
    background: bool


def phases(data: RunFiles) -> list[Phase]:
    """summary.json's time_by_phase_s ([] without a summary); loop phases first, in loop order."""
    tb = data.summary.get("time_by_phase_s", {})
    order = [k for k in LOOP_PHASES if k in tb] + [k for k in tb if k not in LOOP_PHASES + BACKGROUND_PHASES]
    return ([Phase(k, float(tb[k]), False) for k in order]
            + [Phase(k, float(tb[k]), True) for k in BACKGROUND_PHASES if k in tb])


@dataclasses.dataclass(frozen=True)
class Timeline:
    """The run over wall time. wall_s (s since the run started), stored (cumulative episodes);
    rss_mb / children_rss_mb / device_mb: memory (MiB) per point, None where not known.
    source: "progress.jsonl" or "episode file times" (stored only: no memory)."""

    source: str
    wall_s: tuple[float, ...]
    stored: tuple[int, ...]
    rss_mb: tuple[float | None, ...] = ()
    children_rss_mb: tuple[float | None, ...] = ()
    device_mb: tuple[float | None, ...] = ()
    sessions: int = 1        # generate processes that wrote progress.jsonl (a resume adds one)

    @property
    def has_memory(self) -> bool:
        return any(x is not None for x in self.rss_mb)

    @property
    def has_device_memory(self) -> bool:
        return any(x is not None for x in self.device_mb)


def timeline(data: RunFiles) -> Timeline | None:
    """The last session of progress.jsonl (a resume re-derives the whole run, so its timeline covers
    it); without progress.jsonl, episodes over time from the episode files' modification times
    (each file is renamed into place when written, in index order), counted from config.json's;
    None when neither is usable."""
    rows = data.progress
    if rows:
        last = max(int(r.get("session", 0)) for r in rows)
        rs = [r for r in rows if int(r.get("session", 0)) == last]
        dev = [r.get("device_bytes_in_use") for r in rs]
        return Timeline(source=PROGRESS, wall_s=tuple(float(r["wall_s"]) for r in rs),
                        stored=tuple(int(r.get("stored", 0)) for r in rs),
                        rss_mb=tuple(r.get("rss_mb") for r in rs), children_rss_mb=tuple(r.get("children_rss_mb") for r in rs),
                        device_mb=tuple(None if b is None else b / 2**20 for b in dev),
                        sessions=len({int(r.get("session", 0)) for r in rows}))
    return _timeline_from_files(data)


def _timeline_from_files(data: RunFiles) -> Timeline | None:
    cfg = os.path.join(data.run, "config.json")
    rows = sorted(data.manifest, key=lambda r: r["episode_index"])
    paths = [os.path.join(data.run, r["file"]) for r in rows]
    if not rows or not os.path.exists(cfg) or not all(os.path.exists(p) for p in paths):
        return None
    t0 = os.stat(cfg).st_mtime
    ts = [os.stat(p).st_mtime - t0 for p in paths]
    # Files written by the run come out in index order after config.json; a copied folder does not.
    if ts[0] < 0 or any(b < a for a, b in zip(ts, ts[1:])):
        return None
    return Timeline(source="episode file times", wall_s=(0.0, *ts), stored=(0, *range(1, len(ts) + 1)))


@dataclasses.dataclass(frozen=True)
class Totals:
    """The run's headline numbers. Episode counts are the manifest's; the rest summary.json's
    (None where the run has no summary)."""

    episodes: int
    forward: int
    reverse: int
    dual_pairs: int              # stored forward episodes of D (each has its reverse stored too)
    single: int                  # stored forward episodes of E
    false_successes: int         # stored episodes: verdict success, ground truth failure
    agree: int                   # stored episodes: verdict == ground truth
    forward_attempts: int | None
    reverse_attempts: int | None
    forward_success: float | None
    reverse_success: float | None
    discarded_forward: int | None
    wall_s: float | None
    episodes_per_s: float | None
    physics_steps_per_s: float | None
    stop_reason: str | None

    @property
    def yield_(self) -> float | None:
        """Stored episodes per attempted trajectory (summary's forward + reverse attempts)."""
        if self.forward_attempts is None and self.reverse_attempts is None:
            return None
        return round(self.episodes / max(1, (self.forward_attempts or 0) + (self.reverse_attempts or 0)), 4)


def totals(data: RunFiles) -> Totals:
    rows, s = data.manifest, data.summary
    fw = [r for r in rows if r["kind"] == "forward"]
    return Totals(
        episodes=len(rows), forward=len(fw), reverse=sum(r["kind"] == "reverse" for r in rows),
        dual_pairs=sum(_storage(r) == "D" for r in fw), single=sum(_storage(r) == "E" for r in fw),
        false_successes=sum(bool(r["verdict"]) and not r["ground_truth"] for r in rows),
        agree=sum(r["verdict"] == r["ground_truth"] for r in rows),
        forward_attempts=s.get("forward_attempts"), reverse_attempts=s.get("reverse_attempts"),
        forward_success=s.get("forward_success"), reverse_success=s.get("reverse_success"),
        discarded_forward=s.get("discarded_forward"), wall_s=s.get("wall_s"), episodes_per_s=s.get("episodes_per_s"),
        physics_steps_per_s=s.get("physics_steps_per_s"), stop_reason=s.get("stop_reason"))


def run_versions(data: RunFiles) -> dict[str, str]:
    """Versions that produced the run (radar_mjx from config.json; mujoco, jax from the first
    episode's metadata) and those rendering the report (python, numpy, matplotlib if importable)."""
    import platform

    import numpy

    out = {}
    if data.config.get("version"):
        out["radar_mjx (run)"] = str(data.config["version"])
    if data.manifest:
        try:
            from radar_mjx.datasets.episode import inspect_episode

            meta = inspect_episode(os.path.join(data.run, data.manifest[0]["file"]))["meta"]
            out.update({f"{k} (run)": str(v) for k, v in meta.get("versions", {}).items() if k != "radar_mjx"})
        except Exception:   # a missing or damaged episode: its versions are simply not shown
            pass
    from radar_mjx import __version__

    out.update({"radar_mjx (report)": __version__, "python": platform.python_version(), "numpy": numpy.__version__})
    try:
        import matplotlib

        out["matplotlib"] = matplotlib.__version__
    except ImportError:
        pass
    return out


@dataclasses.dataclass(frozen=True)
class Report:
    """Everything a report shows (see the module docstring for the sources)."""

    run: str
    config: dict
    summary: dict
    totals: Totals
    tasks: list[TaskStats]
    confusion: Confusions
    phases: list[Phase]
    timeline: Timeline | None
    versions: dict[str, str]


def build_report(data: RunFiles) -> Report:
    return Report(run=data.run, config=data.config, summary=data.summary, totals=totals(data), tasks=task_stats(data),
                  confusion=confusions(data), phases=phases(data), timeline=timeline(data), versions=run_versions(data))


def write_run_report(run_dir: str, warn) -> str | None:
    """`generate`'s end-of-run report: writes <run_dir>/report.html and returns its path, or calls
    warn(message) and returns None (no matplotlib, or any failure): the run is complete either way."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        warn("radar-mjx generate: no report.html: matplotlib, a dependency of radar-mjx, is not installed "
             "(reinstall: pip install -e .)")
        return None
    try:
        from radar_mjx.report_render import write_html

        return write_html(build_report(read_run(run_dir)), os.path.join(run_dir, "report.html"))
    except (Exception, KeyboardInterrupt) as e:   # never fail (or lose) a finished run over its report
        warn(f"radar-mjx generate: report.html not written ({type(e).__name__}: {e}); "
             f"`radar-mjx report {run_dir}` retries")
        return None
