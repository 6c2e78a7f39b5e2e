"""`IPConfig`: the static sizes of the IP-S graph-diffusion policy (research note section 9.1).

A frozen, hashable dataclass: it is passed to jitted functions as a static argument, so one value
of it is one compile. `tiny()` gives the CPU-test size.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class IPConfig:
    # --- context and horizon -------------------------------------------------------------------
    n_demos: int = 2
    """N_max context demos; fewer are given by `demo_mask`."""
    n_waypoints: int = 10
    """L waypoints per context demo."""
    horizon: int = 8
    """T predicted future relative EE poses (+ gripper) per call."""
    n_points: int = 512
    """P points per cloud (object points only, segmented)."""
    # --- geometry encoder (two set-abstraction levels, nearest-centroid mean aggregation) -------
    sa1_centroids: int = 64
    """Farthest-point samples of level 1 (P -> this)."""
    scene_nodes: int = 16
    """M: farthest-point samples of level 2 = scene nodes per cloud."""
    sa1_msg: tuple[int, ...] = (64, 64, 64)
    """Level-1 message MLP widths, input PE((p - c) * sa1_scale) (63-d)."""
    sa1_out: tuple[int, ...] = (128, 128)
    """Level-1 global MLP widths after the mean."""
    sa2_msg: tuple[int, ...] = (128, 128, 128)
    """Level-2 message MLP widths, input [x1, PE((c1 - c2) * sa2_scale)]."""
    sa2_out: tuple[int, ...] = (128, 128)
    """Level-2 global MLP widths; the last is GEO, the scene-node feature width."""
    sa1_scale: float = 20.0
    """Scale of level-1 relative positions before the PE (1/m)."""
    sa2_scale: float = 5.0
    """Scale of level-2 relative positions before the PE (1/m)."""
    pe_freqs: int = 10
    """NeRF PE frequencies 2^0..2^(n-1); 3-d inputs give 3 + 6 n features (63)."""
    occ_hidden: int = 128
    """Occupancy decoder width (pretraining only)."""
    occ_blocks: int = 4
    """Residual blocks of the occupancy decoder."""
    occ_scale: float = 10.0
    """Scale of query-to-centroid offsets before the PE (1/m)."""
    # --- graph transformers -------------------------------------------------------------------
    hidden: int = 256
    """D, node state width."""
    heads: int = 8
    """Attention heads; head width = hidden / heads."""
    layers: int = 2
    """Layers per sub-network (sigma, phi, psi)."""
    emb_dim: int = 112
    """Gripper node learned embedding width (one row per keypoint and block kind)."""
    grip_dim: int = 16
    """Width of the Linear(1 -> grip_dim) grip-state input of gripper nodes."""
    k_dim: int = 64
    """Sinusoidal diffusion-step embedding width (added to action gripper inputs)."""
    # --- diffusion ----------------------------------------------------------------------------
    diffusion_steps: int = 100
    """Training diffusion steps (squaredcos_cap_v2 schedule)."""
    trans_step_m: float = 0.01
    """Per-horizon-step translation bound (m): action j is normalised by trans_step_m * (j + 1)."""
    rot_step_deg: float = 3.0
    """Per-horizon-step rotation bound (deg)."""
    # --- numerics -----------------------------------------------------------------------------
    compute_dtype: str = "float32"
    """Matmul dtype: float32 or bfloat16 (LayerNorm, softmax, PE, geometry stay float32)."""

    def __post_init__(self):
        if self.hidden % self.heads:
            raise ValueError(f"hidden={self.hidden} is not divisible by heads={self.heads}")
        if self.compute_dtype not in ("float32", "bfloat16"):
            raise ValueError(f"compute_dtype must be float32 or bfloat16, got {self.compute_dtype!r}")
        if self.scene_nodes > self.sa1_centroids or self.sa1_centroids > self.n_points:
            raise ValueError("need scene_nodes <= sa1_centroids <= n_points")

    @property
    def geo_dim(self) -> int:
        """GEO, the scene-node feature width."""
        return self.sa2_out[-1]

    @property
    def head_dim(self) -> int:
        return self.hidden // self.heads

    @property
    def dtype(self):
        return jnp.bfloat16 if self.compute_dtype == "bfloat16" else jnp.float32

    @property
    def n_kp(self) -> int:
        """G gripper keypoint nodes per block."""
        return 6

    @property
    def pe_dim(self) -> int:
        return 3 * (1 + 2 * self.pe_freqs)


def tiny(**overrides) -> IPConfig:
    """A small config for CPU tests: the same structure with tiny widths and clouds, and one layer per
    sub-network (pass layers=2 to exercise the multi-layer caching paths)."""
    base = dict(n_waypoints=4, n_points=64, sa1_centroids=16, scene_nodes=8, sa1_msg=(16, 16),
                sa1_out=(16, 16), sa2_msg=(16, 16), sa2_out=(16, 16), pe_freqs=4, occ_hidden=16,
                occ_blocks=1, hidden=32, heads=2, layers=1, emb_dim=8, grip_dim=4, k_dim=8)
    base.update(overrides)
    return IPConfig(**base)
