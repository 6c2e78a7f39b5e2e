"""The figures of a run report (matplotlib, Agg; the data is report.py's, the page report_render.py's).

    for spec, fig, why in figures(rep): ...   # one per FIGURES entry

Figures are sized for one column of a paper (3.5 in wide, 8 pt text, 300 dpi as PNG) and share one
colour-blind-safe palette (Okabe-Ito): forward blue, reverse orange, pooled green. A figure whose data
the run did not record is still drawn, saying "not recorded" and why.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from radar_mjx.report import Report, wilson

COL_W = 3.5          # in: one column of a two-column paper
DPI = 300            # PNG resolution
FORWARD, REVERSE, POOLED = "#0072B2", "#E69F00", "#009E73"
SINGLE, ENCODERS, DEVICE, GREY = "#56B4E9", "#CC79A7", "#D55E00", "#999999"
PHASE_COLORS = {"setup": GREY, "compile_first_tick": "#666666", "physics_and_control": FORWARD,
                "planner": POOLED, "host_routing": REVERSE, "drain": ENCODERS}
STYLE = {"font.size": 8, "axes.titlesize": 8.5, "axes.labelsize": 8, "xtick.labelsize": 7, "ytick.labelsize": 7,
         "legend.fontsize": 7, "legend.frameon": False, "axes.spines.top": False, "axes.spines.right": False,
         "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.5, "lines.linewidth": 1.2,
         "savefig.bbox": "tight", "savefig.pad_inches": 0.03, "svg.fonttype": "none"}


@dataclasses.dataclass(frozen=True)
class FigureSpec:
    """One figure: file / element name, title, caption (HTML-escaped on output) and its drawing."""

    name: str
    title: str
    caption: str
    draw: Callable        # (Report) -> matplotlib Figure
    recorded: Callable    # (Report) -> str: "" if its data is there, else why not


def _figure(h_in: float, ncols: int = 1, nrows: int = 1, w_in: float = COL_W, **kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _not_recorded(title: str, why: str):
    fig, ax = _figure(1.1)
    ax = ax[0, 0]
    ax.set_axis_off()
    ax.set_title(title)
    ax.text(0.5, 0.5, f"not recorded: {why}", ha="center", va="center", transform=ax.transAxes, color="#444444",
            wrap=True)
    return fig


def _task_height(n: int) -> float:
    return 0.6 + 0.22 * max(1, n)


# per-task figures --------------------------------------------------------------------------------
def _no_attempts(rep: Report) -> str:
    return "" if any(t.attempts for t in rep.tasks) else "the run has no planner_stats.json (attempts per task)"


def draw_stored(rep: Report):
    """Stacked horizontal bars: stored forward (D, E) and reverse episodes per task."""
    ts = rep.tasks
    fig, ax = _figure(_task_height(len(ts)))
    ax = ax[0, 0]
    y = np.arange(len(ts))[::-1]
    d, e, r = (np.array([getattr(t, k) for t in ts]) for k in ("forward_dual", "forward_single", "reverse"))
    ax.barh(y, d, color=FORWARD, label="forward (D: reverse stored)")
    ax.barh(y, e, left=d, color=SINGLE, label="forward (E: reverse failed)")
    ax.barh(y, r, left=d + e, color=REVERSE, label="reverse")
    for yi, tot in zip(y, d + e + r):
        ax.text(tot, yi, f" {tot}", va="center", fontsize=6.5)
    ax.set_yticks(y, [t.task for t in ts])
    ax.set_xlabel("stored episodes")
    ax.set_xlim(0, max(1, (d + e + r).max(initial=0)) * 1.15)
    ax.grid(axis="y", visible=False)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=2, fontsize=6.5)
    return fig


def _rate_bars(ax, y, ks, ns, color, height, label=None, interval=True):
    """Bars of k/n at y (with 95% Wilson intervals if `interval`); tasks without attempts are marked n/a."""
    rates = np.array([k / n if n else np.nan for k, n in zip(ks, ns)])
    lo_hi = np.array([wilson(k or 0, n or 0) for k, n in zip(ks, ns)]).reshape(-1, 2)
    err = np.abs(np.stack([rates - lo_hi[:, 0], lo_hi[:, 1] - rates]))
    ax.barh(y, np.nan_to_num(rates), height=height, color=color, label=label,
            xerr=np.nan_to_num(err) if interval else None,
            error_kw={"elinewidth": 0.7, "capsize": 1.5, "ecolor": "#333333"})
    for yi, k, n in zip(y, ks, ns):
        ax.text(1.02, yi, f"{k}/{n}" if n else "n/a", va="center", fontsize=6, transform=ax.get_yaxis_transform())


def draw_success_yield(rep: Report):
    """(a) pooled forward + reverse VQA-judged success rate per task, (b) stored episodes per attempt."""
    ts = rep.tasks
    fig, axes = _figure(_task_height(len(ts)), ncols=2, sharey=True)
    y = np.arange(len(ts))[::-1]
    a, b = axes[0]
    _rate_bars(a, y, [t.successes for t in ts], [t.attempts for t in ts], POOLED, 0.7)
    a.set_title("(a) success rate")
    a.set_xlabel("success / attempt")
    # no interval: a stored forward depends on its reverse, so stored / attempt is not one binomial
    _rate_bars(b, y, [t.stored for t in ts], [t.attempts for t in ts], FORWARD, 0.7, interval=False)
    b.set_title("(b) yield" + (f" (all: {rep.totals.yield_:.2f})" if rep.totals.yield_ is not None else ""))
    b.set_xlabel("stored / attempt")
    if rep.totals.yield_ is not None:
        b.axvline(rep.totals.yield_, color="#333333", ls="--", lw=0.8)
    for ax in (a, b):
        ax.set_xlim(0, 1.0)
        ax.set_xticks([0, 0.5, 1.0])
        ax.grid(axis="y", visible=False)
    a.set_yticks(y, [t.task for t in ts])
    return fig


def draw_forward_reverse(rep: Report):
    """Forward vs reverse VQA-judged success rate per task (and all tasks), 95% Wilson intervals."""
    ts = rep.tasks
    tot = rep.totals
    rows = [("all tasks", successes(tot.forward_success, tot.forward_attempts), tot.forward_attempts,
             successes(tot.reverse_success, tot.reverse_attempts), tot.reverse_attempts)]
    rows += [(t.task, t.forward_successes, t.forward_attempts, t.reverse_successes, t.reverse_attempts) for t in ts]
    fig, ax = _figure(_task_height(len(rows)) + 0.25)
    ax = ax[0, 0]
    y = np.arange(len(rows))[::-1].astype(float)
    h = 0.38
    _rate_bars(ax, y + h / 2, [r[1] for r in rows], [r[2] for r in rows], FORWARD, h, "forward")
    _rate_bars(ax, y - h / 2, [r[3] for r in rows], [r[4] for r in rows], REVERSE, h, "reverse")
    ax.set_yticks(y, [r[0] for r in rows])
    ax.get_yticklabels()[0].set_fontweight("bold")
    ax.set_xlim(0, 1.0)
    ax.set_xlabel("VQA-judged success rate (successes / attempt)")
    ax.grid(axis="y", visible=False)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=2)
    return fig


def successes(rate: float | None, n: int | None) -> int | None:
    """Successes from summary.json's rounded rate and attempt count."""
    return None if rate is None or not n else int(round(rate * n))


