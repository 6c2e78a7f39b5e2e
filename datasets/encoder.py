"""Set-up of the factory's MCAP encoder processes (kept free of heavy imports: a spawned worker
imports this module, then radar_mjx.datasets.episode, nothing else; see run_folder.RunWriter)."""

from __future__ import annotations

import os
import signal
import threading
import time

PARENT_POLL_S = 1.0
# Encoders run at the lowest CPU priority: the cpu engine's physics pool uses every core and waits
# for its slowest thread, so a busy encoder at the loop's priority slows the physics itself
# (benchmarks/cpu_contention.py); at low priority encoders fill the core time the loop leaves idle,
# and the writer's byte budget still stops the loop if they fall behind.
ENCODER_NICE = 19


def init_worker() -> None:
    """Run first in each encoder process.

    SIGINT is ignored: a terminal's Ctrl-C reaches every process of the foreground group, and the
    parent, which decides when to stop, still needs its workers to encode the episodes being
    finished. A worker whose parent is gone (killed with SIGKILL: no shutdown reaches the pool)
    exits within PARENT_POLL_S instead of lingering. JAX, should anything import it here, stays off
    the accelerator. The process lowers its CPU priority by ENCODER_NICE."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(ENCODER_NICE)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(0)

    threading.Thread(target=watch, name="radar-encoder-parent-watch", daemon=True).start()
