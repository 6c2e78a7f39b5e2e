"""`radar-mjx report RUN`: a run's results as plots: one self-contained HTML page, or a folder of PNGs.

    radar-mjx report runs/20261213-150000                          # -> runs/20261213-150000/report.html
    radar-mjx report runs/20261213-150000 --out report.html
    radar-mjx report runs/20261213-150000 --format png --out figs/  # one 300-dpi PNG per figure

Figures: stored episodes, success and yield per task, forward vs reverse success, VQA verdict vs
ground truth (all tasks, per task), episodes over time, time by phase, memory over time; plus a
summary table, a per-task table, the run's config.json and the versions. Draws with matplotlib (a
default dependency). The file (or folder) appears complete or not at all.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Annotated, Literal

import tyro

from radar_mjx.errors import EnvironmentProblem, UsageError
from radar_mjx.report import check_run_folder


@dataclasses.dataclass(frozen=True)
class ReportConfig:
    run: Annotated[str, tyro.conf.Positional]
    """Run folder written by `radar-mjx generate`."""
    out: str = ""
    """Output: an .html file (--format html) or a folder (--format png); default RUN/report.html or RUN/report/."""
    format: Literal["html", "png"] = "html"
    """`html`: one page with the figures inlined as SVG; `png`: a folder with one PNG per figure."""

    def validate(self) -> None:
        check_run_folder(self.run)
        out = self.out_path()
        parent = os.path.dirname(os.path.abspath(out))
        if not os.path.isdir(parent):
            raise UsageError(f"--out: the folder {parent!r} does not exist")
        if self.format == "html":
            if not out.endswith(".html"):
                raise UsageError(f"--out must name an .html file with --format html, got {out!r}")
            if os.path.isdir(out):
                raise UsageError(f"--out: {out!r} is a folder")
        else:
            if os.path.exists(out) and not os.path.isdir(out):
                raise UsageError(f"--out: {out!r} exists and is not a folder (--format png writes a folder)")
            if os.path.isdir(out) and any(not f.endswith(".png") for f in os.listdir(out)):
                raise UsageError(f"--out: {out!r} holds files other than PNGs; it is replaced as a whole, "
                                 "so give a new or a previous report folder")

    def out_path(self) -> str:
        return self.out or os.path.join(self.run, "report.html" if self.format == "html" else "report")


def run(cfg: ReportConfig) -> dict:
    try:
        import matplotlib  # noqa: F401  (report_render imports it where it draws)
    except ImportError as e:
        raise EnvironmentProblem(f"radar-mjx report needs matplotlib ({e}), a dependency of radar-mjx: "
                                 "reinstall it (pip install -e .)") from None
    from radar_mjx import report_render
    from radar_mjx.report import build_report, read_run

    rep = build_report(read_run(cfg.run))
    out = os.path.abspath(cfg.out_path())
    if cfg.format == "html":
        report_render.write_html(rep, out)
        files = [out]
    else:
        files = [os.path.join(out, f) for f in report_render.write_pngs(rep, out)]
    not_recorded = [s.name for s in report_render.FIGURES if s.recorded(rep)]
    return {"run": rep.run, "out": out, "format": cfg.format, "figures": [s.name for s in report_render.FIGURES],
            "not_recorded": not_recorded, "files": len(files), "bytes": sum(os.path.getsize(f) for f in files),
            "episodes": rep.totals.episodes}
