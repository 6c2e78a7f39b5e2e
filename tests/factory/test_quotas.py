"""The --episodes quotas without a factory (radar_mjx/quotas.py): exact totals, every task represented,
D pairs at the last slot, first-come extras, balance off, and the stages of an extended run."""

import json
import os
import random
import shutil
import types

import numpy as np
import pytest

from factory_common import manifest

from radar_mjx import cli
from radar_mjx import quotas as Q
from radar_mjx.datasets.ledger import FAILURES
from radar_mjx.run_book import RunBook
from radar_mjx.config import resumed_stages
from radar_mjx.errors import UsageError
from radar_mjx.records import Pending


def _run(quotas: Q.Quotas, events, task_of):
    """Feed storage events (tuples of kinds, with their task) through admission and record what is
    stored, as the factory's RunBook.store does; returns [(task, actions)] per event."""
    out = []
    for task, kinds in events:
        acts = Q.admission(kinds, quotas.slots(task))
        for a in acts:
            if a != Q.QUOTA:
                quotas.record(task)
        out.append((task, acts))
    return out


def test_admission_of_pairs_and_singles():
    """A D pair takes two slots; with one left its forward is stored alone and its reverse dropped."""
    pair, single = ("forward", "reverse"), ("forward",)
    assert Q.admission(pair, None) == (Q.STORE, Q.STORE)
    assert Q.admission(pair, 5) == (Q.STORE, Q.STORE)
    assert Q.admission(pair, 1) == (Q.SINGLE, Q.QUOTA)
    assert Q.admission(pair, 0) == (Q.QUOTA, Q.QUOTA)
    assert Q.admission(single, 1) == (Q.STORE,) and Q.admission(single, 0) == (Q.QUOTA,)


def test_as_single_relabels_a_dual_forward_only():
    """The forward of a split pair ends C E; anything but a dual-storage forward is refused."""
    p = Pending(kind="forward", start_chunk=0, fsm_path=("A", "B", "C", "D"))
    assert Q.as_single(p).fsm_path == ("A", "B", "C", "E")
    with pytest.raises(ValueError):
        Q.as_single(Pending(kind="reverse", start_chunk=0, fsm_path=("C", "D")))
    with pytest.raises(ValueError):
        Q.as_single(Q.as_single(p))


def test_seven_over_three_tasks_gives_3_2_2_first_come():
    """N = 7 over 3 tasks: base 2 each, the one extra to the first task that reaches 2 and stores again;
    after that every task at 2 is full and the run is met at exactly 7."""
    q = Q.Quotas(["a", "b", "c"], (7,))
    assert q.share() == (2, 1) and q.slots("a") == 3
    _run(q, [("a", ("forward", "reverse")), ("a", ("forward", "reverse"))], None)
    # a: 2 stored, then its pair met one slot (the extra): forward alone
    assert q.stored == {"a": 3, "b": 0, "c": 0} and q.slots("a") == 0
    assert q.slots("b") == 2 and not q.met
    _run(q, [("b", ("forward",)), ("b", ("forward", "reverse")), ("c", ("forward", "reverse")),
             ("c", ("forward", "reverse"))], None)
    assert q.stored == {"a": 3, "b": 2, "c": 2} and q.met and q.stored_total == 7
    assert q.open_tasks(["a", "b", "c"]) == () and q.short() == {}