# VQA confusion ------------------------------------------------------------------------------------
def _no_confusion(rep: Report) -> str:
    return "" if rep.confusion.overall.total else "no VQA check has a verdict"


def _matrix(ax, c, fontsize=8, ticks=True):
    """2x2 matrix: rows ground truth (success, failure), columns verdict; cells coloured by row share."""
    m = np.array([[c.tp, c.fn], [c.fp, c.tn]], float)
    share = m / np.maximum(1, m.sum(1, keepdims=True))
    ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for i in range(2):
        for j in range(2):
            ax.text(j, i, f"{int(m[i, j])}\n{share[i, j]:.0%}" if m[i].sum() else "0", ha="center", va="center",
                    fontsize=fontsize, color="white" if share[i, j] > 0.6 else "black")
    ax.grid(False)
    ax.set_xticks([0, 1], ["success", "failure"] if ticks else ["", ""])
    ax.set_yticks([0, 1], ["success", "failure"] if ticks else ["", ""])
    ax.tick_params(length=0)
    for s in ax.spines.values():
        s.set_visible(False)


def draw_confusion(rep: Report):
    """All tasks: the 2x2 matrix of VQA verdict against the held ground-truth predicate."""
    c = rep.confusion.overall
    fig, ax = _figure(2.3, w_in=2.6)
    ax = ax[0, 0]
    _matrix(ax, c)
    ax.set_xlabel("VQA verdict")
    ax.set_ylabel("ground truth (held predicate)")
    ax.set_title(f"all tasks, {c.total} {rep.confusion.source}")
    return fig


