"""CLI contract: last line is a JSON summary; misuse exits 2 naming the problem and writes nothing."""

import json
import os
import subprocess
import sys

import numpy as np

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


def test_render_writes_png(tmp_path):
    """`render TASK --out FILE.png` writes a PNG of the scene headless, run as a user runs it:
    a fresh process, so the EGL backend is chosen before mujoco loads."""
    out_png = tmp_path / "scene.png"
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run([sys.executable, "-m", "radar_mjx.cli", "render", "open_box", "--out", str(out_png),
                        "--width", "160", "--height", "120"], env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _last_json(p.stdout)["out"] == str(out_png)
    from PIL import Image

    img = np.asarray(Image.open(out_png))
    assert img.shape == (120, 160, 3) and img.std() > 5     # a scene, not a blank frame


def test_render_without_a_usable_gl_backend_fails_cleanly(tmp_path):
    """MUJOCO_GL=glfw and no display: a clear error and exit 1, never a C abort, no file."""
    out_png = tmp_path / "scene.png"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    p = subprocess.run([sys.executable, "-m", "radar_mjx.cli", "render", "open_box", "--out", str(out_png)],
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, (p.returncode, p.stderr[-2000:])
    assert "MUJOCO_GL=egl" in p.stderr and "Traceback" not in p.stderr and not out_png.exists()


def test_experts_prints_rates(capsys):
    """`experts` ends with task, rollouts, forward and reverse success rates: both 1.0 for push_block's
    two seeded rollouts (the default suite's expert check; tests/envs/test_experts.py, marked slow, runs
    all ten tasks)."""
    assert cli.main(["experts", "--task", "push_block", "--rollouts", "2", "--engine", "cpu"]) == 0
    s = _last_json(capsys.readouterr().out)
    assert s["task"] == "push_block" and s["rollouts"] == 2 and s["seed"] == 0
    assert s["forward_success"] == 1.0 and s["reverse_success"] == 1.0, s


def test_generate_executor_gnn_without_weights_exits_2(capsys, tmp_path):
    """`--executor gnn` with no weights file exits 2 naming the path and the ways out; nothing is written."""
    out = tmp_path / "run"
    assert cli.main(["generate", "--worlds", "2", "--task", "push_block", "--executor", "gnn",
                     "--gnn-weights", str(tmp_path / "none.npz"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "none.npz" in err and "train-policy" in err and "retarget" in err and not out.exists()
    assert cli.main(["generate", "--worlds", "2", "--task", "push_block", "--executor", "retarget",
                     "--gnn-weights", "x.npz", "--out", str(out)]) == 2
    assert "--executor gnn or auto" in capsys.readouterr().err and not out.exists()
    assert cli.main(["generate", "--worlds", "2", "--task", "push_block", "--gnn-weights", "x.npz",
                     "--out", str(out)]) == 2
    assert "--gnn-weights: no such file x.npz" in capsys.readouterr().err and not out.exists()
