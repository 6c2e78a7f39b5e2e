"""Camera streams of `radar-mjx export lerobot --cameras`: episodes re-simulated and rendered.

Each episode is re-simulated once from its replay record (MuJoCo C, as `radar-mjx replay` does)
and every control step is rendered for every camera from that one pass: frame t shows the state
after control step t. `CameraRenderer` keeps one `mujoco.Renderer` (an OpenGL context, the
scene's meshes and textures uploaded once) per scene and reuses it for every episode of that scene
and for all its cameras. `render_episodes` spreads whole episodes over spawned worker processes
(spawned, not forked: neither a GL context nor JAX's threads survive a fork), each with its own
`CameraRenderer`, and returns the frames in the order asked, so the dataset is the same for any
number of workers.

Render presets, with effects on (shadows): `full` renders what the scene camera renders for the
VLM (the scene's 2048-texel shadow map, table reflections, round geoms of 28 slices, the table plane
drawn as 5 cm quads). `fast` sizes these to the image: a shadow map of FAST_SHADOW_TEXELS_PER_PIXEL
x the image side (at least FAST_SHADOW_MIN), no reflections (the table's reflectance is 0.05), one
slice per FAST_PX_PER_SLICE image pixels (at least FAST_MIN_SLICES), each at most the scene's, and,
when every light is directional (so only the specular term interpolates across a plane), planes
drawn as FAST_PLANE_QUAD_M quads. With software OpenGL (llvmpipe) a frame's cost is the shadow map
fill and the vertices of the three passes a shadowed light takes, so at 128 px `fast` takes ~3.7x
less CPU than `full`, while differing from it by under 1 of 255 on average over a frame, below the
mp4 codec's own error (1-3 of 255 at crf 30; benchmarks/RESULTS.md, 2026-12-22). The offscreen
buffer is cut to the image size for every preset, which leaves the pixels unchanged.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import os
from typing import Iterator, Literal

# --cameras name -> the MJCF camera rendered ("wrist" is added to the hand body at export).
CAMERAS = {"front": "scene", "wrist": "wrist", "front_left": "front_left"}
# The wrist camera in the hand frame: 8 cm off the hand's x axis, looking along the fingers
# (hand +z; a MuJoCo camera looks along its -z, hence the half turn about x), wide angle.
WRIST_POS_M = (0.08, 0.0, 0.0)
WRIST_QUAT = (0.0, 1.0, 0.0, 0.0)
WRIST_FOVY_DEG = 80.0
QUALITIES = ("fast", "full")
FAST_SHADOW_TEXELS_PER_PIXEL = 4     # `fast`: shadow map side = this x image side (see the module docstring),
FAST_SHADOW_MIN = 512                #   at least this: below it the error grows faster than the cost falls
FAST_PX_PER_SLICE = 8                # `fast`: slices of round geoms = image side / this (silhouette error
FAST_MIN_SLICES = 12                 #   ~0.1 px for a 12-px-wide link at 128 px), at least this
FAST_PLANE_QUAD_M = 0.2              # `fast`: side of the quads a plane is drawn with (the scene's: 5 cm)
SCENES_CACHED = 12                   # renderers kept per process (one per distinct scene.xml: the ten tasks fit)
MEMORY_SHARE = 0.25                  # default workers: the frames in flight stay within this share of RAM


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """What every frame is rendered with: camera names (keys of CAMERAS), the square image side in
    pixels, effects (shadows; off: no shadows, no reflections) and the preset (QUALITIES) used
    with effects on."""

    cameras: tuple[str, ...]
    size: int
    effects: bool = True
    quality: Literal["fast", "full"] = "fast"


def render_model(scene_xml: str, cameras: tuple[str, ...]):
    """An episode's scene MjModel for rendering, with the wrist camera added when asked for."""
    import mujoco

    spec = mujoco.MjSpec.from_string(scene_xml)
    if "wrist" in cameras:
        spec.body("hand").add_camera(name=CAMERAS["wrist"], pos=list(WRIST_POS_M), quat=list(WRIST_QUAT),
                                     fovy=WRIST_FOVY_DEG)
    return spec.compile()