def draw_confusion_tasks(rep: Report):
    """Per task: the same matrix, small multiples (rows ground truth, columns verdict)."""
    items = list(rep.confusion.per_task.items())
    ncols = min(3, len(items))
    nrows = math.ceil(len(items) / ncols)
    fig, axes = _figure(0.35 + 1.15 * nrows, ncols=ncols, nrows=nrows)
    for ax in axes.flat[len(items):]:
        ax.set_axis_off()
    for k, (ax, (task, c)) in enumerate(zip(axes.flat, items)):
        _matrix(ax, c, fontsize=6, ticks=False)
        ax.set_title(f"{task}\nn = {c.total}", fontsize=6, linespacing=1.1)
        if k % ncols == 0:
            ax.set_yticks([0, 1], ["GT ok", "GT fail"], fontsize=6)
        if k >= len(items) - ncols:
            ax.set_xticks([0, 1], ["VQA ok", "VQA fail"], fontsize=6)
    return fig


# time ---------------------------------------------------------------------------------------------
def _no_timeline(rep: Report) -> str:
    if rep.timeline is None:
        return "the run has no progress.jsonl (made before it existed) and its episode file times are not usable"
    return "" if len(rep.timeline.wall_s) >= 2 else f"one sample only ({rep.timeline.source})"


def _time_axis(t: np.ndarray) -> tuple[np.ndarray, str, float]:
    """(x values, axis label, seconds per x unit): s up to 10 min, then min up to 3 h, then h."""
    top = t.max(initial=0)
    unit, scale = ("s", 1.0) if top <= 600 else ("min", 60.0) if top <= 3 * 3600 else ("h", 3600.0)
    return t / scale, f"wall time ({unit})", scale


def _loop_start(rep: Report) -> float | None:
    tb = rep.summary.get("time_by_phase_s", {})
    return tb["setup"] + tb["compile_first_tick"] if "setup" in tb and "compile_first_tick" in tb else None


def draw_episodes_time(rep: Report):
    """(a) cumulative stored episodes over wall time, (b) episodes/s between samples."""
    tl = rep.timeline
    t = np.array((0.0,) + tl.wall_s if tl.wall_s[0] > 0 else tl.wall_s)
    n = np.array((0,) + tl.stored if tl.wall_s[0] > 0 else tl.stored, float)
    if len(t) > 80:   # file times: one point per episode; resample to 60 intervals
        grid = np.linspace(0, t[-1], 61)
        n = np.interp(grid, t, n)
        t = grid
    fig, axes = _figure(3.0, nrows=2, sharex=True, height_ratios=(1.4, 1))
    a, b = axes[:, 0]
    x, xlabel, scale = _time_axis(t)
    a.plot(x, n, color=FORWARD, marker="o" if len(t) <= 30 else None, ms=2.5)
    a.set_ylabel("stored episodes")
    a.set_title(f"episodes stored over time ({tl.source})")
    dt = np.diff(t)
    rate = np.divide(np.diff(n), dt, out=np.zeros_like(dt), where=dt > 0)
    b.stairs(rate, x, color=FORWARD, fill=True, alpha=0.35)
    b.stairs(rate, x, color=FORWARD)
    ls = _loop_start(rep) if tl.source == "progress.jsonl" else None   # file times start before run()
    if ls is not None and ls < t[-1]:
        for ax in (a, b):
            ax.axvline(ls / scale, color="#333333", ls=":", lw=0.8)
        a.text(ls / scale, 0.5, "first tick compiled ", fontsize=6, va="center", ha="right", rotation=90,
               transform=a.get_xaxis_transform())
        m = float(np.interp(t[-1], t, n) - np.interp(ls, t, n)) / (t[-1] - ls)
        b.axhline(m, color="#333333", ls="--", lw=0.8, label=f"mean after compile {m:.2f}/s")
        b.legend(loc="upper left", fontsize=6)
    b.set_ylabel("episodes / s")
    b.set_xlabel(xlabel)
    b.set_ylim(bottom=0)
    a.set_xlim(left=0)
    return fig


def _no_phases(rep: Report) -> str:
    return "" if rep.phases else "the run has no summary.json (killed before it ended, not yet resumed)"


def draw_phases(rep: Report):
    """Wall time per loop phase (they add up to wall time) and the writer's background threads."""
    ps = rep.phases
    wall = rep.totals.wall_s or sum(p.seconds for p in ps if not p.background)
    fig, ax = _figure(_task_height(len(ps)))
    ax = ax[0, 0]
    y = np.arange(len(ps))[::-1]
    for yi, p in zip(y, ps):
        ax.barh(yi, p.seconds, color="white" if p.background else PHASE_COLORS.get(p.name, GREY),
                edgecolor=GREY if p.background else "none", hatch="////" if p.background else None, lw=0.6)
        ax.text(p.seconds, yi, f" {p.seconds:.1f} s ({p.seconds / wall:.0%})" if wall else f" {p.seconds:.1f} s",
                va="center", fontsize=6.5)
    ax.set_yticks(y, [p.name.replace("_", " ") + (" (bg)" if p.background else "") for p in ps])
    ax.set_xlim(0, max(p.seconds for p in ps) * 1.35 if ps else 1)
    ax.set_xlabel("wall time (s)")
    ax.set_title(f"time by phase (wall time {wall:.1f} s)")
    ax.grid(axis="y", visible=False)
    return fig


