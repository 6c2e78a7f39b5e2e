"""Whole `generate` runs against a faulty OpenAI-compatible server on 127.0.0.1 (factory_vlm_server.py).

Every fault kind is injected in one run (5xx, timeouts, malformed and truncated JSON, hallucinated
objects, non-LIFO plans), a second run loses its server mid-run. Both must end normally (exit 0),
count the faults as reasons, store no episode on a verdict that was not received, and leave the
manifest equal to the files on disk.
"""

import json
import os

import pytest
from factory_common import assert_consistent, manifest
from factory_vlm_server import KINDS, FaultyServer

from radar_mjx import cli
from radar_mjx.datasets.episode import read_episode

pytest.importorskip("openai")

ARGS = ["--worlds", "2", "--task", "container_block", "--episodes", "0", "--no-progress", "--vlm", "openai",
        "--vlm-model", "test-vlm", "--vlm-timeout-s", "0.4"]


def _run(srv, out, duration_s):
    rc = cli.main(["generate", *ARGS, "--vlm-url", srv.url, "--duration", str(duration_s), "--out", out])
    with open(os.path.join(out, "summary.json")) as f:
        return rc, json.load(f)


def _errors(summary):
    rounds = summary["planner"]["rounds"]
    errs, rej = {}, {}
    for st in rounds.values():
        for k, n in st["errors"].items():
            errs[k] = errs.get(k, 0) + n
        for k, n in st["rejections"].items():
            rej[k] = rej.get(k, 0) + n
    return errs, rej


def _stored_on_received_verdicts_only(out):
    for r in manifest(out):
        ep = read_episode(os.path.join(out, r["file"]))
        assert r["vqa_received"] and all(v["received"] for v in ep.meta["subtask_vqa"])


def test_every_fault_kind_in_one_run_never_crashes(tmp_path):
    srv = FaultyServer({k: 0.12 for k in KINDS}, seed=1, stall_s=1.0)
    try:
        out = str(tmp_path / "faults")
        rc, s = _run(srv, out, 60)
    finally:
        srv.close()
    assert rc == 0
    assert all(srv.injected[k] > 0 for k in KINDS), srv.injected
    errs, rej = _errors(s)
    assert errs.get("http_503", 0) > 0 and errs.get("timeout", 0) + errs.get("budget", 0) > 0, errs
    assert rej.get("unknown_object", 0) > 0 and rej.get("not_lifo", 0) > 0, rej
    assert sum(rej.values()) > rej["unknown_object"] + rej["not_lifo"]    # malformed / truncated JSON refused
    assert s["episodes_stored"] >= 1          # the run still makes data
    assert_consistent(out)
    _stored_on_received_verdicts_only(out)


def test_server_disappearing_mid_run_never_crashes(tmp_path):
    srv = FaultyServer({}, disappear_after=12)
    out = str(tmp_path / "gone")
    try:
        rc, s = _run(srv, out, 35)
    finally:
        if not srv.gone.is_set():
            srv.close()
    assert rc == 0 and srv.gone.is_set()
    errs, _ = _errors(s)
    assert errs.get("connection", 0) > 0, errs
    assert s["failures"]["plan_rejected"] + s["failures"]["vlm_no_verdict"] > 0
    assert_consistent(out)
    _stored_on_received_verdicts_only(out)
