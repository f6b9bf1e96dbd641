"""Rendering MuJoCo without a display: the OpenGL backend, frames, videos and filmstrips.

Backend (``MUJOCO_GL``): the user's if set; EGL where an NVIDIA GPU is visible (OSMesa if EGL
fails); OSMesa otherwise (``apt-get install libosmesa6``; PyOpenGL 3.1.10, since 4.0.0 fails
under OSMesa). Each candidate is probed in a subprocess, because a bad backend may hang (EGL
without a GPU) or break ``import mujoco``. Files are written atomically.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from typing import Any

PROBE_TIMEOUT_S = 60
PROBE = "import mujoco; c = mujoco.GLContext(16, 16); c.make_current(); c.free(); del c"


def gl_candidates(environ: dict[str, str] | os._Environ) -> list[str]:
    """``$MUJOCO_GL`` if set; else EGL then OSMesa where an NVIDIA GPU is visible; else OSMesa."""
    if environ.get("MUJOCO_GL"):
        return [environ["MUJOCO_GL"]]
    if os.path.exists("/dev/nvidia0") or shutil.which("nvidia-smi"):
        return ["egl", "osmesa"]
    return ["osmesa"]


def gl_environ(backend: str, environ: dict[str, str] | os._Environ) -> dict[str, str]:
    """The environment variables that select ``backend`` for MuJoCo and PyOpenGL."""
    env = {**environ, "MUJOCO_GL": backend}
    if backend in ("egl", "osmesa"):
        env.setdefault("PYOPENGL_PLATFORM", backend)
    return env


def gl_problem(backend: str, environ: dict[str, str] | os._Environ) -> str | None:
    """Why MuJoCo cannot render with ``backend`` here (one line), or ``None`` if it can.

    The probe runs in a subprocess: a bad backend may hang (EGL without a GPU) or break the
    import of ``mujoco`` itself.
    """
    if backend == "osmesa" and ctypes.util.find_library("OSMesa") is None:
        return "rendering with MUJOCO_GL=osmesa needs libOSMesa: apt-get install libosmesa6"
    cmd = [sys.executable, "-c", PROBE]
    env = gl_environ(backend, environ)
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"rendering with MUJOCO_GL={backend} hung for {PROBE_TIMEOUT_S} s; try osmesa"
    if proc.returncode == 0:
        return None
    lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
    return f"rendering with MUJOCO_GL={backend} failed: {lines[-1] if lines else proc.returncode}"


def pick_gl_backend(environ: dict[str, str] | os._Environ) -> tuple[str, str | None]:
    """The first candidate backend that renders, with ``None``; else the last one tried and
    why it does not render."""
    for backend in gl_candidates(environ):
        problem = gl_problem(backend, environ)
        if problem is None:
            return backend, None
    if "OSMesaGetCurrentContext" in str(problem):
        problem = f"{problem} (PyOpenGL 4.0.0 does this; pip install PyOpenGL==3.1.10)"
    return backend, problem


def render_frames(env: Any, states: list[tuple[Any, Any]]) -> list[Any]:
    """RGB frames of recorded MuJoCo states (``set_state`` runs ``mj_forward``)."""
    frames = []
    for qpos, qvel in states:
        env.unwrapped.set_state(qpos, qvel)
        frames.append(env.render())
    return frames


def spaced(n: int, k: int) -> list[int]:
    """Up to ``k`` distinct, evenly spaced indices into ``range(n)``, first and last included."""
    return sorted({round(i * (n - 1) / (k - 1)) for i in range(k)})


def _atomic_path(path: str, write: Callable[[str], None]) -> None:
    """``write(tmp)`` to a temporary sibling with the same extension, then rename."""
    directory, name = os.path.split(path)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=name)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a picture is for sharing
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_video(path: str, frames: list[Any], fps: float) -> None:
    """MP4 (H.264 through imageio-ffmpeg) or GIF (pillow) of ``frames`` at ``fps``."""
    import imageio.v2 as iio2
    import imageio.v3 as iio3
    import numpy as np

    def mp4(tmp: str) -> None:
        with iio2.get_writer(tmp, format="FFMPEG", fps=fps, macro_block_size=2) as writer:
            for frame in frames:
                writer.append_data(frame)

    def gif(tmp: str) -> None:
        ms = int(round(1000.0 / fps))
        iio3.imwrite(tmp, np.stack(frames), plugin="pillow", extension=".gif", duration=ms, loop=0)

    _atomic_path(path, mp4 if path.lower().endswith(".mp4") else gif)


def write_filmstrip(path: str, frames: list[Any], times: list[float]) -> None:
    """Frames side by side, each cropped to a 3:4 portrait around the centre and labelled."""
    from PIL import Image, ImageDraw, ImageFont

    h, w = frames[0].shape[:2]
    crop = min(w, 2 * round(h * 3 / 8))
    left, gap = (w - crop) // 2, 2
    strip = Image.new("RGB", (len(frames) * (crop + gap) - gap, h), "white")
    font = ImageFont.load_default(size=max(10, h // 16))
    for k, (frame, sec) in enumerate(zip(frames, times)):
        tile = Image.fromarray(frame[:, left : left + crop])
        ImageDraw.Draw(tile).text((4, 2), f"t = {sec:.2f} s", fill="white", font=font)
        strip.paste(tile, (k * (crop + gap), 0))
    _atomic_path(path, lambda tmp: strip.save(tmp, format="PNG"))
