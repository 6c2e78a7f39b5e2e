"""Images for the HTTP backend: set-of-marks annotation and encoding as PNG/JPEG data URLs.

The images themselves come from `radar_mjx.envs.render.WorldRenderer` (the simulator's camera,
with the object marks); this module only draws on and encodes arrays, so it imports neither
mujoco nor radar_mjx and picks no OpenGL backend.

Image convention: [H, W, 3] uint8, row 0 at the top; pixel (x, y) = (column, row).
"""

from __future__ import annotations

import base64
import io

import numpy as np
from PIL import Image, ImageDraw


def annotate(rgb: np.ndarray, marks: np.ndarray, labels: list[str]) -> np.ndarray:
    """Copy of rgb [H, W, 3] with each label drawn at its mark [K, 2] (set-of-marks style)."""
    img = Image.fromarray(rgb)
    draw = ImageDraw.Draw(img)
    for (x, y), text in zip(marks, labels):
        if not np.isfinite(x) or not np.isfinite(y):
            continue
        x, y = float(x), float(y)
        draw.rectangle([x - 2, y - 2, x + 7 * len(text) + 2, y + 11], fill=(0, 0, 0))
        draw.text((x, y - 1), text, fill=(255, 255, 255))
    return np.asarray(img)


def encode(rgb: np.ndarray, fmt: str = "png", quality: int = 90) -> bytes:
    """PNG (lossless) or JPEG bytes of an RGB [H, W, 3] uint8 image."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an RGB image [H, W, 3] uint8, got {rgb.shape} {rgb.dtype}")
    buf = io.BytesIO()
    if fmt == "png":
        Image.fromarray(rgb).save(buf, format="PNG")
    elif fmt == "jpeg":
        Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    else:
        raise ValueError(f"image format must be 'png' or 'jpeg', got {fmt!r}")
    return buf.getvalue()


def data_url(rgb: np.ndarray, fmt: str = "png", quality: int = 90) -> str:
    """'data:image/png;base64,...' (or image/jpeg) of an RGB [H, W, 3] uint8 image."""
    return f"data:image/{fmt};base64," + base64.b64encode(encode(rgb, fmt, quality)).decode("ascii")


def png_data_url(rgb: np.ndarray) -> str:
    """PNG data URL of an RGB [H, W, 3] uint8 image."""
    return data_url(rgb, "png")
