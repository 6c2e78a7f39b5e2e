"""`radar-mjx report` and generate's report.html on the small reference run (`run_a`, conftest.py)."""

import json
import os
import re
import shutil

import pytest

from radar_mjx import cli, report
from radar_mjx.report_render import FIGURES

from factory_common import manifest


def _figure_blocks(page: str) -> dict[str, tuple[str, str]]:
    """name -> (data-recorded, the figure element's text) of every <figure> of a report page."""
    return {m[1]: (m[2], m[3]) for m in re.finditer(
        r"<figure id='fig-([a-z_]+)' data-recorded='(yes|no)'>(.*?)</figure>", page, re.S)}


def _table_row(page: str, key: str) -> list[str]:
    """The cells of the table row with data-key `key`."""
    m = re.search(rf'<tr data-key="{re.escape(key)}">(.*?)</tr>', page, re.S)
    assert m, f"no table row {key!r}"
    return re.findall(r"<td>(.*?)</td>", m[1], re.S)


def _read(path: str) -> str:
    with open(path, encoding="utf-8") as f:
        return f.read()


def test_generate_writes_a_report_with_every_figure_populated(run_a):
    """generate's RUN/report.html has every figure drawn from data (none 'not recorded'), each an inline SVG."""
    page = _read(os.path.join(run_a, "report.html"))
    blocks = _figure_blocks(page)
    assert sorted(blocks) == sorted(s.name for s in FIGURES)
    for name, (recorded, body) in blocks.items():
        assert recorded == "yes", f"{name}: {body[-300:]}"
        assert "<svg" in body and "not recorded" not in body, name
    assert "<img" not in page and "src=" not in page and "href=\"http" not in page   # self-contained
    ids = re.findall(r'\bid="([^"]+)"', page)
    refs = set(re.findall(r'(?:url\(#|href="#)([^)"]+)', page))
    assert len(ids) == len(set(ids)) and refs <= set(ids)   # figures' SVG ids do not collide on the page


def test_report_tables_equal_the_manifest_counts(run_a, tmp_path):
    """The summary and per-task tables show the manifest's counts; the JSON line names the file."""
    out = tmp_path / "r.html"
    assert cli.main(["report", run_a, "--out", str(out)]) == 0
    page = _read(str(out))
    rows = manifest(run_a)
    fw = [r for r in rows if r["kind"] == "forward"]
    expect = {"episodes": len(rows), "forward": len(fw), "reverse": len(rows) - len(fw),
              "dual_pairs": sum("D" in r["fsm_path"] for r in fw), "single": sum("E" in r["fsm_path"] for r in fw)}
    assert expect["episodes"] >= 2 and expect["reverse"] >= 1
    for key, n in expect.items():
        assert _table_row(page, key)[1] == str(n), key
    for task in {r["task"] for r in rows}:
        rs = [r for r in rows if r["task"] == task]
        cells = _table_row(page, task)
        assert cells[:5] == [task, str(len(rs)), str(sum(r["kind"] == "forward" and "D" in r["fsm_path"] for r in rs)),
                             str(sum(r["kind"] == "forward" and "E" in r["fsm_path"] for r in rs)),
                             str(sum(r["kind"] == "reverse" for r in rs))]
    with open(os.path.join(run_a, "summary.json")) as f:
        assert json.load(f)["episodes_stored"] == len(rows)   # the run's own count agrees too
    assert os.listdir(tmp_path) == ["r.html"]   # no temporary file left