def replay_states(ep):
    """States [T, nstate] (mjSTATE_FULLPHYSICS) after each control step, re-simulated from ep's replay record."""
    from radar_mjx.commands.replay import resimulate

    if ep.replay is None or not ep.scene_xml:
        raise ValueError("no replay record or scene.xml attachment (nothing to render from)")
    _, states, _ = resimulate(ep, state_every_k=1)          # [T + 1]: before step 0 .. after step T-1
    return states[1:]


class _Scene:
    """One scene's render model, its MjData and the renderer set up for `settings`."""

    def __init__(self, scene_xml: str, settings: RenderSettings):
        import mujoco
        import numpy as np

        from radar_mjx.envs import headless

        m = render_model(scene_xml, settings.cameras)
        g, q = m.vis.global_, m.vis.quality
        g.offwidth = g.offheight = settings.size       # only the image's rectangle is ever drawn
        if settings.quality == "fast" and settings.effects:     # without effects both presets are the same
            q.shadowsize = min(int(q.shadowsize), max(FAST_SHADOW_MIN, FAST_SHADOW_TEXELS_PER_PIXEL * settings.size))
            f = min(1.0, max(FAST_MIN_SLICES, settings.size // FAST_PX_PER_SLICE) / q.numslices)
            q.numslices, q.numstacks = round(q.numslices * f), max(2, round(q.numstacks * f))
            if (m.light_type == mujoco.mjtLightType.mjLIGHT_DIRECTIONAL).all():   # (the headlight is too)
                planes = m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE
                m.geom_size[planes, 2] = np.maximum(m.geom_size[planes, 2], FAST_PLANE_QUAD_M)
        self.model, self.data = m, mujoco.MjData(m)
        self.cam_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, CAMERAS[c]) for c in settings.cameras]
        missing = [c for c, i in zip(settings.cameras, self.cam_ids) if i < 0]
        if missing:
            raise ValueError(f"the scene has no camera for {missing}")
        self.renderer = headless.make_renderer(m, settings.size, settings.size)   # RuntimeError names the fix
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = settings.effects
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = settings.effects and settings.quality == "full"

    def close(self) -> None:
        self.renderer.close()


