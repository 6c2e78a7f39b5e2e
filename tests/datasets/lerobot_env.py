"""LeRobot's own virtual environments for tests/datasets/test_lerobot_loader.py, one per checked release.

lerobot pins rerun-sdk < 0.27 (ours is >= 0.41) and its own torch range, and 0.5+ needs Python >= 3.12,
so each release gets its own environment, built once with `pip install lerobot==VERSION` by the
interpreter that release needs, under ~/.cache/radar-mjx/lerobot-venv-<version> (RADAR_LEROBOT_HOME
overrides the folder). ~7.5 min and ~7.5 GB each the first time on the 2-core VM (torch comes with its
CUDA libraries from PyPI); pip's own cache is bypassed so the download is not stored twice.

    python tests/datasets/lerobot_env.py --build [VERSION]    # .ci/run's background builds (default: all)
    python tests/datasets/lerobot_env.py --versions           # the checked releases, one line

Building is atomic (a temporary folder renamed at the end, MARKER written last) and one builder at a
time per release (a lock file beside it): a test arriving while .ci/run's build runs waits for it.
"""

from __future__ import annotations

import dataclasses
import fcntl
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# release -> (the Python major.minor its environment is built with, what pip installs). 0.4.x runs on the
# lock's Python 3.11; 0.5+ requires >= 3.12 and moved the dataset and video dependencies (datasets, pyav,
# torchcodec) into the `dataset` extra. 0.6.1: the newest 0.6 release on PyPI on 2026-12-22.
VERSIONS = {"0.4.4": ("3.11", "lerobot==0.4.4"), "0.6.1": ("3.12", "lerobot[dataset]==0.6.1")}
HOME = Path(os.environ.get("RADAR_LEROBOT_HOME") or Path.home() / ".cache" / "radar-mjx")
MARKER = "radar-mjx-venv.json"       # written last: the environment is complete
FFMPEG_LIBS = "ffmpeg-libs"          # sonames -> the FFmpeg libraries bundled in the venv's PyAV wheel
NEEDS_DISK_GB = 10                   # torch with its CUDA libraries, from PyPI


class Unavailable(Exception):
    """The environment cannot be built here (no interpreter, no disk, no package index): a reason to skip."""


@dataclasses.dataclass(frozen=True)
class LeRobotEnv:
    version: str      # lerobot release installed, e.g. "0.6.1"
    path: Path        # the virtual environment's folder

    @property
    def python(self) -> str:
        return str(self.path / "bin" / "python")


def venv_path(version: str) -> Path:
    return HOME / f"lerobot-venv-{version}"


