"""CLI contract: last line is a JSON summary; misuse exits 2 naming the problem and writes nothing."""

import json
import os

import pytest

from radar_mjx import cli
from radar_mjx.envs import tasks


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_tasks_lists_ten_with_json_summary(capsys):
    """`radar-mjx tasks` prints one line per task, then a JSON summary."""
    assert cli.main(["tasks"]) == 0
    out = capsys.readouterr().out
    assert _last_json(out)["count"] == 10
    for tid in tasks.TASK_IDS:
        assert tid in out


def test_unknown_task_exits_2_with_known_list(capsys, tmp_path):
    """An unknown task name fails with exit 2 and the list of known tasks; nothing is written."""
    out_png = tmp_path / "x.png"
    assert cli.main(["render", "pour_water", "--out", str(out_png)]) == 2
    err = capsys.readouterr().err
    assert "pour_water" in err and "container_cup" in err and "close_open_box" in err
    assert not out_png.exists()
    assert cli.main(["experts", "--task", "pour_water"]) == 2


@pytest.mark.parametrize("n", ["0", "-3"])
def test_non_positive_rollouts_exit_2(capsys, n):
    """A non-positive rollout count fails with a clear message and exit code 2."""
    assert cli.main(["experts", "--task", "stack_block", "--rollouts", n]) == 2
    assert "--rollouts must be a positive integer" in capsys.readouterr().err


def test_unknown_command_exits_2(capsys):
    assert cli.main(["teleport"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_render_writes_png(capsys, tmp_path):
    """`render TASK --out FILE.png` writes a PNG of the scene headless (EGL)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    out_png = tmp_path / "scene.png"
    try:
        rc = cli.main(["render", "open_box", "--out", str(out_png), "--width", "160", "--height", "120"])
    except Exception as e:  # pragma: no cover - machines without any GL backend
        pytest.skip(f"no headless GL here: {e}")
    assert rc == 0
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _last_json(capsys.readouterr().out)["out"] == str(out_png)


def test_experts_prints_rates(capsys):
    """`experts` ends with task, rollouts, forward and reverse success rates."""
    assert cli.main(["experts", "--task", "push_block", "--rollouts", "2", "--engine", "cpu"]) == 0
    s = _last_json(capsys.readouterr().out)
    assert s["task"] == "push_block" and s["rollouts"] == 2
    assert 0.0 <= s["forward_success"] <= 1.0 and 0.0 <= s["reverse_success"] <= 1.0