class CameraRenderer:
    """Renders episodes' camera streams with `settings`, one renderer per scene reused (see the module docstring)."""

    def __init__(self, settings: RenderSettings):
        if settings.quality not in QUALITIES:
            raise ValueError(f"render quality {settings.quality!r}; known: {', '.join(QUALITIES)}")
        self.settings = settings
        self._scenes: collections.OrderedDict[str, _Scene] = collections.OrderedDict()

    def _scene(self, scene_xml: str) -> _Scene:
        key = hashlib.sha256(scene_xml.encode()).hexdigest()
        if key in self._scenes:
            self._scenes.move_to_end(key)
            return self._scenes[key]
        if len(self._scenes) >= SCENES_CACHED:
            self._scenes.popitem(last=False)[1].close()
        self._scenes[key] = _Scene(scene_xml, self.settings)
        return self._scenes[key]

    def render(self, ep) -> dict:
        """camera name -> [T, size, size, 3] uint8 for episode `ep` (ValueError: nothing to render from)."""
        import mujoco
        import numpy as np

        from radar_mjx.envs import engines

        states = replay_states(ep)
        sc = self._scene(ep.scene_xml)
        m, d, r, n = sc.model, sc.data, sc.renderer, self.settings.size
        if states.shape[1] != mujoco.mj_stateSize(m, engines.FULLPHYSICS):
            raise ValueError(f"replay states have {states.shape[1]} values; the render model takes "
                             f"{mujoco.mj_stateSize(m, engines.FULLPHYSICS)}")
        out = {c: np.empty((len(states), n, n, 3), np.uint8) for c in self.settings.cameras}
        for t, s in enumerate(states):
            mujoco.mj_setState(m, d, s, engines.FULLPHYSICS)
            if m.nmocap:                                   # the record's (fixed) mocap poses
                d.mocap_pos[:] = ep.replay.mocap_pos
                d.mocap_quat[:] = ep.replay.mocap_quat
            mujoco.mj_forward(m, d)                        # one forward pass serves every camera
            for c, cam in zip(self.settings.cameras, sc.cam_ids):
                r.update_scene(d, camera=cam)
                r.render(out=out[c][t])
        return out

    def close(self) -> None:
        while self._scenes:
            self._scenes.popitem()[1].close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def default_workers(episodes: int, episode_bytes: int = 0) -> int:
    """Render worker processes by default: one per CPU this process may use, at most one per episode, and
    few enough that the frames of the workers + 1 episodes in flight (episode_bytes each) fit in
    MEMORY_SHARE of the RAM; 0 (this process) for a single episode."""
    if episodes <= 1:
        return 0
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n = min(cpus, episodes)
    if episode_bytes > 0 and hasattr(os, "sysconf"):
        ram = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        n = min(n, int(MEMORY_SHARE * ram // episode_bytes) - 1)
    return max(1, n)


def worker_env(workers: int) -> dict[str, str]:
    """Environment of a render worker: JAX on the CPU (a worker only replays with MuJoCo C, and must
    not reserve accelerator memory), and llvmpipe's rasterizer threads (software OpenGL; ignored by
    a GPU driver) sharing the CPUs with the other workers unless LP_NUM_THREADS is set."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    per_worker = cpus // max(1, workers)
    env = {"JAX_PLATFORMS": "cpu", "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    if "LP_NUM_THREADS" not in os.environ:
        env["LP_NUM_THREADS"] = str(per_worker if per_worker > 1 else 0)   # 0: rasterize on the worker's thread
    return env


# ------------------------------------------------------------------ worker processes
_WORKER: dict = {}


def _init_worker(settings: RenderSettings, env: dict[str, str]) -> None:
    os.environ.update(env)
    from radar_mjx.envs import headless

    headless.prefer_headless()          # before mujoco is first imported in this process
    _WORKER["settings"] = settings


def _render_file(path: str) -> dict:
    from radar_mjx.datasets.episode import read_episode

    if "renderer" not in _WORKER:       # created on the first task, so its errors reach the caller
        _WORKER["renderer"] = CameraRenderer(_WORKER["settings"])
    return _WORKER["renderer"].render(read_episode(path))


def render_episodes(paths: list[str], settings: RenderSettings, workers: int) -> Iterator[dict]:
    """The frames (as CameraRenderer.render) of each episode file in `paths`, in that order.

    workers 0: rendered in this process; N > 0: by N spawned processes, at most N + 1 episodes ahead
    of the one the caller takes next (memory: their frames). Errors of an episode (ValueError,
    EnvironmentProblem) are raised when its turn comes; closing the iterator (or an error) ends the
    workers at once."""
    if workers <= 0:
        from radar_mjx.datasets.episode import read_episode

        with CameraRenderer(settings) as r:
            for p in paths:
                yield r.render(read_episode(p))
        return
    import concurrent.futures as cf
    import multiprocessing as mp

    pool = cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                  initargs=(settings, worker_env(workers)))
    ahead: collections.deque = collections.deque()
    todo = collections.deque(paths)
    try:
        while todo or ahead:
            while todo and len(ahead) < workers + 1:
                p = todo.popleft()
                ahead.append((p, pool.submit(_render_file, p)))
            p, fut = ahead.popleft()
            try:
                frames = fut.result()
            except cf.process.BrokenProcessPool:
                from radar_mjx.envs.headless import EnvironmentProblem

                raise EnvironmentProblem(f"a render worker process died while rendering {os.path.basename(p)} "
                                         "or one before it; `--render-workers 0` renders in this process and "
                                         "shows the error") from None
            yield frames
    finally:
        if todo or ahead:
            _stop(pool)
        else:                   # every episode delivered: the workers are idle, let them exit
            pool.shutdown(wait=True)


def _stop(pool) -> None:
    """Shut the pool down without waiting for the episodes still being rendered."""
    procs = list((getattr(pool, "_processes", None) or {}).values())   # no public way to end busy workers
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=10)
