"""The rendered episodes of ``evaluate.py`` (``--video``, ``--filmstrip``): the outputs
checked before anything runs, the episodes played in a gymnasium render env with their MuJoCo
states recorded, then rendered into frames and written (:mod:`harness.render`)."""

from __future__ import annotations

import argparse
import os
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from harness.render import (
    gl_environ,
    pick_gl_backend,
    render_frames,
    spaced,
    write_filmstrip,
    write_video,
)
from harness.saved_run import EvalError, require

VIDEO_EXTENSIONS = (".mp4", ".gif")


@dataclass
class Outputs:
    """Where the rendered outputs go (absolute paths, checked writable) and how they look."""

    video: str | None
    filmstrip: str | None
    episodes: int
    max_steps: int | None
    width: int
    height: int
    fps: float
    filmstrip_frames: int

    @property
    def wanted(self) -> bool:
        """Whether anything is to be rendered."""
        return bool(self.video or self.filmstrip)


@dataclass
class Rendered:
    """Rendered episodes: per-episode recorded states, returns and lengths."""

    states: list[list[tuple[Any, Any]]]
    returns: list[float]
    lengths: list[int]
    dt: float
    render_fps: float
    frames: int = 0
    video_fps: float | None = None
    render_ms_per_frame: float | None = None
    files: dict[str, str] = field(default_factory=dict)


def check_output(path: str, flag: str, extensions: Sequence[str]) -> str:
    """An output path with a valid extension whose directory can be written (created if
    needed); returns it absolute. Checked before any episode runs."""
    ext = os.path.splitext(path)[1].lower()
    require(ext in extensions, f"{flag} must end in {' or '.join(extensions)}, got {path!r}")
    require(not os.path.isdir(path), f"{flag} {path!r} is a directory")
    from harness.io import check_writable

    try:
        check_writable(os.path.dirname(os.path.abspath(path)))
    except OSError as exc:
        raise EvalError(f"cannot write {flag} {path!r}: {exc.strerror or exc}") from None
    return os.path.abspath(path)


def outputs_from_args(args: argparse.Namespace) -> Outputs:
    """Check the render outputs; nothing is written yet."""
    video = check_output(args.video, "--video", VIDEO_EXTENSIONS) if args.video else None
    strip = check_output(args.filmstrip, "--filmstrip", (".png",)) if args.filmstrip else None
    episodes = args.video_episodes if video else 1
    return Outputs(
        video,
        strip,
        episodes,
        args.max_steps,
        args.width,
        args.height,
        args.fps,
        args.filmstrip_frames,
    )


def prepare_rendering() -> str:
    """Pick and check the OpenGL backend; must run before ``mujoco`` is imported."""
    backend, problem = pick_gl_backend(os.environ)
    require(problem is None, str(problem))
    os.environ.update(gl_environ(backend, os.environ))
    return backend


def _recording_env(task: str, out: Outputs) -> Any:
    """A gymnasium render env whose wrapper records (qpos, qvel) after every reset and step."""
    import gymnasium as gym

    class StateRecorder(gym.Wrapper):
        def __init__(self, env: gym.Env) -> None:
            super().__init__(env)
            self.episodes: list[list[tuple[Any, Any]]] = []

        def _state(self) -> tuple[Any, Any]:
            data = self.env.unwrapped.data
            return data.qpos.copy(), data.qvel.copy()

        def reset(self, **kwargs: Any) -> Any:
            result = self.env.reset(**kwargs)
            self.episodes.append([self._state()])
            return result

        def step(self, action: Any) -> Any:
            result = self.env.step(action)
            self.episodes[-1].append(self._state())
            return result

    kwargs: dict[str, Any] = {"render_mode": "rgb_array", "width": out.width, "height": out.height}
    limit = gym.spec(task).max_episode_steps  # training's episode limit (1000 for MuJoCo)
    if out.max_steps is not None and (limit is None or out.max_steps < limit):
        kwargs["max_episode_steps"] = out.max_steps  # a cap, never a longer episode
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return StateRecorder(gym.make(task, **kwargs))
    except Exception as exc:  # noqa: BLE001 - any failure to build the env is bad input
        raise EvalError(f"cannot render {task}: {type(exc).__name__}: {exc}") from None