def _python_version(exe: str) -> str | None:
    """"3.12" for a working interpreter, None for a missing one or a pyenv shim that refuses."""
    try:
        p = subprocess.run([exe, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                           capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return p.stdout.strip() if p.returncode == 0 else None


def interpreter(minor: str) -> str:
    """A Python `minor` ("3.12") executable: this one, on PATH, or pyenv's; Unavailable when none runs."""
    if "%d.%d" % sys.version_info[:2] == minor:
        return sys.executable
    pyenv_root = os.environ.get("PYENV_ROOT") or str(Path.home() / ".pyenv")
    candidates = [shutil.which(f"python{minor}"), f"/usr/bin/python{minor}",
                  *sorted(glob.glob(f"{pyenv_root}/versions/{minor}.*/bin/python{minor}"), reverse=True)]
    for exe in filter(None, candidates):
        if _python_version(exe) == minor:
            return exe
    raise Unavailable(f"no working Python {minor} interpreter (looked on PATH, /usr/bin and {pyenv_root}/versions)")


def _offline_reason(py: str, version: str) -> str | None:
    """Why pip cannot fetch lerobot==version for `py` (one quick download attempt), or None when it can."""
    with tempfile.TemporaryDirectory() as d:
        p = subprocess.run([py, "-m", "pip", "download", "--no-deps", "--retries", "0", "--timeout", "20",
                            "-d", d, f"lerobot=={version}"], capture_output=True, text=True, timeout=300)
    if p.returncode == 0:
        return None
    return (p.stderr.strip().splitlines() or ["(no message)"])[-1]


def _link_ffmpeg(venv: Path) -> None:
    """venv/ffmpeg-libs/libavcodec.so.61 etc. -> PyAV's bundled copies (what torchcodec dlopens by soname).
    Relative links, remade when broken: the environment is built under a temporary name, then renamed."""
    py = str(venv / "bin" / "python")
    libs = Path(subprocess.run([py, "-I", "-c", "import av, os; print(os.path.dirname(av.__file__) + '.libs')"],
                               capture_output=True, text=True, check=True).stdout.strip())
    out = venv / FFMPEG_LIBS
    if out.is_dir() and any(out.iterdir()) and all(p.exists() for p in out.iterdir()):
        return
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    for f in libs.glob("lib*-*.so.*"):
        name, rest = f.name.split("-", 1)
        if name in ("libavcodec", "libavdevice", "libavfilter", "libavformat", "libavutil", "libswresample",
                    "libswscale"):
            (out / f"{name}.so.{rest.split('.so.')[1].split('.')[0]}").symlink_to(os.path.relpath(f, out))


def lerobot_env(version: str) -> LeRobotEnv:
    """The cached environment of lerobot==version, built on first use.

    Raises Unavailable (skip) when it cannot be built here, RuntimeError when pip fails to install it."""
    venv = venv_path(version)
    if not (venv / MARKER).is_file():
        venv.parent.mkdir(parents=True, exist_ok=True)
        with open(f"{venv}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not (venv / MARKER).is_file():      # not built by the process that held the lock
                _build(version, venv)
    _link_ffmpeg(venv)
    return LeRobotEnv(version, venv)


def _build(version: str, venv: Path) -> None:
    free_gb = shutil.disk_usage(venv.parent).free / 2 ** 30
    if free_gb < NEEDS_DISK_GB:
        raise Unavailable(f"not enough disk for lerobot {version}'s environment: {free_gb:.1f} GB free at "
                          f"{venv.parent}, it needs ~{NEEDS_DISK_GB} GB")
    minor, spec = VERSIONS[version]
    base = interpreter(minor)
    reason = _offline_reason(base, version)
    if reason:
        raise Unavailable(f"offline: pip cannot fetch lerobot=={version} to build {venv} ({reason})")
    tmp = Path(f"{venv}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    t0 = time.perf_counter()
    subprocess.run([base, "-m", "venv", str(tmp)], check=True)
    py = str(tmp / "bin" / "python")
    p = subprocess.run([py, "-m", "pip", "install", "-q", "--no-cache-dir", spec],
                       capture_output=True, text=True, timeout=3600)
    if p.returncode:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RuntimeError(f"pip install {spec} ({base}) failed:\n{p.stderr[-3000:]}")
    freeze = subprocess.run([py, "-m", "pip", "freeze"], capture_output=True, text=True, check=True).stdout
    (tmp / MARKER).write_text(json.dumps({"lerobot": version, "installed": spec, "python": _python_version(py),
                                          "build_s": round(time.perf_counter() - t0, 1),
                                          "freeze": freeze.splitlines()}, indent=1))
    try:
        os.rename(tmp, venv)
    except OSError:                 # another process finished first: use its environment
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv: list[str]) -> int:
    if argv == ["--versions"]:
        print(" ".join(VERSIONS))
        return 0
    if not argv or argv[0] != "--build" or len(argv) > 2 or (argv[1:] and argv[1] not in VERSIONS):
        print(f"usage: lerobot_env.py --versions | --build [{'|'.join(VERSIONS)}]", file=sys.stderr)
        return 2
    for version in argv[1:] or VERSIONS:
        try:
            print(f"lerobot {version} environment ready: {lerobot_env(version).path}", flush=True)
        except (Unavailable, RuntimeError, subprocess.SubprocessError, OSError) as e:
            print(f"lerobot {version} environment not built: {type(e).__name__}: {e}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