def test_report_png_writes_one_file_per_figure(run_a, tmp_path, capsys):
    """--format png: a folder with one PNG per figure; rendering again replaces it."""
    out = tmp_path / "figs"
    for _ in range(2):
        assert cli.main(["report", run_a, "--format", "png", "--out", str(out)]) == 0
    assert sorted(os.listdir(out)) == sorted(f"{s.name}.png" for s in FIGURES)
    for f in os.listdir(out):
        with open(out / f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.listdir(tmp_path) == ["figs"]
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["files"] == len(FIGURES) and summary["not_recorded"] == []


def test_report_of_a_run_without_progress_or_summary(run_a, tmp_path):
    """No progress.jsonl: episodes over time come from the episode file times and memory is 'not recorded';
    without usable file times or summary.json, those figures say 'not recorded' and the rest still render."""
    run = str(tmp_path / "run")
    shutil.copytree(run_a, run)      # copy2: modification times kept
    os.remove(os.path.join(run, "progress.jsonl"))
    rep = report.build_report(report.read_run(run))
    assert rep.timeline.source == "episode file times" and rep.timeline.stored[-1] == len(manifest(run))
    assert cli.main(["report", run, "--out", str(tmp_path / "a.html")]) == 0
    blocks = _figure_blocks(_read(str(tmp_path / "a.html")))
    assert blocks["episodes_over_time"][0] == "yes" and "episode file times" in blocks["episodes_over_time"][1]
    assert blocks["memory"][0] == "no" and "not recorded" in blocks["memory"][1]

    os.remove(os.path.join(run, "summary.json"))          # killed before its summary
    first = os.path.join(run, manifest(run)[0]["file"])
    os.utime(os.path.join(run, "config.json"), (os.stat(first).st_mtime + 10,) * 2)   # times unusable
    assert cli.main(["report", run, "--out", str(tmp_path / "b.html")]) == 0
    page = _read(str(tmp_path / "b.html"))
    blocks = _figure_blocks(page)
    assert {n for n, (rec, _) in blocks.items() if rec == "no"} == {"episodes_over_time", "time_by_phase", "memory"}
    assert _table_row(page, "episodes")[1] == str(len(manifest(run)))
    assert "stored episodes" in blocks["vqa_confusion"][1]   # the confusion falls back to the manifest


def test_memory_figure_plots_device_memory_where_recorded(run_a, tmp_path):
    """Rows with device_bytes_in_use (a GPU run) add a device-memory panel in MiB; CPU rows say not reported."""
    run = str(tmp_path / "run")
    shutil.copytree(run_a, run)
    path = os.path.join(run, "progress.jsonl")
    rows = [json.loads(line) for line in _read(path).splitlines()]
    assert len(rows) >= 2 and all(r["device_bytes_in_use"] is None for r in rows)   # the cpu engine
    with open(path, "w") as f:
        f.writelines(json.dumps(dict(r, device_bytes_in_use=(i + 1) * 2**30)) + "\n" for i, r in enumerate(rows))
    rep = report.build_report(report.read_run(run))
    assert rep.timeline.device_mb == tuple(float((i + 1) * 1024) for i in range(len(rows)))
    assert cli.main(["report", run, "--out", str(tmp_path / "m.html")]) == 0
    memory = _figure_blocks(_read(str(tmp_path / "m.html")))["memory"][1]
    assert "device in use (MiB)" in memory and "not reported" not in memory
    cpu = _figure_blocks(_read(os.path.join(run_a, "report.html")))["memory"][1]
    assert "not reported by JAX" in cpu and "device in use" not in cpu


@pytest.mark.parametrize("case", ["missing", "not_a_run", "bad_out"])
def test_report_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, case):
    """A missing or non-run RUN, or an --out that is not .html: exit 2, a message naming the flag, no file."""
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text("{}")     # a run folder as far as RUN's check goes
    run = {"missing": tmp_path / "nope", "not_a_run": tmp_path, "bad_out": tmp_path / "run"}[case]
    out = tmp_path / ("r.txt" if case == "bad_out" else "r.html")
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    assert cli.main(["report", str(run), "--out", str(out)]) == 2
    assert ("--out" if case == "bad_out" else "RUN") in capsys.readouterr().err
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before


def test_a_failing_report_only_warns(run_a, monkeypatch):
    """generate's end-of-run report never raises: a rendering failure is one warning and no path."""
    from radar_mjx import report_render

    def boom(*a, **k):
        raise RuntimeError("disk full")
    monkeypatch.setattr(report_render, "write_html", boom)
    warnings = []
    assert report.write_run_report(run_a, warn=warnings.append) is None
    assert len(warnings) == 1 and "disk full" in warnings[0] and "radar-mjx report" in warnings[0]
