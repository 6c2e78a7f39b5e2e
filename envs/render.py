"""The world renderer: per-world RGB of the scene's fixed camera, and each object's image mark.

`WorldRenderer` renders the fixed `scene` camera for a batch of world states with ONE
`mujoco.Renderer` and one MjData reused across worlds, and projects every object's centre
into the image (the segment marks the grounding prompt names). Rendering needs an OpenGL
context: call `headless.prefer_headless()` before mujoco is first imported (the CLI does);
otherwise the renderer refuses with an EnvironmentProblem (a RuntimeError) that names the fix.

Image convention: [H, W, 3] uint8, row 0 at the top; pixel (x, y) = (column, row).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from . import headless
from .objects import ObjectSpec


@dataclasses.dataclass(frozen=True)
class Frames:
    """rgb [W, H, Wd, 3] uint8; marks [W, K, 2] float32 pixel (x, y) of each object centre."""

    rgb: np.ndarray
    marks: np.ndarray


def project(cam_pos: np.ndarray, cam_mat: np.ndarray, fovy_deg: float, height: int, width: int,
            points: np.ndarray) -> np.ndarray:
    """Pixel (x, y) [..., 2] of world points [..., 3] (m) in a MuJoCo camera.

    cam_pos [3] m, cam_mat [3, 3] camera axes as columns (x right, y up, looking along -z),
    vertical field of view in degrees. Points behind the camera give NaN.
    """
    pc = (points - cam_pos) @ cam_mat            # camera-frame coordinates
    depth = -pc[..., 2]
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = width / 2 + f * pc[..., 0] / depth
        y = height / 2 - f * pc[..., 1] / depth
    out = np.stack([x, y], -1)
    out[depth <= 0] = np.nan
    return out


class WorldRenderer:
    """RGB of the fixed camera for many world states, one renderer reused.

    model: the scene's MjModel (build_scene). objects: the scene's objects (SceneInfo.objects),
    whose `<name>_site` sites give the marks. height, width: pixels. effects: shadows and
    reflections (off: about 10x faster with software OpenGL, measured at 64-224 px on 2 cores).
    """

    def __init__(self, model: mujoco.MjModel, objects: tuple[ObjectSpec, ...], *, height: int = 240,
                 width: int = 320, camera: str = "scene", effects: bool = True):
        if height <= 0 or width <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        self.model = model
        if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
            model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.height, self.width, self.camera = height, width, camera
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.cam_id < 0:
            raise ValueError(f"model has no camera {camera!r}")
        self.objects = objects
        self._sites = np.array([model.site(f"{o.name}_site").id for o in objects], np.int32)
        # Fixture sites sit on the bottom face; lift their marks to mid-height.
        self._lift = np.array([[0.0, 0.0, 0.0 if o.movable else o.height / 2] for o in objects])
        self._data = mujoco.MjData(model)
        self._renderer = headless.make_renderer(model, height, width)   # RuntimeError names the fix
        if not effects:
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

    def render(self, qpos: np.ndarray, mocap_pos: np.ndarray | None = None,
               mocap_quat: np.ndarray | None = None) -> Frames:
        """Render worlds qpos [W, nq] (mocap_pos [W, nmocap, 3], mocap_quat [W, nmocap, 4])."""
        qpos = np.asarray(qpos)
        n = qpos.shape[0]
        rgb = np.empty((n, self.height, self.width, 3), np.uint8)
        marks = np.empty((n, len(self.objects), 2), np.float32)
        m, d = self.model, self._data
        fovy = float(m.cam_fovy[self.cam_id])
        for w in range(n):   # one GL context: worlds render one after another
            d.qpos[:] = qpos[w]
            if mocap_pos is not None and m.nmocap:
                d.mocap_pos[:] = mocap_pos[w]
            if mocap_quat is not None and m.nmocap:
                d.mocap_quat[:] = mocap_quat[w]
            mujoco.mj_forward(m, d)
            self._renderer.update_scene(d, camera=self.cam_id)
            self._renderer.render(out=rgb[w])
            pts = d.site_xpos[self._sites] + self._lift
            marks[w] = project(d.cam_xpos[self.cam_id], d.cam_xmat[self.cam_id].reshape(3, 3), fovy,
                               self.height, self.width, pts)
        return Frames(rgb, marks)

    def close(self) -> None:
        r, self._renderer = getattr(self, "_renderer", None), None
        if r is not None:
            r.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
