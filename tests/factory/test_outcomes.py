"""What became of every attempt (radar_mjx/outcomes.py), and the inspect table (radar_mjx/task_table.py).

Unit tests build a round by hand and route it (routing.route), then read its failures; the end-to-end
test runs the factory on the cpu engine over three tasks with a small --episodes and checks that
exactly N are stored over every task, and that summary.json, planner_stats.json, manifest.jsonl,
failures.jsonl and `radar-mjx inspect` tell the same numbers.
"""

import collections
import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx import cli, outcomes, routing
from radar_mjx import fsm as F
from radar_mjx.carry import GroupState, GroupStatic
from radar_mjx.chunk import H, SETTLE_STEPS
from radar_mjx.envs import predicates, tasks
from radar_mjx.planner.rounds import ResolvedPlan, ResolvedStep
from radar_mjx.planner.vqa import VqaOutcome
from radar_mjx.records import Parked, Pending, Span
from radar_mjx.report import RunFiles, read_run
from radar_mjx.task_table import TASK_WIDTH, format_table, task_rows

TASK = tasks.get_task("container_block")
W = 4
WORLD_IDS = np.arange(10, 10 + W)


@dataclasses.dataclass
class _Ro:
    obj_pos: np.ndarray


@dataclasses.dataclass
class _Seen:
    """The carry fields routing and outcomes read (a stand-in for carry.Carry)."""

    hold: np.ndarray
    nsub: np.ndarray
    settle: np.ndarray
    q_cmd: np.ndarray
    ro: _Ro
    init_ro: _Ro


def _seen(hold=0, settle=SETTLE_STEPS):
    pos = np.zeros((W, len(TASK.objects), 3), np.float32)
    return _Seen(hold=np.full(W, hold), nsub=np.full(W, 50), settle=np.full(W, settle),
                 q_cmd=np.zeros((W, 7), np.float32), ro=_Ro(pos), init_ro=_Ro(pos))


def _state(phase, pending, fwd_done=None, chunk=10) -> GroupState:
    step = lambda s: ResolvedStep(s, ("demo",), (), "t")  # noqa: E731
    plan = ResolvedPlan(TASK.id, "", "atomic", tuple(map(step, TASK.forward)), tuple(map(step, TASK.reverse)), None)
    fsm = dataclasses.replace(F.init(W), phase=jnp.full(W, phase, jnp.int32),
                              n_forward=jnp.full(W, len(TASK.forward), jnp.int32),
                              n_reverse=jnp.full(W, len(TASK.reverse), jnp.int32))
    static = GroupStatic(task_id=TASK.id, object_names=tuple(o.name for o in TASK.objects),
                         plan_steps=TASK.forward + TASK.reverse)
    return GroupState(c=None, sim=None, fsm=fsm, static=static, plans=[plan] * W, chunk=chunk, pending=pending,
                      fwd_done=fwd_done or {})


def _rec(kind, start_chunk=2, loop=0):
    return Pending(kind=kind, start_chunk=start_chunk, fsm_path=("A", "B") if kind == "forward" else ("C",),
                   spans=(Span(0, "pick_place", "block", "container", 0),), texts=("t",), skills=("pick_place",),
                   loop=loop, task_id=TASK.id)


def _round(s, verdicts=(), blow=(), seen=None):
    b = np.zeros(W, bool)
    b[list(blow)] = True
    ev = routing.RoundEvents(verdict_rows=np.array([w for w, _, _ in verdicts], np.int64),
                             verdicts=tuple(VqaOutcome(w, v, r, "q?", "a.") for w, v, r in verdicts),
                             plan_rows=np.zeros(0, np.int64), plans=(), blow=b, seen=seen or _seen())
    r = routing.route(ev, s)
    return outcomes.round_failures(ev, s, r, world_ids=WORLD_IDS, seed=7)


