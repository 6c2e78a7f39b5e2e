"""`radar-mjx runs drop|merge`: ledger, manifest and files stay consistent; a resume respects drops."""

import json
import os
import shutil

from factory_common import assert_consistent, manifest

from radar_mjx import cli
from radar_mjx.datasets.ledger import file_sha256, load_state


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_drop_merge_and_resume_after_a_drop(run_a, tmp_path, capsys):
    b = str(tmp_path / "b")
    shutil.copytree(run_a, b)
    rows = manifest(b)
    rev = [r for r in rows if r["kind"] == "reverse"]
    assert cli.main(["runs", "drop", b, "--where", "kind=reverse", "--dry-run"]) == 0
    assert _last_json(capsys)["would_drop"] == len(rev) and len(manifest(b)) == len(rows)
    assert cli.main(["runs", "drop", b, "--where", "kind=reverse"]) == 0
    out = _last_json(capsys)
    assert out["dropped"] == len(rev) and out["manifest_equals_files"] is True
    assert_consistent(b)
    assert [r["kind"] for r in manifest(b)] == ["forward"] * (len(rows) - len(rev))
    assert sorted(os.listdir(os.path.join(b, "dropped"))) == sorted(os.path.basename(r["file"]) for r in rev)
    assert load_state(b).dropped == {r["episode_index"] for r in rev}

    # Merge: b's episodes are byte-identical to run_a's, so they are stored once.
    m = str(tmp_path / "m")
    assert cli.main(["runs", "merge", run_a, b, "--out", m]) == 0
    out = _last_json(capsys)
    assert out["episodes"] == len(rows) and out["duplicates_skipped"] == len(rows) - len(rev)
    assert_consistent(m)
    merged = manifest(m)
    assert [r["episode_index"] for r in merged] == list(range(len(rows)))
    for r in merged:
        assert file_sha256(os.path.join(m, r["file"])) == r["sha256"]
        assert r["source"]["run"] == os.path.abspath(run_a)
    assert cli.main(["generate", "--resume", m]) == 2                    # a merged run is not resumable
    assert "runs merge" in capsys.readouterr().err

    # Resume after the drop: dropped episodes are not written again, the others are re-derived and match.
    assert cli.main(["generate", "--resume", b, "--no-progress"]) == 0
    s = _last_json(capsys)["resumed"]
    assert s["skipped_dropped"] == len(rev) and s["verified"] == len(rows) - len(rev) and s["mismatched"] == 0
    assert_consistent(b)
    assert manifest(b) == [r for r in rows if r["kind"] != "reverse"]


def test_bad_runs_input_exits_2(run_a, tmp_path, capsys):
    assert cli.main(["runs", "drop", run_a, "--where", "colour=red"]) == 2
    assert "--where: unknown key 'colour'" in capsys.readouterr().err
    assert cli.main(["runs", "drop", run_a, "--where", "kind"]) == 2
    assert cli.main(["runs", "merge", run_a, "--out", str(tmp_path / "x")]) == 2
    assert "at least two" in capsys.readouterr().err
    assert cli.main(["runs", "merge", run_a, run_a, "--out", str(tmp_path / "x")]) == 2
    assert cli.main(["runs", "merge", run_a, str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
