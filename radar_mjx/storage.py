"""Storage of routing's finished recordings: gate, buffer check, gather, and the writer's build.

`EpisodeStore.store` takes a routing.Store (world, recording, end chunk): it refuses a recording
whose verdict the held predicate contradicts (`--gate ground-truth`) or that outgrew the episode
buffer, gathers its chunks from the buffer (device copies start at once on `mjx`) and queues a
build with the run writer; the build (in a writer thread) turns the rows into an Episode whose
metadata is an episodes.EpisodeMeta and whose manifest row is derived from it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from radar_mjx import episode_buffer
from radar_mjx.carry import GroupState
from radar_mjx.datasets.episode import Replay
from radar_mjx.datasets.run_folder import RunWriter
from radar_mjx.envs import engines as engines_lib, predicates, scene as scene_lib
from radar_mjx.episodes import EpisodeMeta, assemble_episode, objects_meta, robot_state, versions
from radar_mjx.records import RunCounters
from radar_mjx.chunk import H
from radar_mjx.task_group import TaskGroup


@dataclasses.dataclass
class EpisodeStore:
    """writer: the run's RunWriter; counters: the run's RunCounters (stored, gated, too_long);
    gate: the --gate setting; seed, vlm, executor: recorded in every episode; log: a print-like."""

    writer: RunWriter
    counters: RunCounters
    gate: str
    seed: int
    vlm: str
    executor: str
    log: object = print

    def store(self, g: TaskGroup, s: GroupState, rec) -> str:
        """Queue routing.Store `rec` (world row, Pending, end chunk) of group g with the writer, unless gated.
        Returns what became of it: "stored", or why not ("gated", "empty", "too_long"; outcomes.CAUSES)."""
        p, wi, end_chunk = rec.pending, rec.world, rec.end_chunk
        if self.gate == "ground-truth" and p.verdict and not p.ground_truth:
            self.counters.gated += 1
            self.writer.discard("gated")
            return "gated"
        n_chunks = end_chunk - p.start_chunk
        if n_chunks <= 0:
            return "empty"
        if not episode_buffer.fits(p.start_chunk, end_chunk, s.capacity):
            if not self.counters.too_long:
                self.log(f"radar-mjx generate: a {p.kind} recording of {n_chunks * H} control steps outgrew the "
                         f"episode buffer ({s.capacity * H} steps) and is not stored; raise --episode-buffer-s")
            self.counters.too_long += 1
            self.writer.discard("too_long")
            return "too_long"
        rows = episode_buffer.take(s.buf, wi, p.start_chunk, end_chunk)   # device copies start now (mjx)
        self.counters.stored += 1
        meta = EpisodeMeta.of(p, task=g.task.id, world=int(g.world_ids[wi]), seed=self.seed, engine=g.engine_name,
                              versions=versions(), objects=objects_meta(g.task), executor=self.executor,
                              vlm=self.vlm, scene=g.scene_text, hold_steps=predicates.HOLD_STEPS,
                              dtype=str(s.c.sd.dtype))
        mocap = tuple(np.asarray(a)[wi] for a in g.engine.mocap(s.seen_sim))   # not the sim in flight
        held = rows.nbytes * (n_chunks + 1) // rows.sd.shape[0]
        self.writer.add(lambda idx: _build(g, rows, n_chunks, mocap, dataclasses.replace(meta, episode_index=idx)),
                        nbytes=held)
        return "stored"


def _build(g: TaskGroup, rows: episode_buffer.Chunks, n_chunks: int, mocap, meta: EpisodeMeta):
    """(Episode, manifest row) of one stored recording; runs in a writer thread."""
    r = episode_buffer.to_host(rows, n_chunks + 1)   # row 0: the chunk before (its state only)
    sd = r.sd[1:].reshape(-1, r.sd.shape[-1])
    grip = r.grip[1:].reshape(-1).astype(np.float64)
    n = len(sd)
    replay = Replay(ctrl=r.ctrl[1:].reshape(-1, r.ctrl.shape[-1]), states=r.state.astype(np.float64),
                    state_every_k=H, state_spec=engines_lib.FULLPHYSICS, substeps=scene_lib.N_SUBSTEPS,
                    mocap_pos=mocap[0], mocap_quat=mocap[1])
    bodies = g.info.tracked_bodies()
    ep = assemble_episode(robot_state(g.info, sd, bodies), meta=meta.to_meta(), bodies=bodies,
                          time_s=np.arange(n) * scene_lib.CTRL_DT_S, grip_cmd=grip,
                          action_ee=r.target[1:].reshape(-1, 4, 4), action_grip=grip, points=r.points[1:],
                          point_ids=r.ids[1:].astype(np.int32),
                          points_step=np.arange(n_chunks, dtype=np.int64) * H, replay=replay, scene_xml=g.xml)
    return ep, meta.manifest_row()
