"""Shared fixtures of the policy tests: a tiny config, a tiny mesh bank, tiny params.

XLA's cheapest CPU code generation is set for the whole suite in tests/conftest.py.
"""

from __future__ import annotations

import jax
import pytest

from radar_mjx.policy import config, meshes, model, pseudo


def pytest_configure(config):
    # Tests that compile the generator, a training chunk or a closed loop take more than ~20 s on
    # the 2-core VM; `-m "not slow"` skips them.
    config.addinivalue_line("markers", "slow: compiles the generator, a training chunk or a closed loop (> ~20 s)")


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
    return pseudo.PseudoConfig(samples_per_task=2, t_max=64, grip_hold_steps=4)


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


@pytest.fixture(scope="module")
def bank_path(tmp_path_factory, tiny_bank_np):
    """The tiny mesh bank as a file, for the trainer's `mesh_bank`."""
    path = tmp_path_factory.mktemp("bank") / "bank.npz"
    meshes.save(path, tiny_bank_np)
    return str(path)

