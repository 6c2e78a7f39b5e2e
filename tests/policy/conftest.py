"""Shared fixtures of the policy tests: a tiny config, a tiny mesh bank, tiny params.

Compile time dominates these tests on a CPU (the programs are big, the data tiny), so when this
conftest is the first to touch JAX it asks XLA's CPU backend for its cheapest code generation
(`--xla_backend_optimization_level=0`: ~3x faster compiles, slower kernels, no change in results
beyond float reassociation). If JAX is already initialised (a full-suite run), it changes nothing.
"""

from __future__ import annotations

import os

if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    try:
        from jax._src import xla_bridge as _xb

        _ready = bool(getattr(_xb, "_backends", {}))
    except Exception:  # private API moved: leave the flags alone
        _ready = True
    if not _ready:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402
import pytest  # noqa: E402

from radar_mjx.policy import config, meshes, model, pseudo  # noqa: E402


@pytest.fixture(scope="session")
def tiny_cfg():
    """One layer per sub-network (compiles fastest)."""
    return config.tiny()


@pytest.fixture(scope="session")
def tiny2_cfg():
    """Two layers per sub-network: exercises the cross-layer caching of phi's cond and psi's rel_cond."""
    return config.tiny(layers=2)


@pytest.fixture(scope="session")
def tiny_bank_np():
    return meshes.build(n_meshes=12, n_surface=128, n_queries=128, seed=0)


@pytest.fixture(scope="session")
def tiny_bank(tiny_bank_np):
    return pseudo.bank_to_device(tiny_bank_np)


@pytest.fixture(scope="session")
def tiny_pcfg():
    return pseudo.PseudoConfig(samples_per_task=2, t_max=64)


@pytest.fixture(scope="session")
def tiny_params(tiny_cfg):
    return model.init(jax.random.PRNGKey(0), tiny_cfg)


@pytest.fixture(scope="session")
def tiny2_params(tiny2_cfg):
    return model.init(jax.random.PRNGKey(0), tiny2_cfg)


@pytest.fixture(scope="session")
def tiny_batch(tiny_bank, tiny_cfg, tiny_pcfg):
    """Two pseudo-tasks x two samples (one compile of the generator for the whole session)."""
    gen = jax.jit(lambda k: pseudo.sample_batch(k, tiny_bank, 2, tiny_cfg, tiny_pcfg))
    return gen, gen(jax.random.PRNGKey(0))