def _no_memory(rep: Report) -> str:
    if rep.timeline is None or not rep.timeline.has_memory:
        return "the run has no progress.jsonl with memory samples"
    return ""


def draw_memory(rep: Report):
    """Resident host memory (factory process, encoder processes) and device memory over wall time."""
    tl = rep.timeline
    t = np.array(tl.wall_s)
    x, xlabel, _ = _time_axis(t)

    def arr(v):
        return np.array([np.nan if a is None else a for a in v], float)

    main, kids = arr(tl.rss_mb), arr(tl.children_rss_mb)
    dev = tl.has_device_memory
    fig, axes = _figure(2.9 if dev else 2.0, nrows=2 if dev else 1, sharex=True)
    a = axes[0, 0]
    mk = {"marker": "o", "ms": 2} if len(t) <= 60 else {}   # samples: the lines between them are not measured
    a.plot(x, main, color=FORWARD, label="factory process", **mk)
    if not np.isnan(kids).all():
        a.plot(x, kids, color=ENCODERS, label="encoder processes", **mk)
        a.plot(x, main + np.nan_to_num(kids), color="#333333", ls="--", lw=0.9, label="total")
    a.set_ylabel("host RSS (MiB)")
    a.set_ylim(bottom=0)
    a.set_title("memory over time" + ("" if dev else " (device memory: not reported by JAX here)"))
    a.legend(loc="lower right", ncols=3, fontsize=6)
    if dev:
        b = axes[1, 0]
        b.plot(x, arr(tl.device_mb), color=DEVICE, **mk)
        b.set_ylabel("device in use (MiB)")
        b.set_ylim(bottom=0)
        b.set_xlabel(xlabel)
    else:
        a.set_xlabel(xlabel)
    return fig


FIGURES = (
    FigureSpec("stored", "Stored episodes per task",
               "Validated episodes in the manifest per task: forward episodes whose reverse was stored too (D), "
               "forward episodes whose reverse failed (E), and reverse episodes.", draw_stored,
               lambda r: "" if r.tasks else "the run stored no episode"),
    FigureSpec("success_yield", "Success and yield per task",
               "(a) VQA-judged success rate per attempted trajectory, forward and reverse pooled, with 95% Wilson "
               "intervals; (b) yield: stored episodes per attempted trajectory (dashed: all tasks). A successful "
               "forward is stored once its reverse ends, so forwards whose reverse was still running when the run "
               "stopped count as attempts without a stored episode. Right: count / attempts.",
               draw_success_yield, _no_attempts),
    FigureSpec("forward_reverse", "Forward vs reverse success",
               "VQA-judged success rate of forward and reverse (LIFO reset) trajectories per task and over all "
               "tasks, with 95% Wilson intervals; right: successes / attempts.", draw_forward_reverse, _no_attempts),
    FigureSpec("vqa_confusion", "VQA verdict vs ground truth",
               "Three-stage VQA verdicts against the held ground-truth success predicate over all tasks; cells: "
               "count and share of the ground-truth row.", draw_confusion, _no_confusion),
    FigureSpec("vqa_confusion_tasks", "VQA verdict vs ground truth per task",
               "The same matrix per task (rows: ground truth, columns: VQA verdict).", draw_confusion_tasks,
               _no_confusion),
    FigureSpec("episodes_over_time", "Episodes over time",
               "(a) Cumulative stored (queued for writing) episodes over wall time, compile included; (b) episodes "
               "per second between samples (dashed: mean after the first tick compiled).", draw_episodes_time,
               _no_timeline),
    FigureSpec("time_by_phase", "Time by phase",
               "Wall time of the factory loop's phases (they add up to the run's wall time) and of the writer's "
               "background threads (bg, hatched: they overlap the loop).", draw_phases, _no_phases),
    FigureSpec("memory", "Memory over time",
               "Resident host memory of the factory process and its MCAP encoder processes, and accelerator "
               "memory in use where JAX reports it.", draw_memory, _no_memory),
)


def figures(rep: Report):
    """(spec, matplotlib Figure, why-not-recorded) per FIGURES entry, inside the report's style."""
    import matplotlib

    out = []
    for spec in FIGURES:
        with matplotlib.rc_context(STYLE | {"svg.hashsalt": spec.name}):
            why = spec.recorded(rep)
            fig = _not_recorded(spec.title, why) if why else spec.draw(rep)
            out.append((spec, fig, why))
    return out
