"""The closed-loop data factory: the lockstep loop over task groups, planner rounds, storage.

One loop iteration (a *tick*) steps every task group by one executor chunk (task_group.py),
then runs one host round over all groups:

    device (jit, all worlds of a group)            host
    -----------------------------------            ----
    TaskGroup.tick (chunk.chunk_step, run by       worlds done -> ONE VQA round (all groups)
    the group's Stepper): observe, begin/act,      worlds in A -> ONE plan round (all groups)
    H x (IK, physics, hold/settle), the chunk's    routing.route(events, state) -> RouteResult
    records -> the group's episode buffer          (pure; fsm.route_step jitted: the transition
    [W, C, ...]                                    and the compaction of the event worlds)
                                                   Factory._apply: storage.EpisodeStore (a stored
                                                   world's rows gathered -> datasets.RunWriter),
                                                   planner statistics, counters, respawns,
                                                   starts.start_subtasks (new subtasks' rows)

The host round reads only what a tick returned (its carry holds the read-outs and the finite
flags) and the FSM, which lives on the host's CPU device; its writes (carry scatters, respawns,
episode gathers) are device work queued behind the tick. So with `--overlap on` the loop can
dispatch tick k + 1 before the host round of tick k and the device steps while the host routes; the
worlds an event names are idle in the tick in flight and begin their next subtask one tick later
(GroupState.seen / lag).

Worlds that wait for the VLM hold their pose (masked), the others keep stepping. The FSM's rules
(storage, failure streaks, respawns, path letters) are fsm.py's; the per-world state is
carry.Carry (device) and carry.GroupState (host, its records in records.py); episodes are
assembled by episodes.py and written by datasets/run_folder.py (run folder layout there;
config: config.py).
"""

from __future__ import annotations

import os
import signal
import time

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx import episode_buffer
from radar_mjx import fsm as fsm_lib
from radar_mjx import routing, sharding
from radar_mjx.carry import GroupState, GroupStatic
from radar_mjx.config import FactoryConfig
from radar_mjx.datasets import ledger as ledger_lib
from radar_mjx.datasets.files import write_json_atomic
from radar_mjx.datasets.library import Library
from radar_mjx.datasets.run_folder import RunWriter
from radar_mjx.envs import engines as engines_lib
from radar_mjx.envs import scene as scene_lib, tasks as tasks_lib
from radar_mjx.planner.rounds import Planner, PlannerConfig
from radar_mjx.planner.stats import SuccessStats
from radar_mjx.planner.worlds import vqa_checks, world_states
from radar_mjx.policy import executor as gnn_exec
from radar_mjx.progress import ProgressLog
from radar_mjx.records import RunCounters
from radar_mjx.run_book import RunBook
from radar_mjx.starts import start_subtasks
from radar_mjx.storage import EpisodeStore
from radar_mjx.chunk import H, HOME_STEPS
from radar_mjx.task_group import SUBTASK_SLACK_S, TaskGroup


