"""Crash recovery from the ledger, one test per instant a process can die at (built from real episode
files of the reference run, so no generate process is needed here)."""

import json
import os
import shutil

import pytest
from factory_common import assert_consistent, manifest

from radar_mjx import cli
from radar_mjx.datasets.ledger import Ledger, load_state, read_jsonl, recover, write_manifest


def _copy_run(run, dst, n_committed, n_manifest=None):
    """A run folder holding the first `n_committed` episodes of run_four (ledger rows and files) and the
    first `n_manifest` manifest rows (default: all committed)."""
    rows = manifest(run)
    assert len(rows) >= 4, "the ledger tests need a run of at least 4 episodes"
    os.makedirs(os.path.join(dst, "episodes"))
    shutil.copy(os.path.join(run, "config.json"), dst)
    led = Ledger(str(dst))
    for r in rows[:n_committed]:
        led.commit(r)
        shutil.copy(os.path.join(run, r["file"]), os.path.join(dst, r["file"]))
    write_manifest(str(dst), rows[:n_committed if n_manifest is None else n_manifest])
    return rows


def test_killed_while_writing_the_temp_file(run_four, tmp_path):
    """A partial temp file with no ledger row is deleted; committed episodes are untouched."""
    rows = _copy_run(run_four, tmp_path, 2)
    data = open(os.path.join(run_four, rows[2]["file"]), "rb").read()
    with open(os.path.join(tmp_path, rows[2]["file"] + ".tmp-4242"), "wb") as f:
        f.write(data[: len(data) // 2])
    rec = recover(str(tmp_path))
    assert rec.temp_files_removed == 1 and len(rec.state.committed) == 2
    assert_consistent(str(tmp_path))


def test_killed_after_the_ledger_row_before_the_rename(run_four, tmp_path):
    """A committed episode whose complete temp file is there is renamed into place and listed."""
    rows = _copy_run(run_four, tmp_path, 2)
    Ledger(str(tmp_path)).commit(rows[2])
    shutil.copy(os.path.join(run_four, rows[2]["file"]), os.path.join(tmp_path, rows[2]["file"] + ".tmp-4242"))
    rec = recover(str(tmp_path))
    assert rec.renamed_into_place == 1 and rec.manifest_rows_added == 1
    assert_consistent(str(tmp_path))
    assert manifest(str(tmp_path)) == rows[:3]


def test_killed_after_the_rename_before_the_manifest_row(run_four, tmp_path):
    rows = _copy_run(run_four, tmp_path, 3, n_manifest=2)
    rec = recover(str(tmp_path))
    assert rec.manifest_rows_added == 1
    assert manifest(str(tmp_path)) == rows[:3]


def test_torn_ledger_and_manifest_lines_are_cut(run_four, tmp_path):
    """A line cut mid-append (no newline) is dropped; the rows before it stay."""
    rows = _copy_run(run_four, tmp_path, 2)
    for name in ("ledger.jsonl", "manifest.jsonl"):
        with open(os.path.join(tmp_path, name), "a") as f:
            f.write(json.dumps({"event": "commit", "episode_index": 9})[:20])
    rec = recover(str(tmp_path))
    assert rec.torn_lines_cut == 2
    assert manifest(str(tmp_path)) == rows[:2]
    assert all(line.endswith("\n") for line in open(os.path.join(tmp_path, "ledger.jsonl")))


def test_a_damaged_complete_line_is_an_error_not_a_torn_append(tmp_path):
    (tmp_path / "ledger.jsonl").write_text('{"event": "session"}\nnot json\n{"event": "session"}\n')
    with pytest.raises(ValueError, match="line 2"):
        read_jsonl(str(tmp_path / "ledger.jsonl"))


def test_committed_episode_without_any_file_is_aborted(run_four, tmp_path):
    rows = _copy_run(run_four, tmp_path, 2)
    Ledger(str(tmp_path)).commit(rows[2])
    rec = recover(str(tmp_path))
    assert rec.aborted == 1 and 2 in load_state(str(tmp_path)).aborted
    assert_consistent(str(tmp_path))


def test_stray_or_altered_final_files_are_quarantined(run_four, tmp_path):
    """A final-named file the ledger does not commit, or with another sha256, is moved aside."""
    rows = _copy_run(run_four, tmp_path, 2)
    shutil.copy(os.path.join(run_four, rows[3]["file"]), os.path.join(tmp_path, rows[3]["file"]))
    with open(os.path.join(tmp_path, rows[1]["file"]), "r+b") as f:
        f.seek(100)
        f.write(b"\x00\x01\x02")
    rec = recover(str(tmp_path))
    assert sorted(rec.quarantined) == sorted(os.path.basename(rows[i]["file"]) for i in (1, 3))
    assert manifest(str(tmp_path)) == rows[:1]
    assert_consistent(str(tmp_path))


def test_run_from_before_the_ledger_is_migrated(run_four, tmp_path):
    rows = manifest(run_four)
    os.makedirs(tmp_path / "episodes")
    shutil.copy(os.path.join(run_four, "config.json"), tmp_path)
    for r in rows:
        shutil.copy(os.path.join(run_four, r["file"]), os.path.join(tmp_path, r["file"]))
    write_manifest(str(tmp_path), rows)
    rec = recover(str(tmp_path))
    assert rec.migrated_from_manifest == len(rows)
    assert_consistent(str(tmp_path))


def test_runs_check_and_repair_cli(run_four, tmp_path, capsys):
    _copy_run(run_four, tmp_path, 3, n_manifest=2)
    assert cli.main(["runs", "check", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["manifest_equals_files"] is False
    assert cli.main(["runs", "repair", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["manifest_equals_files"] is True
