"""Suite-wide test settings, applied before anything imports JAX or mujoco.

Markers: `slow` and `lerobot` tests are left out of the default `python -m pytest`; tests/README.md
says which marker a new test gets and how to run them.

JAX's persistent compilation cache is on, in a fresh folder per session, so a program that
another test or a CLI subprocess already compiled (every factory run builds the same jitted
tick anew; the resume and fault tests start `generate` subprocesses) is loaded instead of
compiled again. Subprocesses started by tests inherit it. Set JAX_COMPILATION_CACHE_DIR yourself
to override.

Not set here: `--xla_backend_optimization_level=0`. It compiles faster, but the MJX parity test
then ran 817 s instead of 27 s (unoptimised kernels), so the suite keeps XLA's defaults.
"""

import os
import tempfile

from radar_mjx.envs import headless

# Rendering tests (images for the VLM, the OpenAI-backend factory runs) need a headless GL backend,
# and mujoco picks its backend when first imported: choose EGL now, before any test imports it.
headless.prefer_headless()

# Caches that libraries keep under ~/.cache (matplotlib's font list, Mesa's shader cache) go to a fresh
# folder per session too: the default suite leaves nothing under ~/.cache. The LeRobot environments are
# the exception on purpose (tests/datasets/lerobot_env.py keeps them under ~/.cache/radar-mjx).
if "XDG_CACHE_HOME" not in os.environ:
    os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="radar-mjx-test-cache-")

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="radar-mjx-jax-cache-")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