class Factory:
    """Runs the RADAR loop on all groups until a stop condition (see module docstring)."""

    def __init__(self, cfg: FactoryConfig, run_dir: str, log=print, recovery: ledger_lib.Recovery | None = None):
        """recovery: the result of `ledger.recover(run_dir)` when resuming (the run is re-derived from its seed)."""
        self.cfg = cfg
        self.run_dir = run_dir
        self.log = log
        self.engine = engines_lib.default_engine_name() if cfg.engine == "auto" else cfg.engine
        self.library = Library.load(cfg.library or None)
        if not len(self.library):
            raise RuntimeError(f"the affordance library at {self.library.root} is empty")
        ids = cfg.task_ids()
        n_dev = cfg.device_count()
        self.mesh = sharding.world_mesh(n_dev) if n_dev > 1 else None
        self.executor_choice = cfg.executor_choice(self.engine)
        self.executor_name = self.executor_choice.executor
        self.policy = gnn_exec.GNNPolicy.from_weights(cfg.gnn_weights_path()) if self.executor_name == "gnn" else None
        if cfg.scene:   # a scene file: its fixed tasks (a group each), or one open-proposal group
            scene = cfg.load_scene()
            specs = (scene.base,) if scene.propose_steps else scene.tasks
            self.groups = [TaskGroup(t, s, self.engine, cfg.seed, self.mesh, self.policy, proposals=scene.proposals,
                                     scene_text=scene.text) for t, s in zip(specs, cfg.world_split())]
        else:
            self.groups = [TaskGroup(tasks_lib.get_task(t), s, self.engine, cfg.seed, self.mesh, self.policy)
                           for t, s in zip(ids, cfg.world_split())]
        # Episode buffer: the last C ticks of every world stay where the tick wrote them (episode_buffer.py).
        if cfg.episode_buffer_s:
            self.buffer_chunks = max(2, int(np.ceil(cfg.episode_buffer_s / (H * scene_lib.CTRL_DT_S))))
        else:
            chains = [(t.forward, t.reverse) for g in self.groups for t in g.registry.values()]
            self.buffer_chunks = episode_buffer.capacity_chunks(chains, self.library, H, scene_lib.CTRL_DT_S,
                                                                SUBTASK_SLACK_S, HOME_STEPS)
        self.overlap = cfg.overlap == "on"
        kw = {}
        if cfg.vlm == "scene-oracle":
            kw = dict(seed=cfg.seed, false_positive=cfg.vqa_false_positive, false_negative=cfg.vqa_false_negative)
        else:
            kw = {k: v for k, v in (("base_url", cfg.vlm_url), ("model", cfg.vlm_model)) if v}
        if cfg.vlm == "openai":
            kw["timeout_s"] = cfg.vlm_timeout_s
        stats_path = os.path.join(run_dir, "planner_stats.json")
        # A resumed run is re-derived from the start, so its statistics start empty as they did then.
        stats = SuccessStats.load(stats_path) if os.path.exists(stats_path) and recovery is None else None
        self.planner = Planner(cfg.vlm, library=self.library, stats=stats, config=PlannerConfig(seed=cfg.seed), **kw)
        self.recovery = recovery
        st = recovery.state if recovery is not None else None
        self.writer = RunWriter.open(run_dir, committed=st.committed if st else None,
                                     dropped=st.dropped if st else None, processes=cfg.writer_process_count,
                                     encoding=cfg.mcap_encoding)
        self.writer.ledger.session(pid=os.getpid(), resumed=recovery is not None, seed=cfg.seed,
                                   recovery=recovery.report() if recovery else None)
        self.stop = False
        self.stop_reason = ""   # why the loop ended: episodes | duration | max_control_steps | interrupted | vlm_unreachable
        # setup: spawn, warm-up steps and their compile; drain: writing what is queued after the loop stops.
        self.timing = {"setup": 0.0, "compile_first_tick": 0.0, "physics_and_control": 0.0, "planner": 0.0,
                       "host_routing": 0.0, "drain": 0.0}
        self.counts = RunCounters()
        self.storage = EpisodeStore(self.writer, self.counts, gate=cfg.gate, seed=cfg.seed, vlm=cfg.vlm,
                                    executor=self.executor_name, log=log)
        self.control_steps = 0
        self.confusion: dict[str, dict[str, dict[str, int]]] = {}   # task -> forward/reverse -> tp/fp/fn/tn
        # --episodes quotas and per-task outcomes (failures.jsonl): run_book.py
        self.book = RunBook(run_dir, self.groups, cfg.quota_stages(), balance=cfg.balance == "on", seed=cfg.seed)

    # run ---------------------------------------------------------------------------------------
    def run(self) -> dict:
        cfg = self.cfg
        t_start = time.perf_counter()
        key = jax.random.PRNGKey(cfg.seed)
        state = [self._start(g) for g in self.groups]
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.episodes or None, unit="ep", dynamic_ncols=True, desc="generate", disable=None,
                       mininterval=1.0)
        prev_int = signal.getsignal(signal.SIGINT)

        def on_sigint(signum, frame):  # finish the files being written, keep the manifest consistent
            self.stop = True
            self.stop_reason = self.stop_reason or "interrupted"
        signal.signal(signal.SIGINT, on_sigint)
        first = True
        timeline = ProgressLog(self.run_dir, t_start)   # <run>/progress.jsonl (progress.py)
        self.timing["setup"] = time.perf_counter() - t_start
        try:
            while not self.stop:
                timeline.tick(self.control_steps, self.counts, state)   # the first row: before the compile
                t0 = time.perf_counter()
                key = self._tick(state, key)
                self.control_steps += H
                dt = time.perf_counter() - t0
                if first:
                    self.timing["compile_first_tick"] = dt
                    first = False
                else:
                    self.timing["physics_and_control"] += dt
                self._host_round(state)
                if bar is not None:
                    self._progress(bar, state, t_start)
                if self.stop_reason:
                    break
                if self.book.quotas.met:
                    self.stop_reason = "episodes"
                elif cfg.duration_s and time.perf_counter() - t_start >= cfg.duration_s:
                    self.stop_reason = "duration"
                elif cfg.max_control_steps and self.control_steps >= cfg.max_control_steps:
                    self.stop_reason = "max_control_steps"
                if self.stop_reason:
                    break
        finally:
            signal.signal(signal.SIGINT, prev_int)
            t_drain = time.perf_counter()
            self.writer.finalize()
            self.timing["drain"] = time.perf_counter() - t_drain
            self.book.finish(self.groups, state)
            timeline.tick(self.control_steps, self.counts, state, final=True)
            self.planner.save_stats(os.path.join(self.run_dir, "planner_stats.json"))
            self.planner.close()
            for g in self.groups:
                g.close()
            if bar is not None:
                bar.close()
        wall = time.perf_counter() - t_start
        summary = self._summary(state, wall, interrupted=self.stop_reason == "interrupted")
        write_json_atomic(os.path.join(self.run_dir, "summary.json"), summary)
        return summary

    def _start(self, g: TaskGroup) -> GroupState:
        """Group g's worlds spawned and settled, its episode buffer, FSM and host book."""
        sim, c = g.start()
        # The FSM lives on the host's CPU device: only routing reads and writes it, every round, and
        # on an accelerator each read would wait for the tick in the device's queue.
        fsm = jax.device_put(fsm_lib.init(g.w), jax.devices("cpu")[0])
        static = GroupStatic(task_id=g.task.id, object_names=tuple(o.name for o in g.task.objects),
                             plan_steps=tuple(g.plan_steps), mask_objects=g.mask_objects)
        return GroupState(c=c, sim=sim, fsm=fsm, static=static,
                          buf=g.new_buffer(c, sim, self.buffer_chunks + self.overlap),
                          lag=int(self.overlap), seen=c, seen_sim=sim)

    def _tick(self, state: list[GroupState], key):
        """Dispatch every group's tick (async on mjx) before the host round reads any of them; wait
        for the ticks that round reads. Returns the next key."""
        for g, s in zip(self.groups, state):
            key, k = jax.random.split(key)
            before = (s.c, s.sim)
            s.c, s.sim, s.buf = g.tick(s.c, s.sim, s.buf, s.chunk, k)
            s.chunk += 1
            # With overlap the host round reads the tick before this one (done, or next in the
            # device's queue) while this one runs; routing writes into this one's carry.
            s.seen, s.seen_sim = before if self.overlap else (s.c, s.sim)
        jax.block_until_ready([s.seen.ended for s in state])
        return key

    def _progress(self, bar, state: list[GroupState], t_start: float) -> None:
        stored = self.counts.stored
        bar.n = min(stored, bar.total) if bar.total else stored
        ph = np.concatenate([np.asarray(s.fsm.phase) for s in state])
        fo = sum(sum(s.fwd_ok) for s in state), sum(len(s.fwd_ok) for s in state)
        ro_ = sum(sum(s.rev_ok) for s in state), sum(len(s.rev_ok) for s in state)
        el = time.perf_counter() - t_start
        bar.set_postfix_str(
            f"D={self.counts.D} E={self.counts.E} A/B/C={int((ph == 0).sum())}/{int((ph == 1).sum())}/"
            f"{int((ph == 2).sum())} fwd={fo[0]}/{fo[1]} rev={ro_[0]}/{ro_[1]} "
            f"steps/s={self.control_steps * self.cfg.worlds * scene_lib.N_SUBSTEPS / el:,.0f}")
        bar.refresh()

    # host round --------------------------------------------------------------------------------
    def _host_round(self, state: list[GroupState]) -> None:
        t0 = time.perf_counter()
        checks, plan_states, owners_v, owners_p, blows = [], [], [], [], []
        for gi, (g, s) in enumerate(zip(self.groups, state)):
            c = s.seen
            ended = np.asarray(c.ended)
            phase = np.asarray(s.fsm.phase)
            ro = c.ro
            blow = g.blown_up(c)
            blows.append(blow)
            held = self.book.held(g, s, phase)   # worlds of tasks whose quota is full
            wait = blow if held is None else blow | held
            need_v = np.nonzero(ended & (phase > 0) & ~wait)[0]
            if len(need_v):
                steps = [g.plan_steps[int(x)] for x in np.asarray(c.goal)[need_v]]
                texts = [tasks_lib.subtask_text(g.task, st) for st in steps]
                img = init_img = None
                if self.planner.needs_images:
                    img = g.render(s.seen_sim, need_v).rgb
                    init_img = np.stack([s.init_image.get(int(wi), np.zeros_like(img[0])) for wi in need_v])
                checks += vqa_checks(g.info, ro, c.init_ro, g.world_ids[need_v].tolist(), texts,
                                     [(st,) for st in steps], rows=need_v.tolist(), images=img, init_images=init_img)
                owners_v += [(gi, int(w)) for w in need_v]
            need_p = np.nonzero((phase == fsm_lib.A_PLAN) & ~wait)[0]
            if len(need_p):
                fr = g.render(s.seen_sim, need_p) if self.planner.needs_images else None
                plan_states += world_states(g.info, ro, g.world_ids[need_p].tolist(), rows=need_p.tolist(),
                                            tasks=self.book.open_tasks(g), images=None if fr is None else fr.rgb,
                                            marks=None if fr is None else fr.marks, registry=g.registry,
                                            open_tasks=g.open_tasks)
                owners_p += [(gi, int(w)) for w in need_p]
        t1 = time.perf_counter()
        vqa = self.planner.vqa_round(checks).outcomes if checks else ()
        plans = self.planner.plan_round(plan_states).outcomes if plan_states else ()
        t_plan = time.perf_counter() - t1
        self.counts.vqa_checks += len(checks)
        self.counts.plan_requests += len(plan_states)
        self._check_vlm_alive()
        for gi, (g, s) in enumerate(zip(self.groups, state)):
            mine_v = [(w, v) for (gj, w), v in zip(owners_v, vqa) if gj == gi]
            mine_p = [(w, p) for (gj, w), p in zip(owners_p, plans) if gj == gi]
            self._route(g, s, routing.RoundEvents(
                verdict_rows=np.array([w for w, _ in mine_v], np.int64), verdicts=tuple(v for _, v in mine_v),
                plan_rows=np.array([w for w, _ in mine_p], np.int64), plans=tuple(p for _, p in mine_p),
                blow=blows[gi], seen=s.seen))
        # planner: the VLM rounds alone; host_routing: gathering their inputs, the FSM transition,
        # storage and configuring the executors of new subtasks.
        self.timing["planner"] += t_plan
        self.timing["host_routing"] += time.perf_counter() - t0 - t_plan

    def _check_vlm_alive(self) -> None:
        """Stop the run (cleanly: queued episodes are written, the manifest stays consistent) once the
        VLM server has answered nothing for `vlm_max_failed_rounds` request rounds in a row."""
        log = self.planner.log
        if self.cfg.vlm != "openai" or log.unreachable_streak < self.cfg.vlm_max_failed_rounds or self.stop:
            return
        self.stop, self.stop_reason = True, "vlm_unreachable"
        self.log(f"radar-mjx generate: the VLM server at {self.cfg.openai_config().base_url} answered none of the "
                 f"last {log.unreachable_streak} request rounds ({log.last_transport_error}, after retries); "
                 f"stopping with {self.counts.stored} episodes stored")

    def _route(self, g: TaskGroup, s: GroupState, events: routing.RoundEvents) -> None:
        """Route group g's share of the round (routing.route) and apply the result (a seam tests wrap)."""
        if not events.empty:
            r = routing.route(events, s)
            failures = self.book.routed(g, s, events, r)
            self._apply(g, s, r)
            self.book.applied(g, s, r, failures)

    def _apply(self, g: TaskGroup, s: GroupState, r: routing.RouteResult) -> None:
        """Carry out one group's RouteResult: the book and counters, the planner's statistics, the
        writes and discards, respawns, and the carry of the worlds that begin a subtask."""
        s.apply(r)
        self.counts.add(r.counters)
        for phase, cells in r.confusion.items():
            mine = self.confusion.setdefault(g.task.id, {}).setdefault(phase, dict.fromkeys(routing.CELLS, 0))
            for k, n in cells.items():
                mine[k] += n
        for o in r.outcomes:
            (s.fwd_ok if o.kind == "forward" else s.rev_ok).append(o.success)
            (self.planner.record_forward if o.kind == "forward" else self.planner.record_reverse)(o.task_id, o.success)
        self.book.store(g, s, r.stores, self.storage, self.writer)   # admitted against the quotas
        for d in r.discards:
            self.writer.discard(d.reason)
        if r.respawn is not None:
            mask = np.zeros(g.w, bool)
            mask[r.respawn.rows] = True
            s.sim, s.c = g.respawn(s.sim, s.c, mask)
        c = s.c
        if len(r.consumed):
            done = np.zeros(g.w, bool)
            done[r.consumed] = True
            c = c.replace(ended=c.ended & ~jnp.asarray(done))  # consumed verdicts
        if r.begins:
            c = start_subtasks(g, s, c, r.begins, self.library)
        s.c = g.place(c)
        new_forward = [b.world for b in r.begins if b.new_forward]
        for wi in new_forward:   # where each world's forward plan started (anchors)
            s.fwd_start_chunk[wi] = s.chunk
        if new_forward and self.planner.needs_images:   # VQA compares the final image with this one
            for wi, im in zip(new_forward, g.render(s.sim, np.array(new_forward)).rgb):
                s.init_image[int(wi)] = im

    def _physics_only_s(self) -> float | None:
        """Seconds the ticks spent stepping the physics (part of physics_and_control; first tick
        included) where it steps on the host between the jitted control calls (steppers.HostStepper);
        None where it is fused with control."""
        times = [g.physics_s for g in self.groups]
        return None if any(t is None for t in times) else round(sum(times), 2)

    def _summary(self, state: list[GroupState], wall: float, interrupted: bool) -> dict:
        fsms = [s.fsm for s in state]
        failures = np.concatenate([np.asarray(f.failures) for f in fsms]).sum(0)
        fo = sum(sum(s.fwd_ok) for s in state), sum(len(s.fwd_ok) for s in state)
        ro = sum(sum(s.rev_ok) for s in state), sum(len(s.rev_ok) for s in state)
        steps = self.control_steps * self.cfg.worlds
        return {
            "run": self.run_dir, "worlds": self.cfg.worlds, "tasks": [g.task.id for g in self.groups],
            "library": self.library.root,
            "engine": self.engine, "vlm": self.cfg.vlm, "executor": self.executor_name,
            "executor_reason": self.executor_choice.reason, "seed": self.cfg.seed,
            "devices": [str(d) for d in (self.mesh.devices.flat if self.mesh is not None else jax.local_devices()[:1])],
            "episodes_stored": self.counts.stored, "dual_storage_D": self.counts.D,
            "single_storage_E": self.counts.E, "discarded_forward": self.counts.discarded_forward,
            "gated": self.counts.gated, "too_long": self.counts.too_long, "respawns": self.counts.respawns,
            "overlap": self.overlap,
            "episode_buffer": {"chunks": self.buffer_chunks, "control_steps": self.buffer_chunks * H,
                               "bytes_per_world": sum(s.buf.nbytes // len(s.pending) for s in state) // len(state)},
            "respawn_causes": dict(self.counts.respawn_causes),
            "forward_success": round(fo[0] / fo[1], 4) if fo[1] else None, "forward_attempts": fo[1],
            "reverse_success": round(ro[0] / ro[1], 4) if ro[1] else None, "reverse_attempts": ro[1],
            "failures": {c: int(n) for c, n in zip(fsm_lib.CAUSES, failures)},
            "control_steps_per_world": self.control_steps, "physics_steps": steps * scene_lib.N_SUBSTEPS,
            "wall_s": round(wall, 2), "physics_steps_per_s": round(steps * scene_lib.N_SUBSTEPS / wall, 1),
            "episodes_per_s": round(self.counts.stored / wall, 4),
            "transitions_per_s": round(steps / wall, 1),
            "time_by_phase_s": {k: round(v, 2) for k, v in self.timing.items()} | {"writing": round(self.writer.write_s, 2),
                                                                               "encoding": round(self.writer.encode_s, 2),
                                                                               "writer_wait": round(self.writer.wait_s, 2)},
            "physics_only_s": self._physics_only_s(),
            "planner": self.planner.summary() if hasattr(self.planner, "summary") else {},
            "vqa_checks": self.counts.vqa_checks, "plan_requests": self.counts.plan_requests,
            "verdict_confusion": self.confusion,
            "bytes_written": self.writer.bytes, "interrupted": interrupted,
            "stop_reason": self.stop_reason or ("stopped" if self.stop else ""),
            "resumed": None if self.recovery is None else {**self.writer.resume_counts,
                                                           "recovery": self.recovery.report()},
        } | self.book.summary()
