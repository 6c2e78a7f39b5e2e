"""Shared fixtures of the factory tests: one small reference run, made once per session."""

import pytest

from factory_common import ARGS

from radar_mjx import cli


@pytest.fixture(scope="session")
def run_a(tmp_path_factory):
    """An uninterrupted `generate` run with ARGS (the reference the other runs are compared with)."""
    out = str(tmp_path_factory.mktemp("runs") / "a")
    assert cli.main(["generate", *ARGS, "--out", out]) == 0
    return out
