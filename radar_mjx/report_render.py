"""The HTML page and PNG files of a run report (figures: report_figures.py; data: report.py).

    html = render_html(build_report(read_run(run)))   # one self-contained page, figures as inline SVG
    write_html(rep, "report.html") / write_pngs(rep, "report/")   # atomic: temp name, then rename
"""

from __future__ import annotations

import html
import io
import json
import os
import re
import shutil

from radar_mjx.report import Report
from radar_mjx.report_figures import DPI, FIGURES, STYLE, figures, successes  # noqa: F401  (FIGURES: the commands list them)


def _svg(fig, name: str) -> str:
    import matplotlib

    buf = io.StringIO()
    with matplotlib.rc_context(STYLE | {"svg.hashsalt": name}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    s = buf.getvalue()
    s = s[s.index("<svg"):]
    # Several SVGs share one HTML document: prefix their element ids (patch_1, clip paths ...) and the
    # references to them with the figure's name, so that every id on the page is unique.
    seen: dict[str, int] = {}

    def new_id(m):   # matplotlib gives identical images one id; later copies get a suffix (never referenced)
        n = seen[m[1]] = seen.get(m[1], 0) + 1
        return f'id="{name}-{m[1]}{"" if n == 1 else f"-{n}"}"'
    s = re.sub(r'\bid="([^"]+)"', new_id, s)
    return re.sub(r'(url\(#|href="#)([^)"]+)', rf"\g<1>{name}-\2", s)


# HTML ----------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    if v is None:
        return "not recorded"
    if isinstance(v, float):
        return f"{v:,.4g}" if abs(v) < 1e5 else f"{v:,.0f}"
    return str(v)


def summary_rows(rep: Report) -> list[tuple[str, str, object]]:
    """(key, label, value) rows of the summary table; episode counts are the manifest's."""
    t, s, c = rep.totals, rep.summary, rep.confusion.overall
    return [
        ("episodes", "stored episodes", t.episodes), ("forward", "forward episodes", t.forward),
        ("reverse", "reverse episodes", t.reverse), ("dual_pairs", "forward with reverse stored (D)", t.dual_pairs),
        ("single", "forward only (E)", t.single), ("discarded_forward", "discarded forwards", t.discarded_forward),
        ("forward_success", "forward success (VQA)", _ratio(successes(t.forward_success, t.forward_attempts), t.forward_attempts)),
        ("reverse_success", "reverse success (VQA)", _ratio(successes(t.reverse_success, t.reverse_attempts), t.reverse_attempts)),
        ("yield", "yield (stored / attempt)", t.yield_),
        ("agree", "stored: verdict = ground truth", f"{t.agree}/{t.episodes}"),
        ("false_successes", "stored false successes", t.false_successes),
        ("vqa_accuracy", f"VQA accuracy ({rep.confusion.source})", _ratio(c.tp + c.tn, c.total)),
        ("wall_s", "wall time (s)", t.wall_s), ("episodes_per_s", "episodes / s", t.episodes_per_s),
        ("physics_steps_per_s", "physics steps / s", t.physics_steps_per_s),
        ("worlds", "worlds", s.get("worlds", rep.config.get("worlds"))),
        ("engine", "engine", s.get("engine", rep.config.get("engine"))),
        ("vlm", "VLM", s.get("vlm", rep.config.get("vlm"))), ("executor", "executor", s.get("executor")),
        ("seed", "seed", s.get("seed", rep.config.get("seed"))), ("stop_reason", "stop reason", t.stop_reason),
    ]


def _table(header: list[str], rows: list[list], keys: list[str] | None = None) -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in header)
    body = []
    for i, r in enumerate(rows):
        k = f' data-key="{html.escape(keys[i])}"' if keys else ""
        body.append(f"<tr{k}>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in r) + "</tr>")
    return f"<table><thead><tr>{h}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _ratio(k, n) -> str:
    """'k/n (rate)'; 'no attempts' for n = 0; 'not recorded' for n = None."""
    if n is None:
        return "not recorded"
    return f"{k}/{n} ({k / n:.2f})" if n else "no attempts"


def task_rows(rep: Report) -> list[list]:
    """Per task: stored counts (manifest), forward / reverse success and yield (attempts), label quality."""
    cm = rep.confusion.per_task
    return [[t.task, t.stored, t.forward_dual, t.forward_single, t.reverse, _ratio(t.forward_successes, t.forward_attempts),
             _ratio(t.reverse_successes, t.reverse_attempts), _ratio(t.stored, t.attempts), f"{t.agree}/{t.stored}",
             t.false_successes, _ratio(cm[t.task].tp + cm[t.task].tn, cm[t.task].total) if t.task in cm else "not recorded"]
            for t in rep.tasks]


_CSS = """body{font-family:system-ui,Helvetica,Arial,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;
color:#222}h1{font-size:1.4rem}h2{font-size:1.1rem;margin-top:2rem;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.85rem;margin:.5rem 0}td,th{border:1px solid #ddd;padding:.2rem .5rem;
text-align:left}th{background:#f4f4f4}figure{display:inline-block;vertical-align:top;margin:.5rem 1rem 1rem 0;
max-width:28rem}figure svg{max-width:100%;height:auto}figcaption{font-size:.8rem;color:#444}
pre{background:#f7f7f7;padding:.5rem;font-size:.75rem;overflow-x:auto}.nr{color:#a00}"""


def render_html(rep: Report) -> str:
    """The whole report as one HTML page (figures inlined as SVG; no external resources)."""
    figs = figures(rep)
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>radar-mjx run report: "
             f"{html.escape(os.path.basename(rep.run))}</title><style>{_CSS}</style></head><body>",
             f"<h1>radar-mjx run report</h1><p><code>{html.escape(rep.run)}</code></p>"]
    rows = summary_rows(rep)
    parts.append("<h2>Summary</h2>" + _table(["", "value"], [[label, v] for _, label, v in rows],
                                                 keys=[k for k, _, _ in rows]))
    parts.append("<h2>Per task</h2>" + _table(
        ["task", "stored", "forward D", "forward E", "reverse", "forward success", "reverse success", "yield",
         "stored: verdict = ground truth", "stored false successes", f"VQA accuracy ({rep.confusion.source})"],
        task_rows(rep), keys=[t.task for t in rep.tasks]))
    c = rep.confusion.overall
    f3 = lambda v: "not recorded" if v is None else f"{v:.3f}"   # noqa: E731
    parts.append(f"<p>VQA against ground truth ({html.escape(rep.confusion.source)}): accuracy {f3(c.accuracy)}, "
                 f"precision {f3(c.precision)}, recall {f3(c.recall)}, no verdict {c.no_verdict}.</p>")
    if rep.timeline is not None and rep.timeline.sessions > 1:
        parts.append(f"<p>progress.jsonl holds {rep.timeline.sessions} sessions (the run was resumed); the plots "
                     "over time show the last, which re-derived the run from its start.</p>")
    parts.append("<h2>Figures</h2>")
    for i, (spec, fig, why) in enumerate(figs, 1):
        nr = f" <span class='nr'>Not recorded: {html.escape(why)}.</span>" if why else ""
        parts.append(f"<figure id='fig-{spec.name}' data-recorded='{'no' if why else 'yes'}'>{_svg(fig, spec.name)}"
                     f"<figcaption><b>Figure {i}. {html.escape(spec.title)}.</b> {html.escape(spec.caption)}{nr}"
                     "</figcaption></figure>")
    parts.append("<h2>Versions</h2>" + _table(["package", "version"], [[k, v] for k, v in rep.versions.items()]))
    parts.append("<h2>Configuration (config.json)</h2><pre>" + html.escape(json.dumps(rep.config, indent=1)) + "</pre>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_html(rep: Report, out: str) -> str:
    """Write the report to `out` atomically (temp name in the same folder, then rename); returns out."""
    tmp = f"{out}.tmp-{os.getpid()}"
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(render_html(rep))
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return out


def write_pngs(rep: Report, out: str) -> list[str]:
    """Write one PNG per figure (DPI) into folder `out`, replacing a previous one as a whole: the
    files go to a temporary folder, which is then renamed to `out`. Returns the file names."""
    tmp, old = f"{out}.tmp-{os.getpid()}", f"{out}.old-{os.getpid()}"
    os.makedirs(tmp)
    try:
        import matplotlib

        names = []
        for spec, fig, _ in figures(rep):
            with matplotlib.rc_context(STYLE):
                fig.savefig(os.path.join(tmp, f"{spec.name}.png"), dpi=DPI, metadata={"Software": None})
            names.append(f"{spec.name}.png")
        if os.path.exists(out):
            os.rename(out, old)
        os.rename(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return names
