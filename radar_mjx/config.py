"""The run configuration (`FactoryConfig`: the flags of `radar-mjx generate`) and run-folder setup.

`prepare_run_dir` resolves the run folder and writes `config.json` (atomically); `resume_config`
rebuilds the config of `--resume RUN` from that file. The folder's contents are datasets/run_folder.py's.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from typing import Annotated, Literal

import jax
import numpy as np
import tyro

from radar_mjx import __version__, sharding
from radar_mjx.datasets.files import write_json_atomic
from radar_mjx.envs import tasks as tasks_lib
from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class FactoryConfig:
    """`radar-mjx generate` options (flags are generated from these fields)."""

    worlds: int = 64
    """Worlds stepped in lockstep (split evenly over the tasks)."""
    task: str = "all"
    """Task id, a comma-separated list, or `all` (a scene group per task)."""
    scene: str = ""
    """A scene file (TOML, see README "Make a scene"): run its fixed tasks (a group each) or, in propose
    mode, the tasks composed from its objects (one group). Excludes --task."""
    library: str = ""
    """Affordance library folder (default: the shipped one), e.g. one grown by `radar-mjx library
    record --scene` with demos of a scene's own articulations."""
    episodes: int = 64
    """Stop after exactly this many stored episodes (0: no limit), spread over the run's tasks (--balance)."""
    balance: Literal["on", "off"] = "on"
    """How --episodes N is shared: `on`, every task of the run gets N // tasks episodes and the rest go
    one each to the tasks that get there first (a full task stores no more; radar_mjx/quotas.py); `off`,
    the first N stored, whatever their task (the order of earlier versions)."""
    episode_stages: Annotated[tuple[int, ...], tyro.conf.Suppress] = ()
    """(Not a flag.) The --episodes totals of a run extended by --resume, in order (resume_config
    writes them; quotas.py): the re-derived run meets each stage's quotas before the next one's."""
    duration_s: Annotated[float, tyro.conf.arg(aliases=("--duration",))] = 420.0
    """Stop after this many seconds of wall time, compile included (0: no limit)."""
    max_control_steps: int = 0
    """Stop after this many control steps per world (0: no limit): a bound by work, the same on any
    machine (tests and reproducible runs use it; --duration-s depends on the machine's speed)."""
    engine: Literal["auto", "cpu", "mjx"] = "auto"
    """Physics engine: `auto` = mjx on a GPU/TPU, else cpu."""
    vlm: Literal["scene-oracle", "openai"] = "scene-oracle"
    """VLM backend: the embedded scene-oracle, or an OpenAI-compatible server."""
    vlm_url: str = ""
    """Base URL of the OpenAI-compatible server (or RADAR_VLM_URL)."""
    vlm_model: str = ""
    """Model name on that server (or RADAR_VLM_MODEL)."""
    vlm_timeout_s: float = 30.0
    """openai only: seconds per HTTP attempt (the client retries twice, then the world re-plans or idles)."""
    vlm_max_failed_rounds: int = 6
    """openai only: end the run cleanly, keeping what it stored, after this many request rounds in a row
    in which the server answered nothing (down or silent, after the client's retries)."""
    vqa_false_positive: float = 0.0
    """scene-oracle only: rate of wrong 'success' verdicts (label-noise studies)."""
    vqa_false_negative: float = 0.0
    """scene-oracle only: rate of wrong 'failure' verdicts."""
    gate: Literal["none", "ground-truth"] = "none"
    """`ground-truth`: refuse to store an episode whose held predicate contradicts the verdict."""
    executor: Literal["auto", "retarget", "gnn"] = "auto"
    """Cerebellum: `retarget` (demo retargeting) or `gnn` (graph-diffusion policy); `auto` = the policy
    where its evaluation record shows it at least as good as retargeting on every task of the run and
    fast enough on the engine, else retargeting (the rule: radar_mjx/executor_choice.py)."""
    gnn_weights: str = ""
    """Weights npz for --executor gnn / auto (default: the shipped policy/assets/ip_s.npz); auto reads
    its evaluation record `<weights>.eval.json`."""
    devices: str = "1"
    """`all` or N: shard the world axis over that many local accelerators (jax.sharding, one mesh
    axis "worlds"); each task's worlds must split evenly over them. The same code runs on one device."""
    seed: int = 0
    out: str = ""
    """Run folder (default: runs/<date>-<time>)."""
    resume: str = ""
    """Continue the run folder RESUME (killed or finished): recover it from its ledger, re-run it from its
    seed and config.json (committed episodes are re-derived and checked by sha256, not rewritten), go on
    to the bound. Give only bounds (--episodes, --duration-s, --max-control-steps) or display flags with it."""
    overwrite: bool = False
    """Delete an existing run folder first."""
    progress: bool = True
    """Show a progress bar on stderr."""
    rerun: str = ""
    """Also write a rerun recording (.rrd) of the stored episodes of `rerun_worlds`."""
    rerun_worlds: str = "0,1"
    """Comma-separated world indices for --rerun."""
    report: bool = True
    """Write RUN/report.html (the plots of `radar-mjx report`) when the run ends (`--no-report` skips it;
    matplotlib is a default dependency, and a report that cannot be drawn only warns)."""
    writer_processes: int = -1
    """Processes that encode MCAP episodes (-1: auto = min(8, max(1, CPUs - 2)), 0 on a one-CPU
    machine; 0 = encode in the writer thread). Files are identical either way. The processes run at a
    lower CPU priority than the loop (`datasets.encoder.ENCODER_NICE`)."""
    mcap_encoding: Literal["protobuf", "json"] = "protobuf"
    """Message encoding of the episode MCAP files, both with Foxglove's schemas: `protobuf` (binary,
    measured faster to encode and smaller: benchmarks/RESULTS.md) or `json`. The reader reads both."""
    episode_buffer_s: float = 0.0
    """Seconds of control each world's episode buffer keeps (radar_mjx/episode_buffer.py; on `mjx` it
    lives on the device). 0: sized for the longest forward + reverse the run's tasks can take, every
    subtask at its timeout. A recording longer than the buffer is not stored (summary: too_long)."""
    overlap: Literal["on", "off"] = "off"
    """Route one tick behind the device: the next tick is dispatched before the host routes the last
    one, so the accelerator steps while the host plans, judges and stores (what the host reads comes
    with the tick before; routing's writes queue behind the tick in flight). A world with an event
    then waits one more tick (0.16 s, holding its pose) before its next subtask. Off by default until
    measured on a GPU (benchmarks/factory.py --overlap on,off); on `cpu`, whose physics runs on the
    host, it only shifts events."""

    def validate(self) -> None:
        if self.worlds <= 0:
            raise UsageError(f"--worlds must be a positive integer, got {self.worlds}")
        if self.episode_buffer_s < 0:
            raise UsageError(f"--episode-buffer-s must be >= 0 (0: sized from the tasks), got {self.episode_buffer_s}")
        if self.episodes < 0 or self.duration_s < 0 or self.max_control_steps < 0:
            raise UsageError("--episodes, --duration-s and --max-control-steps must be >= 0")
        if self.episodes == 0 and self.duration_s == 0 and self.max_control_steps == 0:
            raise UsageError("give a bound: --episodes N, --duration-s SECONDS or --max-control-steps N "
                             "(all 0 would run forever)")
        if self.library and not os.path.isfile(os.path.join(self.library, "index.json")):
            raise UsageError(f"--library {self.library}: no affordance library there (no index.json; make one with "
                             "`radar-mjx library record --root DIR`)")
        if self.scene and self.task != "all":
            raise UsageError("--scene and --task exclude each other (a scene file names its own tasks)")
        for t in self.task_ids() if not self.scene else ():
            if t not in tasks_lib.TASKS:
                raise UsageError(f"--task: unknown task {t!r}; known tasks: {', '.join(tasks_lib.TASK_IDS)}, all")
        if len(self.task_ids()) > self.worlds:
            raise UsageError(f"--worlds {self.worlds} is fewer than the {len(self.task_ids())} tasks requested")
        try:
            n_dev = self.device_count()
        except ValueError as e:
            raise UsageError(str(e)) from None
        if self.worlds % n_dev or self.worlds // n_dev < len(self.task_ids()):
            raise UsageError(f"--worlds {self.worlds} with --devices {self.devices} ({n_dev} devices): the worlds "
                             f"must be a multiple of {n_dev} with at least {n_dev} per task "
                             f"({len(self.task_ids())} tasks), e.g. --worlds {n_dev * len(self.task_ids())}")
        if self.rerun and not self.rerun.endswith(".rrd"):
            raise UsageError(f"--rerun must name an .rrd file, got {self.rerun!r}")
        if self.resume and self.overwrite:
            raise UsageError("--resume and --overwrite exclude each other")
        if self.vlm_timeout_s <= 0:
            raise UsageError(f"--vlm-timeout-s must be > 0, got {self.vlm_timeout_s}")
        if self.vlm_max_failed_rounds < 1:
            raise UsageError(f"--vlm-max-failed-rounds must be >= 1, got {self.vlm_max_failed_rounds}")
        if self.vlm == "openai":
            try:
                self.openai_config()
            except ValueError as e:
                raise UsageError(str(e)) from None
        for name in ("vqa_false_positive", "vqa_false_negative"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise UsageError(f"--{name.replace('_', '-')} must be in [0, 1], got {v}")
        if self.vlm != "scene-oracle" and (self.vqa_false_positive or self.vqa_false_negative):
            raise UsageError("--vqa-false-positive/--vqa-false-negative only apply to --vlm scene-oracle")
        if self.executor == "gnn" and not os.path.exists(self.gnn_weights_path()):
            raise UsageError(f"--executor gnn: no policy weights at {self.gnn_weights_path()} (none ship in this "
                             "build yet); train them with `radar-mjx train-policy --ship`, pass --gnn-weights FILE, "
                             "or use --executor retarget")
        if self.gnn_weights and self.executor == "retarget":
            raise UsageError("--gnn-weights only applies to --executor gnn or auto")
        if self.gnn_weights and not os.path.exists(self.gnn_weights):
            raise UsageError(f"--gnn-weights: no such file {self.gnn_weights}")
        if self.writer_processes < -1:
            raise UsageError(f"--writer-processes must be -1 (auto), 0 or a positive count, got {self.writer_processes}")

    def quota_stages(self) -> tuple[int, ...]:
        """The episode totals the quotas go through (quotas.Quotas): the resumed stages, else (episodes,)."""
        return tuple(self.episode_stages) or (self.episodes,)

    def openai_config(self):
        """The resolved OpenAIConfig of --vlm openai (flags, then RADAR_VLM_URL / RADAR_VLM_MODEL);
        ValueError names the missing flag."""
        from radar_mjx.planner.openai_backend import OpenAIConfig

        return OpenAIConfig(base_url=self.vlm_url or None, model=self.vlm_model or None,
                            timeout_s=self.vlm_timeout_s).resolved()

    @property
    def writer_process_count(self) -> int:
        if self.writer_processes >= 0:
            return self.writer_processes
        # Measured on the 2-core VM (container_block, 64 worlds, side by side, both orders): one
        # encoder process gave 5.43 -> 6.21 and 5.27 -> 5.65 validated episodes/s over encoding in
        # the writer thread, whose pure-Python JSON encoding holds the loop's GIL.
        cpus = os.cpu_count() or 1
        return min(8, max(1, cpus - 2)) if cpus >= 2 else 0

    def executor_choice(self, engine: str):
        """The executor this run uses and why (`executor_choice.Choice`); `engine` is the resolved engine."""
        from radar_mjx import executor_choice

        if self.executor != "auto":
            return executor_choice.Choice(self.executor, f"--executor {self.executor}")
        return executor_choice.choose(self.gnn_weights_path(), self.task_ids(), engine)

    def gnn_weights_path(self) -> str:
        from radar_mjx.policy.executor import DEFAULT_WEIGHTS

        return self.gnn_weights or str(DEFAULT_WEIGHTS)

    def device_count(self) -> int:
        """Devices the world axis is sharded over (ValueError for a bad --devices)."""
        n = sharding.parse_devices(self.devices)
        if n is None:
            return len(jax.local_devices())
        if n > len(jax.local_devices()):
            raise ValueError(f"--devices {n}: only {len(jax.local_devices())} local device(s) here")
        return n

    def world_split(self) -> list[np.ndarray]:
        """Global world ids of each task's group: contiguous, as even as possible, each a multiple
        of the device count (so every group shards evenly)."""
        n = self.device_count()
        units = np.array_split(np.arange(self.worlds // n), len(self.task_ids()))
        out, start = [], 0
        for u in units:
            out.append(np.arange(start, start + len(u) * n))
            start += len(u) * n
        return out

    def task_ids(self) -> tuple[str, ...]:
        """Ids of the task groups: --task's, or the scene file's (its fixed tasks, or its id in propose mode)."""
        if self.scene:
            s = self.load_scene()
            return (s.id,) if s.propose_steps else tuple(t.id for t in s.tasks)
        return tasks_lib.TASK_IDS if self.task == "all" else tuple(t.strip() for t in self.task.split(",") if t.strip())

    def load_scene(self):
        """The parsed --scene file (envs.scene_file.Scene); UsageError names the file, line and field."""
        return load_scene_file(self.scene)


def load_scene_file(path: str):
    """A --scene file parsed (envs.scene_file.Scene), or UsageError (exit 2) naming the file, line and field."""
    from radar_mjx.envs import scene_file

    try:
        return scene_file.load(path)
    except scene_file.SceneError as e:
        raise UsageError(f"--scene: {e}") from None


def scene_tasks(path: str):
    """The runnable TaskSpecs of a --scene file: its fixed tasks, or its composed proposals."""
    s = load_scene_file(path)
    return s.proposals if s.propose_steps else s.tasks


# Settings that decide what a run generates: a resumed run must keep the ones in its config.json.
CONTENT_FIELDS = ("worlds", "task", "scene", "engine", "vlm", "vqa_false_positive", "vqa_false_negative", "gate",
                  "executor", "gnn_weights", "seed", "devices",   # devices: the per-task world split depends on the count
                  "mcap_encoding",                                # the bytes a resume compares by sha256
                  "balance")                                      # which episodes the quotas keep


# config.json keys of older runs -> the field's name now (the CLI keeps the old flag as an alias).
LEGACY_FIELDS = {"duration": "duration_s"}


def resume_config(cfg: FactoryConfig) -> FactoryConfig:
    """The config of `--resume RUN`: RUN's config.json, with the bounds and display flags given now.

    Raises UsageError when RUN is not a run folder, was made by `runs merge`, or a flag that decides
    the content (CONTENT_FIELDS) is given with a value other than the run's.
    """
    run = os.path.abspath(cfg.resume)
    path = os.path.join(run, "config.json")
    if not os.path.isfile(path):
        raise UsageError(f"--resume: {run} is not a run folder (no config.json)")
    with open(path) as f:
        saved = json.load(f)
    for old, new in LEGACY_FIELDS.items():   # config.json of runs made before a field was renamed
        if old in saved and new not in saved:
            saved[new] = saved.pop(old)
    saved.setdefault("mcap_encoding", "json")   # runs made before the flag existed wrote JSON
    saved.setdefault("balance", "off")          # ... and stored first come
    if saved.get("merged_from"):
        raise UsageError(f"--resume: {run} was made by `radar-mjx runs merge`; resume its source runs instead")
    if cfg.out and os.path.abspath(cfg.out) != run:
        raise UsageError(f"--out {cfg.out!r} differs from --resume {cfg.resume!r}; a resumed run stays in its folder")
    default = FactoryConfig()
    kw = {}
    for f in dataclasses.fields(FactoryConfig):
        n = f.name
        if n in ("resume", "out", "overwrite"):
            continue
        given, dflt = getattr(cfg, n), getattr(default, n)
        if n in CONTENT_FIELDS and n in saved and given != dflt and given != saved[n]:
            raise UsageError(f"--{n.replace('_', '-')} {given!r} differs from the run's {saved[n]!r} (config.json); "
                             "a resumed run keeps the settings that decide its content")
        kw[n] = saved[n] if (n in saved and given == dflt) else given
    out = dataclasses.replace(default, **kw, out=run, resume=run)
    out = dataclasses.replace(out, episode_stages=resumed_stages(saved, out.episodes))
    out.validate()
    return out


def resumed_stages(saved: dict, episodes: int) -> tuple[int, ...]:
    """The quota stages of a resumed run (quotas.py): the run's own (config.json), plus `episodes`
    where it extends them. UsageError for a smaller total, or a total after a run without one."""
    prev = tuple(int(n) for n in saved.get("episode_stages") or ()) or (int(saved.get("episodes", 0)),)
    last = prev[-1]
    if episodes == last:
        return prev
    if last == 0:
        raise UsageError(f"--episodes {episodes}: the run was made with no episode limit (--episodes 0), and a "
                         "resume re-derives it from its start; extend it with --duration-s / --max-control-steps, "
                         "or start a new run and `radar-mjx runs merge` the two")
    if episodes and episodes < last:
        raise UsageError(f"--episodes {episodes} is fewer than the run's {last} (config.json); a resumed run keeps "
                         "what it stored (`radar-mjx runs drop` removes episodes)")
    return prev + (episodes,)


def prepare_run_dir(cfg: FactoryConfig) -> str:
    """Resolve and create the run folder; refuse an existing one unless --resume/--overwrite."""
    out = cfg.resume or cfg.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S"))
    out = os.path.abspath(out)
    if os.path.exists(out) and os.listdir(out):
        if cfg.overwrite:
            shutil.rmtree(out)
        elif not cfg.resume:
            raise UsageError(f"run folder {out} already exists; pass --resume {cfg.out or out} to continue it "
                             "or --overwrite to replace it")
    elif cfg.resume:
        raise UsageError(f"--resume: run folder {out} does not exist or is empty")
    os.makedirs(out, exist_ok=True)
    write_json_atomic(os.path.join(out, "config.json"), dataclasses.asdict(cfg) | {"out": out, "version": __version__})
    return out
