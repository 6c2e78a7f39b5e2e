"""The world axis over several local accelerators (jax.sharding), and the multi-host layout.

One `Mesh` with a single axis named "worlds" spans the devices; every array whose leading
axis is the world axis is placed with `PartitionSpec("worlds")` (each device holds W / n
consecutive worlds), everything else is replicated. jit-compiled functions then run SPMD on
all devices with no change to their code: GSPMD propagates the input shardings through the
vmapped bodies, so the same program runs on one device or many (one compile per layout).

    mesh = world_mesh("all")                     # every local device
    carry = shard_worlds(carry, mesh, n_worlds)  # world-axis leaves sharded, the rest replicated

Multi-host (`jax.distributed`): every process calls `initialize_distributed` before any other
JAX call, owns the devices of its host and the worlds `process_worlds(W)` gives it, and steps
only those: worlds never cross hosts, so no collective sits in the control loop.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "worlds"


def parse_devices(spec: str | int) -> int | None:
    """`--devices` value -> device count (None = all local devices). Accepts 'all' or an int >= 1."""
    if isinstance(spec, int) or (isinstance(spec, str) and spec.strip().isdigit()):
        n = int(spec)
        if n < 1:
            raise ValueError(f"--devices must be 'all' or a positive integer, got {spec!r}")
        return n
    if isinstance(spec, str) and spec.strip().lower() == "all":
        return None
    raise ValueError(f"--devices must be 'all' or a positive integer, got {spec!r}")


def world_mesh(devices: str | int = "all") -> Mesh:
    """A 1-D mesh named "worlds" over the first n local devices (all for 'all')."""
    local = jax.local_devices()
    n = parse_devices(devices)
    if n is None:
        n = len(local)
    if n > len(local):
        raise ValueError(f"--devices {n}: only {len(local)} local device(s) here ({local[0].platform})")
    return Mesh(np.array(local[:n]), (AXIS,))


def check_divisible(n_worlds: int, mesh: Mesh, what: str = "worlds") -> None:
    """Worlds must split evenly over the mesh (fixed shapes: no ragged shards)."""
    n = mesh.devices.size
    if n_worlds % n:
        raise ValueError(f"{what}: {n_worlds} worlds do not split evenly over {n} devices; "
                         f"use a multiple of {n}")


def shard_worlds(tree, mesh: Mesh, n_worlds: int):
    """Place a pytree on the mesh: leaves with leading dim n_worlds sharded over "worlds",
    all other array leaves replicated. Non-array leaves pass through unchanged."""
    check_divisible(n_worlds, mesh)
    by_world = NamedSharding(mesh, PartitionSpec(AXIS))
    replicated = NamedSharding(mesh, PartitionSpec())

    def put(x):
        if not hasattr(x, "shape") or not hasattr(x, "dtype"):
            return x
        s = by_world if (x.ndim >= 1 and x.shape[0] == n_worlds) else replicated
        return jax.device_put(x, s)

    return jax.tree.map(put, tree)


# --- multi-host ---------------------------------------------------------------------------

def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None) -> None:
    """`jax.distributed.initialize` from arguments or RADAR_COORDINATOR / RADAR_NUM_PROCESSES /
    RADAR_PROCESS_ID; a no-op for a single process. Call before any other JAX call."""
    coordinator = coordinator or os.environ.get("RADAR_COORDINATOR")
    num_processes = int(num_processes or os.environ.get("RADAR_NUM_PROCESSES", 1))
    if num_processes <= 1 or not coordinator:
        return
    process_id = int(process_id if process_id is not None else os.environ["RADAR_PROCESS_ID"])
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)


def process_worlds(n_worlds: int, process_index: int | None = None, process_count: int | None = None) -> np.ndarray:
    """Global world ids owned by one process: a contiguous block, n_worlds split evenly."""
    pi = jax.process_index() if process_index is None else process_index
    pc = jax.process_count() if process_count is None else process_count
    if n_worlds % pc:
        raise ValueError(f"--worlds {n_worlds} do not split evenly over {pc} processes")
    per = n_worlds // pc
    return np.arange(pi * per, (pi + 1) * per)
