"""Whole `generate` runs against a faulty OpenAI-compatible server on 127.0.0.1 (factory_vlm_server.py).

Every fault kind is injected in one run (5xx, timeouts, malformed and truncated JSON, hallucinated
objects, non-LIFO plans) on a fixed schedule, a second run loses its server mid-run and must end by
itself. Both must end normally (exit 0),
count the faults as reasons, store no episode on a verdict that was not received, and leave the
manifest equal to the files on disk.
"""

import json
import os
import re

import pytest
from factory_common import assert_consistent, manifest
from factory_vlm_server import KINDS, FaultyServer

from radar_mjx import cli
from radar_mjx.datasets.episode import read_episode

pytest.importorskip("openai")

ARGS = ["--worlds", "2", "--task", "container_block", "--no-progress", "--vlm", "openai",
        "--vlm-model", "test-vlm", "--vlm-timeout-s", "0.4"]


MAX_STEPS = 20000    # a bound by work: a run that stops by itself ends far below it


def _run(srv, out, episodes=0, extra=()):
    rc = cli.main(["generate", *ARGS, "--vlm-url", srv.url, "--duration-s", "0", "--max-control-steps", str(MAX_STEPS),
                   "--episodes", str(episodes), *extra, "--out", out])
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


# Plan requests cycle through every kind (then two good ones), the other stages get one fault in four.
SCHEDULE = {"plan": ["hallucinated", "not_lifo", "5xx", "malformed", "truncated", "timeout", None, None],
            **{st: ["5xx", None, "truncated", None, "timeout", None, "malformed", None]
               for st in ("grounding", "vqa_question", "vqa_answer", "decision")}}


@pytest.mark.slow
def test_every_fault_kind_in_one_run_never_crashes(tmp_path):
    srv = FaultyServer(schedule=SCHEDULE, stall_s=1.0)
    try:
        out = str(tmp_path / "faults")
        rc, s = _run(srv, out, episodes=1)
    finally:
        srv.close()
    assert rc == 0
    assert all(srv.injected[k] > 0 for k in KINDS), srv.injected
    errs, rej = _errors(s)
    # 503s and timeouts are absorbed by the client's bounded retries (the retry gets the next answer).
    retries = sum(st["retries"] for st in s["planner"]["rounds"].values())
    assert retries >= srv.injected["5xx"] + srv.injected["timeout"] - sum(errs.values()) > 0, (retries, errs)
    assert rej.get("unknown_object", 0) > 0 and rej.get("not_lifo", 0) > 0, rej
    assert sum(rej.values()) > rej["unknown_object"] + rej["not_lifo"]    # malformed / truncated JSON refused
    assert s["episodes_stored"] >= 1          # the run still makes data (and stops at --episodes 1)
    assert_consistent(out)
    _stored_on_received_verdicts_only(out)


@pytest.mark.slow
def test_server_disappearing_mid_run_ends_the_run_cleanly(tmp_path, capsys):
    """The server dies after 12 requests (mid-reverse). After --vlm-max-failed-rounds request rounds
    without an answer the run ends by itself (no signal, no wall-time bound): exit 0, the reason in the
    summary and on stderr, the faults counted, every committed episode on disk and in the manifest."""
    srv = FaultyServer({}, disappear_after=12)
    out = str(tmp_path / "gone")
    try:
        rc, s = _run(srv, out, episodes=0, extra=["--vlm-max-failed-rounds", "2"])
    finally:
        if not srv.gone.is_set():
            srv.close()
    err = capsys.readouterr().err
    assert rc == 0 and srv.gone.is_set()
    assert s["stop_reason"] == "vlm_unreachable" and s["interrupted"] is False
    assert s["control_steps_per_world"] < MAX_STEPS          # it stopped by itself, not at the bound
    assert re.search(r"answered none of the last \d+ request rounds \(connection", err), err
    errs, _ = _errors(s)
    assert errs.get("connection", 0) > 0, errs
    assert s["failures"]["plan_rejected"] + s["failures"]["vlm_no_verdict"] > 0
    assert_consistent(out)
    assert len(manifest(out)) == s["episodes_stored"]
    _stored_on_received_verdicts_only(out)