def rendered_episodes(algo: Any, task: str, seed: int, out: Outputs) -> Rendered:
    """Play ``out.episodes`` episodes in a gymnasium env, render the frames, write files."""
    from tianshou.env import DummyVectorEnv

    from harness.policy import evaluation_collector
    from harness.seeding import seed_everything

    env = _recording_env(task, out)
    venv = DummyVectorEnv([lambda: env])
    try:
        venv.seed(seed + 1)  # as harness.envs seeds a gymnasium test env
        seed_everything(seed)
        collector = evaluation_collector(algo.policy, venv)
        collector.reset(reset_stats=False)
        stats = collector.collect(n_episode=out.episodes)
        episodes = [states for states in env.episodes if len(states) > 1]
        dt = float(env.unwrapped.dt)
        fps = float(env.metadata.get("render_fps") or 1.0 / dt)
        rendered = Rendered(episodes, [float(r) for r in stats.returns], list(stats.lens), dt, fps)
        write_renders(env, rendered, out)
    finally:
        venv.close()
    return rendered


def write_renders(env: Any, r: Rendered, out: Outputs) -> None:
    """Render what the video and the filmstrip need and write them (atomically).

    The video takes every ``stride``-th state, ``stride = round(control rate / --fps)``, and
    plays at ``control rate / stride`` frames per second: real time.
    """
    t, n = time.time(), 0
    if out.video:
        stride = max(1, round(r.render_fps / out.fps))
        frames = [f for states in r.states for f in render_frames(env, states[::stride])]
        r.video_fps = r.render_fps / stride
        write_video(out.video, frames, r.video_fps)
        r.files["video"], r.frames, n = out.video, len(frames), n + len(frames)
    if out.filmstrip:
        idx = spaced(len(r.states[0]), out.filmstrip_frames)
        frames = render_frames(env, [r.states[0][i] for i in idx])
        write_filmstrip(out.filmstrip, frames, [i * r.dt for i in idx])
        r.files["filmstrip"], n = out.filmstrip, n + len(frames)
    r.render_ms_per_frame = 1000.0 * (time.time() - t) / n if n else None


def rendered_summary(r: Rendered, backend: str, out: Outputs) -> dict[str, Any]:
    """The rendered episodes for the JSON (kept apart from the scored ones)."""
    return {
        "env": "gymnasium",
        "gl_backend": backend,
        "returns": r.returns,
        "lengths": [int(n) for n in r.lengths],
        "max_steps": out.max_steps,
        "video_frames": r.frames,
        "video_fps": r.video_fps,
        "width": out.width,
        "height": out.height,
        "render_ms_per_frame": r.render_ms_per_frame,
        **r.files,
    }


def print_rendered(r: Rendered, backend: str, seed: int) -> None:
    """The rendered episodes' line (their returns, lengths, render time) and the files."""
    returns = ", ".join(f"{x:.1f}" for x in r.returns)
    lengths = ", ".join(str(int(n)) for n in r.lengths)
    ms = f"{r.render_ms_per_frame:.0f} ms/frame" if r.render_ms_per_frame else "no frames"
    print(
        f"rendered {len(r.returns)} episode(s) in a gymnasium env seeded {seed + 1} (not the "
        f"scored episodes): returns {returns}; lengths {lengths}; {ms} ({backend})",
        flush=True,
    )
    for kind, path in r.files.items():
        extra = f", {r.frames} frames at {r.video_fps:g} fps" if kind == "video" else ""
        print(f"wrote {kind} {path}{extra}", flush=True)
