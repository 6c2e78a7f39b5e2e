"""Shared fixtures of the factory tests: one small reference run, made once per session."""

import pytest

from factory_common import ARGS

from radar_mjx import cli


@pytest.fixture(scope="session")
def run_a(tmp_path_factory):
    """An uninterrupted `generate` run with ARGS (the reference the other runs are compared with), and
    its report.html (the other runs skip the report, 1.5-6 s each)."""
    out = str(tmp_path_factory.mktemp("runs") / "a")
    assert cli.main(["generate", *[a for a in ARGS if a != "--no-report"], "--out", out]) == 0
    return out


@pytest.fixture(scope="session")
def run_four(tmp_path_factory):
    """A run like run_a that stores 4 episodes (two D pairs), for the ledger's crash instants that
    need committed episodes before and after the one a process dies on."""
    out = str(tmp_path_factory.mktemp("runs") / "four")
    args = list(ARGS)
    args[args.index("--episodes") + 1] = "4"
    assert cli.main(["generate", *args, "--out", out]) == 0
    return out
