"""`generate --vlm openai` misuse and dead servers at start: a one-line error naming the flag or the
URL and the cause, exit 2, and no run folder (a server lost mid-run: test_vlm_faults.py).

The servers are on 127.0.0.1: a port nothing listens on (connection refused), a socket that accepts
connections and never answers, and the scripted OpenAI-compatible server of factory_vlm_server.py.
"""

import os
import socket
import subprocess
import sys

import pytest
from factory_vlm_server import FaultyServer

from radar_mjx import cli

pytest.importorskip("openai")

BASE = ["generate", "--worlds", "2", "--task", "push_block", "--vlm", "openai", "--no-progress"]


@pytest.fixture(autouse=True)
def _no_env(monkeypatch):
    for k in ("RADAR_VLM_URL", "RADAR_VLM_MODEL"):
        monkeypatch.delenv(k, raising=False)


def _refusing_url() -> str:
    """A loopback port that was just free: connecting to it is refused."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"http://127.0.0.1:{port}/v1"


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_missing_model_exits_2_naming_the_flag(tmp_path, capsys):
    out = tmp_path / "never"
    rc = cli.main([*BASE, "--vlm-url", _refusing_url(), "--episodes", "1", "--out", str(out)])
    assert rc == 2
    assert "--vlm-model" in _one_line_error(capsys)
    assert not out.exists()


def test_refused_connection_exits_2_naming_the_url(tmp_path, capsys):
    url = _refusing_url()
    out = tmp_path / "never"
    rc = cli.main([*BASE, "--vlm-url", url, "--vlm-model", "x", "--episodes", "1", "--out", str(out)])
    assert rc == 2
    err = _one_line_error(capsys)
    assert url in err and "refused" in err.lower(), err
    assert not out.exists()


def test_silent_server_exits_2_after_the_probe_timeout(tmp_path, capsys):
    """The listener accepts (the kernel completes the handshake) but never reads or answers."""
    lst = socket.socket()
    lst.bind(("127.0.0.1", 0))
    lst.listen(8)
    url = f"http://127.0.0.1:{lst.getsockname()[1]}/v1"
    out = tmp_path / "never"
    try:
        rc = cli.main([*BASE, "--vlm-url", url, "--vlm-model", "x", "--vlm-timeout-s", "1", "--episodes", "1",
                       "--out", str(out)])
    finally:
        lst.close()
    assert rc == 2
    err = _one_line_error(capsys)
    assert url in err and "no answer" in err, err
    assert not out.exists()


def test_unserved_model_exits_2_listing_what_the_server_serves(tmp_path, capsys):
    srv = FaultyServer({})
    try:
        out = tmp_path / "never"
        rc = cli.main([*BASE, "--vlm-url", srv.url, "--vlm-model", "not-there", "--episodes", "1",
                       "--out", str(out)])
    finally:
        srv.close()
    assert rc == 2
    err = _one_line_error(capsys)
    assert "'not-there'" in err and "test-vlm" in err, err
    assert not out.exists()


def test_the_command_line_itself_exits_2_with_one_line(tmp_path):
    """The real entry point in a child process: exit code 2, one stderr line, nothing written."""
    out = tmp_path / "never"
    env = {k: v for k, v in os.environ.items() if k not in ("RADAR_VLM_URL", "RADAR_VLM_MODEL")}
    res = subprocess.run([sys.executable, "-m", "radar_mjx.cli", *BASE, "--vlm-url", _refusing_url(),
                          "--vlm-model", "x", "--episodes", "1", "--out", str(out)],
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("radar-mjx generate: --vlm-url:"), res.stderr[-2000:]
    assert not out.exists()