def test_failed_forwards_get_their_cause():
    """A forward judged failed: timeout where the subtask never settled, vqa_fail where it did,
    vqa_false_negative where the goal held, no_verdict where no verdict came."""
    s = _state(F.B_FORWARD, [_rec("forward") for _ in range(W)])
    rows = _round(s, verdicts=[(0, False, True)], seen=_seen(settle=3))
    assert [(r.cause, r.kind, r.world, r.seed) for r in rows] == [("timeout", "forward", 10, 7)]
    r = rows[0]
    assert (r.step, r.num_steps, r.subtask, r.skill, r.verdict, r.ground_truth) == (10 * H, 8 * H, 0, "pick_place",
                                                                                   False, False)
    assert r.vqa.answer == "a." and r.to_row()["vqa"] == {"question": "q?", "answer": "a.", "verdict": False,
                                                         "received": True}
    assert [x.cause for x in _round(s, verdicts=[(1, False, True)])] == ["vqa_fail"]
    held = _seen(hold=predicates.HOLD_STEPS)
    assert [(x.cause, x.ground_truth) for x in _round(s, verdicts=[(2, False, True)], seen=held)] == [
        ("vqa_false_negative", True)]
    assert [x.cause for x in _round(s, verdicts=[(3, True, False)])] == ["no_verdict"]
    assert _round(s, verdicts=[(0, True, True)], seen=held) == []     # a success fails nothing


def test_lost_reverse_drops_its_forward_and_blow_ups_are_physics():
    """A reverse with no verdict: the reverse (no_verdict) and its parked forward (reverse_lost); a
    blow-up mid-reverse: the reverse (physics, respawned) and its forward (reverse_lost)."""
    fwd = _rec("forward")
    s = _state(F.C_REVERSE, [None, _rec("reverse", 6), _rec("reverse", 6), None],
               fwd_done={1: Parked(fwd, 6), 2: Parked(fwd, 6)})
    rows = _round(s, verdicts=[(1, True, False)])
    assert [(r.world, r.kind, r.cause) for r in rows] == [(11, "reverse", "no_verdict"), (11, "forward", "reverse_lost")]
    rows = _round(s, blow=[2])
    assert [(r.world, r.kind, r.cause, r.respawn) for r in rows] == [(12, "reverse", "physics", True),
                                                                     (12, "forward", "reverse_lost", True)]
    assert rows[0].verdict is None and rows[1].verdict is False   # the forward's own (unjudged) record


def test_in_flight_at_the_end():
    s = _state(F.C_REVERSE, [_rec("forward"), _rec("reverse", 6), None, None], fwd_done={1: Parked(_rec("forward"), 6)})
    rows = outcomes.in_flight(s, world_ids=WORLD_IDS, seed=0)
    assert [(r.world, r.kind, r.cause) for r in rows] == [(10, "forward", "in_flight"), (11, "reverse", "in_flight"),
                                                          (11, "forward", "reverse_lost")]


def test_judged_cause_refuses_a_success():
    with pytest.raises(ValueError):
        outcomes.judged_cause(True, True, True, True)


def _files(manifest=(), failures=(), per_task=None, stats=None, tasks_=()):
    return RunFiles(run="/r", config={}, summary={"tasks": list(tasks_), **({"per_task": per_task} if per_task else {})},
                    manifest=list(manifest), planner_stats=stats or {}, progress=[], failures=list(failures))


def test_long_task_ids_keep_the_columns():
    """A 40-character task id is cut to TASK_WIDTH with an ellipsis; every row's columns line up."""
    long_id = "a_task_whose_identifier_is_forty_chars_x"
    assert len(long_id) == 40
    fail = {"task": long_id, "kind": "forward", "cause": "timeout", "verdict": False, "ground_truth": False}
    man = [{"task": long_id, "kind": "forward", "fsm_path": ["A", "B", "C", "E"], "verdict": True,
            "ground_truth": False}, {"task": "short", "kind": "reverse", "fsm_path": ["C", "D"], "verdict": True,
                                     "ground_truth": True}]
    stats = {"tasks": {long_id: {"forward": [1, 3], "reverse": [0, 1]}, "short": {"forward": [1, 1], "reverse": [1, 1]}}}
    per = {long_id: {"forward_started": 4}, "short": {"forward_started": 1}}
    rows = task_rows(_files(man, [fail, fail], per, stats, (long_id, "short")))
    text = format_table(rows).splitlines()
    assert text[1].startswith(long_id[:TASK_WIDTH - 1] + "… ")
    head = text[0].index("top failure causes")
    assert all(line[head - 2:head] == "  " for line in text)       # the causes column starts at one place
    assert text[1][head:] == "timeout 2" and text[2][head:] == "-"
    r = rows[0]
    assert (r.attempts, r.forward_ok, r.forward_judged, r.stored_E, r.false_successes) == (4, 1, 3, 1, 1)


def _counts(rows, key):
    return collections.Counter(key(r) for r in rows)


