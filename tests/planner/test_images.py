"""Batched scene-camera images, object marks, and data-URL encoding."""

import base64
import io
import os
import subprocess
import sys

import numpy as np
import pytest
from planner_worlds import task_worlds
from PIL import Image

from radar_mjx.envs import render
from radar_mjx.planner import images


def test_png_data_url_round_trips_the_pixels():
    """data:image/png;base64 decodes back to the same uint8 array."""
    rgb = np.random.default_rng(0).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    url = images.png_data_url(rgb)
    assert url.startswith("data:image/png;base64,")
    back = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    np.testing.assert_array_equal(back, rgb)
    assert images.data_url(rgb, "jpeg").startswith("data:image/jpeg;base64,")
    with pytest.raises(ValueError, match="uint8"):
        images.encode(rgb.astype(np.float32))
    with pytest.raises(ValueError, match="png' or 'jpeg"):
        images.encode(rgb, "gif")


def test_projection_of_a_point_on_the_optical_axis_is_the_image_centre():
    """A point 1 m along the camera's -z axis lands on the centre pixel; behind it is NaN."""
    R = np.eye(3)
    px = render.project(np.zeros(3), R, 60.0, 240, 320, np.array([[0, 0, -1.0], [0, 0, 1.0]]))
    np.testing.assert_allclose(px[0], [160, 120])
    assert np.isnan(px[1]).all()


def _render_check():
    tw = task_worlds("container_cup", 2)        # world 1: cup inside the container
    with render.WorldRenderer(tw.model, tw.info.objects, height=96, width=128) as r:
        fr = r.render(tw.qpos, tw.mocap_pos, tw.mocap_quat)
    assert fr.rgb.shape == (2, 96, 128, 3) and fr.rgb.dtype == np.uint8
    assert fr.marks.shape == (2, len(tw.info.objects), 2)
    assert not np.array_equal(fr.rgb[0], fr.rgb[1])
    k = tw.info.object_index("red_cup")
    x, y = np.round(fr.marks[0, k]).astype(int)
    assert 0 <= x < 128 and 0 <= y < 96
    patch = fr.rgb[0, max(y - 1, 0):y + 2, max(x - 1, 0):x + 2].reshape(-1, 3).astype(int).mean(0)
    assert patch[0] > patch[1] + 40 and patch[0] > patch[2] + 40, patch   # the red cup is under its mark
    assert np.linalg.norm(fr.marks[1, k] - fr.marks[0, k]) > 3             # and moved with it


def test_renderer_gives_per_world_rgb_and_marks_on_the_objects():
    """One renderer, two worlds: [W, H, W, 3] uint8, distinct images, each object's mark on it."""
    try:
        _render_check()
    except RuntimeError as e:
        if "MUJOCO_GL" not in str(e) or os.environ.get("_RADAR_IMAGES_CHILD"):
            raise
        # mujoco was imported before MUJOCO_GL was set: run this check in a fresh process.
        env = dict(os.environ, MUJOCO_GL="egl", _RADAR_IMAGES_CHILD="1")
        out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              f"{__file__}::test_renderer_gives_per_world_rgb_and_marks_on_the_objects"],
                             env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