@pytest.mark.parametrize("seed", range(20))
def test_any_arrival_order_stores_exactly_n_and_every_task(seed):
    """Random events (mostly D pairs, some E) from tasks arriving at random rates: the total is
    exactly N, every task has N // T or N // T + 1, so every task is there when N >= T."""
    rng = random.Random(seed)
    t = rng.randint(1, 10)
    n = rng.randint(t, 80)
    tasks = [f"t{i}" for i in range(t)]
    rates = [rng.random() + 0.05 for _ in tasks]
    q = Q.Quotas(tasks, (n,))
    while not q.met:
        task = rng.choices(tasks, rates)[0]
        _run(q, [(task, ("forward",) if rng.random() < 0.2 else ("forward", "reverse"))], None)
    assert q.stored_total == n
    assert all(n // t <= s <= n // t + 1 for s in q.stored.values()), q.stored


def test_balance_off_is_one_first_come_pool():
    """--balance off: whatever the task, the first N are kept; a pair at the last slot is split."""
    q = Q.Quotas(["a", "b"], (5,), balance=False)
    acts = _run(q, [("a", ("forward", "reverse"))] * 2 + [("a", ("forward", "reverse")), ("b", ("forward",))], None)
    assert [a for _, a in acts] == [(Q.STORE, Q.STORE), (Q.STORE, Q.STORE), (Q.SINGLE, Q.QUOTA), (Q.QUOTA,)]
    assert q.stored == {"a": 5, "b": 0} and q.met and q.short() == {}


def test_no_limit_admits_everything_and_is_never_met():
    q = Q.Quotas(["a"], (0,))
    _run(q, [("a", ("forward", "reverse"))] * 10, None)
    assert q.slots("a") is None and not q.met and q.stored["a"] == 20


def test_stages_replay_the_first_total_then_extend():
    """Stages (4, 10): the same decisions as a run of 4 until 4 are stored, then 10's quotas."""
    events = [("a", ("forward", "reverse")), ("a", ("forward", "reverse")), ("a", ("forward", "reverse")),
              ("b", ("forward", "reverse")), ("b", ("forward", "reverse")), ("b", ("forward", "reverse")),
              ("a", ("forward", "reverse")), ("b", ("forward",)), ("a", ("forward",))]
    first = Q.Quotas(["a", "b"], (4,))
    staged = Q.Quotas(["a", "b"], (4, 10))
    one, both = [], []
    for ev in events:
        if not first.met:
            one += _run(first, [ev], None)
        both += _run(staged, [ev], None)
    assert both[:len(one)] == one and first.stored == {"a": 2, "b": 2}
    assert staged.stage == 1 and staged.stored == {"a": 5, "b": 5} and staged.met


def test_bad_stages_and_tasks_are_refused():
    for stages in ((5, 3), (0, 5), (-1,)):
        with pytest.raises(ValueError):
            Q.Quotas(["a"], stages)
    with pytest.raises(ValueError):
        Q.Quotas([], (3,))
    with pytest.raises(KeyError):
        Q.Quotas(["a"], (3,)).slots("b")


def test_a_run_that_falls_short_names_its_tasks():
    q = Q.Quotas(["a", "b", "c"], (9,))
    _run(q, [("a", ("forward", "reverse"))] * 2 + [("b", ("forward",))], None)
    assert q.short() == {"b": 2, "c": 3} and not q.met
    assert q.summary()["short"] == {"b": 2, "c": 3}


def test_resume_stages_extend_and_refuse_to_shrink():
    """--resume --episodes M after a run of N: stages (N, M); the same N: unchanged; fewer, or a total
    after a run without one: exit 2 (UsageError) naming the flag."""
    assert resumed_stages({"episodes": 64}, 64) == (64,)
    assert resumed_stages({"episodes": 64}, 128) == (64, 128)
    assert resumed_stages({"episodes": 128, "episode_stages": [64, 128]}, 200) == (64, 128, 200)
    assert resumed_stages({"episodes": 64}, 0) == (64, 0)
    with pytest.raises(UsageError, match="--episodes 10 is fewer"):
        resumed_stages({"episodes": 64}, 10)
    with pytest.raises(UsageError, match="no episode limit"):
        resumed_stages({"episodes": 0}, 10)


class _Group:
    """The parts of a TaskGroup RunBook reads: its task registry, world count and ids."""

    def __init__(self, ids, w=4):
        self.registry = dict.fromkeys(ids)
        self.w = w
        self.world_ids = np.arange(w)


class _Plan:
    def __init__(self, task_id):
        self.task_id = task_id


def test_full_tasks_hold_their_worlds_and_leave_the_open_tasks_to_plan(tmp_path):
    """A group of one full task holds every world; a scene's proposals group holds only the worlds
    in B / C whose plan's task is full, and its worlds in A are offered the open tasks only."""
    one, props = _Group(["x"]), _Group(["a", "b"])
    book = RunBook(str(tmp_path), [one, props], (3,), balance=True, seed=0)
    s = types.SimpleNamespace(plans=[_Plan("a"), _Plan("b"), None, _Plan("a")])
    phase = np.array([1, 2, 0, 0])
    assert book.held(one, s, phase) is None and book.held(props, s, phase) is None
    assert book.open_tasks(props) == ("a", "b")
    book.quotas.record("a")          # 3 over x, a, b: one each
    assert book.held(props, s, phase).tolist() == [True, False, False, False]
    assert book.open_tasks(props) == ("b",)
    book.quotas.record("x")
    assert book.held(one, s, phase).all()
    book.finish([], [])
    assert os.path.exists(tmp_path / FAILURES)


@pytest.mark.slow
def test_resume_with_more_episodes_re_derives_the_first_stage_then_extends(run_a, tmp_path):
    """--resume RUN --episodes 4 on a finished run of 2: the re-derived run meets 2's quota exactly as
    the run did (its episodes verified by sha256, none mismatched), then stores 2 more."""
    out = str(tmp_path / "ext")
    shutil.copytree(run_a, out)
    assert cli.main(["generate", "--resume", out, "--episodes", "4", "--no-progress", "--no-report"]) == 0
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    assert s["resumed"]["verified"] == len(manifest(run_a)) == 2 and s["resumed"]["mismatched"] == 0
    assert s["quotas"]["stages"] == [2, 4] and s["episodes_stored"] == 4
    rows = manifest(out)
    assert rows[:2] == manifest(run_a) and len(rows) == 4
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["episode_stages"] == [2, 4]