@pytest.mark.slow
def test_small_balanced_run_stores_exactly_n_over_every_task_and_every_number_agrees(tmp_path, capsys):
    """3 tasks, one world each, --episodes 5 (quotas 2, 2, 1: one first-come extra per task): exactly 5
    stored, every task present; per-task counts equal across summary, planner statistics, the manifest,
    failures.jsonl and `inspect`; every begun chain ends in exactly one recorded way."""
    ids = ("container_block", "stack_block", "close_box")
    out = str(tmp_path / "run")
    assert cli.main(["generate", "--worlds", "3", "--task", ",".join(ids), "--engine", "cpu", "--episodes", "5",
                     "--duration-s", "0", "--max-control-steps", "8000", "--no-progress", "--no-report",
                     "--writer-processes", "0", "--out", out]) == 0
    data = read_run(out)
    s, man, fails = data.summary, data.manifest, data.failures
    assert s["stop_reason"] == "episodes" and s["episodes_stored"] == len(man) == 5
    per_task_stored = _counts(man, lambda r: r["task"])
    assert set(per_task_stored) == set(ids) and sorted(per_task_stored.values()) == [1, 2, 2]
    assert s["quotas"]["stored"] == dict(per_task_stored) and s["quotas"]["met"]
    causes = _counts(fails, lambda r: r["cause"])
    assert causes["in_flight"] <= s["in_flight_dropped"] <= causes["in_flight"] + causes["reverse_lost"]
    assert s["quota_dropped"] == causes["quota"]
    stats = json.load(open(os.path.join(out, "planner_stats.json")))["tasks"]
    capsys.readouterr()
    assert cli.main(["inspect", out]) == 0
    printed = capsys.readouterr().out.splitlines()
    shown = {r["task"]: r for r in json.loads(printed[-1])["per_task"]}
    for t in ids:
        c = s["per_task"][t]
        fw = [r for r in man if r["task"] == t and r["kind"] == "forward"]
        f = {k: _counts([r for r in fails if r["task"] == t and r["kind"] == k], lambda r: r["cause"])
             for k in ("forward", "reverse")}
        assert c["failures"] == {k: dict(v) for k, v in f.items()}
        assert [c["forward_ok"], c["forward_judged"]] == stats[t]["forward"]
        assert [c["reverse_ok"], c["reverse_judged"]] == stats[t]["reverse"]
        assert c["stored_forward_D"] == sum(r["fsm_path"][-1] == "D" for r in fw)
        assert c["stored_forward_E"] == sum(r["fsm_path"][-1] == "E" for r in fw)
        assert c["stored_reverse"] == sum(r["task"] == t and r["kind"] == "reverse" for r in man)
        # every chain begun ends one way; every chain judged a success is stored or dropped with a cause
        for k in ("forward", "reverse"):
            judged_failed = sum(f[k][x] for x in outcomes.JUDGED_CAUSES)
            assert c[f"{k}_started"] == c[f"{k}_judged"] + f[k]["physics"] + f[k]["in_flight"]
            assert c[f"{k}_judged"] - c[f"{k}_ok"] == judged_failed
        stored_fw = c["stored_forward_D"] + c["stored_forward_E"]
        assert c["forward_ok"] == stored_fw + sum(f["forward"][x] for x in ("reverse_lost", "too_long", "gated", "quota"))
        assert c["reverse_ok"] == c["stored_reverse"] + sum(f["reverse"][x] for x in ("too_long", "gated", "quota"))
        row = shown[t]
        assert (row["attempts"], row["forward_ok"], row["forward_judged"], row["reverse_ok"], row["reverse_judged"]) == (
            c["forward_started"], c["forward_ok"], c["forward_judged"], c["reverse_ok"], c["reverse_judged"])
        assert (row["stored_D"], row["stored_E"], row["stored_reverse"]) == (
            c["stored_forward_D"], c["stored_forward_E"], c["stored_reverse"])
    assert any(line.startswith(ids[0]) for line in printed)
    # the FSM's own failure counts (summary.json `failures`) are the same events
    by = {k: _counts([r for r in fails if r["kind"] == k], lambda r: r["cause"]) for k in ("forward", "reverse")}
    judged_bad = ("timeout", "vqa_fail", "vqa_false_negative")
    assert s["failures"]["forward_failed"] == sum(by["forward"][x] for x in judged_bad)
    assert s["failures"]["reverse_failed"] == sum(by["reverse"][x] for x in judged_bad)
    assert s["failures"]["vlm_no_verdict"] == by["forward"]["no_verdict"] + by["reverse"]["no_verdict"]
    assert s["forward_attempts"] == sum(c["forward_judged"] for c in s["per_task"].values())
