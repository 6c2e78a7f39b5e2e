"""Shared helpers of the benchmark scripts: atomic JSON output and the machine/version record."""

from __future__ import annotations

import os
import platform
import sys


def write_json(path: str, obj: dict) -> None:
    """Atomic JSON write (rewritten after every row, so a killed run keeps what it measured)."""
    from radar_mjx.datasets.files import write_json_atomic

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write_json_atomic(path, obj)


def environment() -> dict:
    """Machine, devices and versions, recorded beside every result."""
    import jax
    import mujoco

    return {"machine": platform.node(), "processor": platform.processor(), "cpu_count": os.cpu_count(),
            "jax": jax.__version__, "jax_backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
            "mujoco": mujoco.__version__, "python": sys.version.split()[0]}
