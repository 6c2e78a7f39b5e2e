"""Encoder processes of the factory's writer: they outlive neither their parent nor a Ctrl-C
decision of the parent (the SIGINT side is in test_generate.py), and they yield the CPU to the loop."""

import subprocess
import sys
import time

SCRIPT = """
import concurrent.futures, multiprocessing, os, signal
from radar_mjx.datasets import encoder
pool = concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                              initializer=encoder.init_worker)
print(pool.submit(os.getpid).result(), flush=True)
os.kill(os.getpid(), signal.SIGKILL)      # no shutdown reaches the pool
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"     # a zombie has exited
    except FileNotFoundError:
        return False


def test_worker_exits_when_its_parent_is_killed():
    p = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=30)
    assert p.returncode == -9, p.stderr[-2000:]
    worker = int(p.stdout.split()[0])
    deadline = time.time() + 10
    while _alive(worker) and time.time() < deadline:
        time.sleep(0.2)
    assert not _alive(worker), f"encoder process {worker} outlived its killed parent"


NICE_SCRIPT = """
import concurrent.futures, multiprocessing, os
from radar_mjx.datasets import encoder
with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                            initializer=encoder.init_worker) as pool:
    print(os.nice(0), pool.submit(os.nice, 0).result(), encoder.ENCODER_NICE)
"""


def test_worker_runs_at_a_lower_cpu_priority_than_its_parent():
    p = subprocess.run([sys.executable, "-c", NICE_SCRIPT], capture_output=True, text=True, timeout=30)
    assert p.returncode == 0, p.stderr[-2000:]
    parent, worker, step = map(int, p.stdout.split())
    assert step > 0
    assert worker == min(19, parent + step)
