"""`generate` killed with SIGKILL at random points, then `--resume`d: never a partial file under a final
name, the ledger covers every file, and the resumed run ends with the uninterrupted run's manifest.

Bounded: two kills (one of the first process while it writes, one of a resuming process), then one
resume to the end. The kill times are random; the seed is printed so a failure can be replayed.
"""

import os
import random
import signal
import subprocess
import sys
import time

import pytest

from factory_common import ARGS, assert_consistent, assert_crash_consistent, manifest

from radar_mjx import cli
from radar_mjx.datasets.ledger import FAILURES, load_state, read_jsonl


def _spawn(args):
    return subprocess.Popen([sys.executable, "-m", "radar_mjx.cli", "generate", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _kill_when(proc, ready, delay_s, timeout_s=180):
    """SIGKILL `proc` `delay_s` after `ready()` first holds (or return if it exits first)."""
    deadline = time.time() + timeout_s
    while time.time() < deadline and proc.poll() is None and not ready():
        time.sleep(0.05)
    time.sleep(delay_s)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    return proc.returncode


@pytest.mark.slow
def test_sigkill_at_random_points_then_resume_gives_the_uninterrupted_manifest(run_a, tmp_path, capsys):
    seed = int(os.environ.get("RADAR_KILL_SEED", time.time_ns() % 100000))
    rng = random.Random(seed)
    print(f"kill seed {seed}")
    out = str(tmp_path / "killed")
    led = os.path.join(out, "ledger.jsonl")

    def committed():
        return os.path.exists(led) and len(load_state(out).committed) >= 1

    # Kill 1: while the first episodes are being committed (0..0.4 s after the first commit row).
    rc = _kill_when(_spawn([*ARGS, "--out", out]), committed, rng.uniform(0.0, 0.4))
    assert rc in (-signal.SIGKILL, 0)
    assert_crash_consistent(out)
    # Kill 2: a resuming process, at a random point of its re-derivation (or of its writes).
    rc = _kill_when(_spawn(["--resume", out, "--no-progress"]), lambda: True, rng.uniform(2.0, 20.0))
    assert rc in (-signal.SIGKILL, 0)
    assert_crash_consistent(out)
    # The last resume runs to the bound.
    assert cli.main(["generate", "--resume", out, "--no-progress"]) == 0
    assert_consistent(out)
    assert manifest(out) == manifest(run_a)
    assert read_jsonl(os.path.join(out, FAILURES))[0] == read_jsonl(os.path.join(run_a, FAILURES))[0]   # re-derived too


def test_resume_refuses_content_flags_that_differ(run_a, tmp_path, capsys):
    """--resume keeps the run's config: a different --seed or --worlds is refused (exit 2), naming it."""
    assert cli.main(["generate", "--resume", run_a, "--seed", "3"]) == 2
    assert "--seed 3 differs" in capsys.readouterr().err
    assert cli.main(["generate", "--resume", str(tmp_path / "nope")]) == 2
    assert "not a run folder" in capsys.readouterr().err
