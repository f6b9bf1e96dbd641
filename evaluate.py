#!/usr/bin/env python
"""Re-evaluate a saved run and optionally render it (video, filmstrip).

    python evaluate.py experiments/Hopper-v4/beta_omt/seed_0
    python evaluate.py RUN --weights best --episodes 1 --filmstrip docs/hopper_filmstrip.png

The policy is rebuilt from the run's ``config.json`` by the training code itself
(``harness.policy.build_algorithm``: same registry, heads and action mapping) and the weights of
``policy_final.pt`` or ``policy_best.pt`` are loaded into it. ``python evaluate.py --help``
says which episodes are scored and which are rendered. Exit codes: 0 done, 2 bad input (one
line on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from harness.cli import OneLineParser
from harness.exits import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, TianshouVersionError
from harness.render import (
    gl_environ,
    pick_gl_backend,
    render_frames,
    spaced,
    write_filmstrip,
    write_video,
)

PROG = "evaluate.py"
VIDEO_EXTENSIONS = (".mp4", ".gif")
IDENTITY = {
    "task": str,
    "dist": str,
    "seed": int,
    "ablation": list,
    "hidden_sizes": list,
    "log_prob_jacobian": bool,
}
"""Fields of ``config.json`` without which the network and its action rule are unknown."""

EPILOG = """\
scored episodes (the printed return, eval_<weights>_<seed>.json):
  played exactly as the harness evaluates during training: Tianshou's collector runs
  --episodes episodes on min(episodes, 10) test environments built by harness.envs.make_envs
  (EnvPool when the run used it) seeded SEED+1, reset once, acting with the distribution mean
  (TanhNormal: tanh of the Gaussian mean). With the run's seed (the default) and --episodes
  equal to its --test-episodes this is bit for bit what the harness returns for these weights
  on freshly created test environments. A later evaluation of a run starts from environments
  that the earlier ones reset: --rewind K resets them first as K evaluations did
  (harness.envs.rewind_test_envs; needs --episodes 1..10, one episode per env; written to
  eval_<weights>_<seed>_rewind<K>.json). So the final weights with K = progress.csv's rows
  - 1 give its last row bit for bit, and the best weights with K = the best row's index (0
  for the first row) give that row. A resume on --reference-update, or by code older than
  result.json's inexact_resumes, started fresh test envs: K then counts the evaluations
  since that launch.
  --stochastic samples a ~ pi(.|s) instead (torch seeded with SEED) and writes
  eval_<weights>_<seed>_stochastic.json, so it never replaces the deterministic result.

rendered episodes (--video, --filmstrip):
  MuJoCo renders only through gymnasium, so these are played in a separate gymnasium env
  (gym.make(task, render_mode="rgb_array")), seeded like the harness's first gymnasium test
  env (SEED+1), with the same policy and action rule. EnvPool and gymnasium draw initial
  states from different generators (and EnvPool runs its own compiled-in MuJoCo), so these
  are not the scored episodes; their returns are printed and saved separately. The episode is
  simulated first; the frames are rendered afterwards from the recorded MuJoCo states.
  OpenGL backend: $MUJOCO_GL if set, else egl when an NVIDIA GPU is visible (osmesa if egl
  fails), else osmesa (needs the system library: apt-get install libosmesa6)."""


class EvalError(ValueError):
    """Bad input; reported as one line with exit code 2."""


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


# ----------------------------------------------------------------------------- command line


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False):  # no "(default: None)" after a flag or a path
            return action.help
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    """The CLI of ``evaluate.py``."""
    p = OneLineParser(
        prog=PROG,
        description="Re-evaluate a run of mujoco_sac.py; optionally write a video / filmstrip.",
        epilog=EPILOG,
        formatter_class=_Formatter,
    )
    a = p.add_argument
    a("run_dir", help="a run directory, e.g. experiments/Hopper-v4/beta_omt/seed_0")
    a("--weights", choices=("final", "best"), default="final", help="policy_<weights>.pt")
    a("--episodes", type=int, default=10, help="scored episodes (0: only render)")
    a("--seed", type=int, default=None, help="envs get SEED+1, torch SEED (default: run's)")
    a("--stochastic", action="store_true", help="sample from pi instead of its mean")
    a("--rewind", type=int, default=0, help="reset the test envs as K evaluations did first")
    a("--video", default=None, help="write the rendered episode(s) to this .mp4 or .gif")
    a("--video-episodes", type=int, default=1, help="episodes rendered into --video")
    a("--filmstrip", default=None, help="PNG of evenly spaced frames of the first episode")
    a("--filmstrip-frames", type=int, default=8, help="frames in --filmstrip")
    a("--max-steps", type=int, default=None, help="cap each rendered episode (not scored ones)")
    a("--width", type=int, default=320, help="rendered frame width (even)")
    a("--height", type=int, default=240, help="rendered frame height (even)")
    a("--fps", type=float, default=25.0, help="video frame rate; every k-th step, real time")
    a("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    a("--threads", type=int, default=1, help="torch threads")
    return p


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise EvalError(message)


def check_numbers(args: argparse.Namespace) -> None:
    """Ranges of the numeric options."""
    rendering = bool(args.video or args.filmstrip)
    _require(args.episodes >= 0, f"--episodes must be >= 0, got {args.episodes}")
    _require(args.episodes > 0 or rendering, "--episodes 0 needs --video or --filmstrip")
    _require(args.rewind >= 0, f"--rewind must be >= 0, got {args.rewind}")
    _require(args.rewind == 0 or 1 <= args.episodes <= 10, "--rewind needs --episodes 1..10")
    _require(args.video_episodes >= 1, f"--video-episodes must be >= 1, got {args.video_episodes}")
    _require(2 <= args.filmstrip_frames <= 32, "--filmstrip-frames must be in [2, 32]")
    _require(args.max_steps is None or args.max_steps >= 1, "--max-steps must be >= 1")
    for flag, value in (("--width", args.width), ("--height", args.height)):
        _require(16 <= value <= 4096 and value % 2 == 0, f"{flag} must be even, 16..4096")
    _require(0 < args.fps <= 1000, f"--fps must be in (0, 1000], got {args.fps}")
    _require(args.threads >= 1, f"--threads must be >= 1, got {args.threads}")
    from harness.config import SEED_MAX  # EnvPool's int32 seeds; the envs get seed + 1

    seed = args.seed
    _require(seed is None or 0 <= seed <= SEED_MAX, f"--seed must be in [0, {SEED_MAX}]")


def check_output(path: str, flag: str, extensions: Sequence[str]) -> str:
    """An output path with a valid extension whose directory can be written (created if
    needed); returns it absolute. Checked before any episode runs."""
    ext = os.path.splitext(path)[1].lower()
    _require(ext in extensions, f"{flag} must end in {' or '.join(extensions)}, got {path!r}")
    _require(not os.path.isdir(path), f"{flag} {path!r} is a directory")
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


# ----------------------------------------------------------------------------- the run


def read_run_config(run_dir: str) -> dict[str, Any]:
    """``config.json`` of a run directory, as a dict."""
    _require(os.path.isdir(run_dir), f"{run_dir!r} is not a directory")
    path = os.path.join(run_dir, "config.json")
    _require(os.path.isfile(path), f"{run_dir!r} is not a run directory (no config.json)")
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise EvalError(f"cannot read {path}: {exc}") from None
    _require(isinstance(data, dict), f"{path} is not a JSON object")
    return data


def _identity_problem(data: dict[str, Any]) -> str | None:
    """Why the identity fields of ``config.json`` cannot describe a network, or ``None``."""
    for key, kind in IDENTITY.items():
        if key not in data:
            return f"no {key!r}"
        value = data[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            return f"{key!r} is {value!r}, not a {kind.__name__}"
    if not all(isinstance(x, str) for x in data["ablation"]):
        return f"'ablation' is {data['ablation']!r}, not a list of names"
    sizes = data["hidden_sizes"]
    if not sizes or not all(isinstance(h, int) and not isinstance(h, bool) for h in sizes):
        return f"'hidden_sizes' is {sizes!r}, not a list of widths"
    return None


def config_from_json(data: dict[str, Any], run_dir: str) -> Any:
    """A validated :class:`harness.config.Config` from ``config.json``.

    Only keys that are fields of this version's ``Config`` are taken (runs of other versions
    carry other keys); missing identity fields or a failed ``validate`` mean the run is of a
    version whose config no longer parses here.
    """
    from harness.config import Config, UsageError, validate

    def refuse(why: str) -> EvalError:
        return EvalError(
            f"config.json of {run_dir} no longer parses ({why}); a run of another version?"
        )

    why = _identity_problem(data)
    if why:
        raise refuse(why)
    names = {f.name for f in dataclasses.fields(Config)}
    kwargs = {k: v for k, v in data.items() if k in names}
    overrides = {"device": "cpu", "resume": False, "overwrite": False}  # own --device
    kwargs.update({k: v for k, v in overrides.items() if k in names})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return validate(Config(**kwargs))
    except (UsageError, TypeError, ValueError) as exc:
        raise refuse(str(exc)) from None


def resolve_device(name: str) -> Any:
    """``auto``: CUDA when available, else CPU (the harness's rule)."""
    import torch

    from harness.config import resolve_device as harness_resolve

    try:
        device = harness_resolve(name)
    except RuntimeError:
        raise EvalError(f"invalid --device {name!r}") from None
    _require(device.type != "cuda" or torch.cuda.is_available(), f"--device {name}: no CUDA")
    return device


# ----------------------------------------------------------------------------- policy


def load_policy(cfg: Any, weights_path: str, device: Any, stochastic: bool) -> Any:
    """The run's SAC (built as in training) with the saved policy weights loaded."""
    from harness.envs import spaces_only
    from harness.policy import build_algorithm

    state = read_weights(weights_path, device)
    check_weights_config(state.get("config"), cfg, weights_path)
    algo = build_algorithm(cfg, spaces_only(cfg.task), device)
    try:
        algo.policy.load_state_dict(state["policy"])
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise EvalError(f"{weights_path} does not fit config.json's network: {first}") from None
    algo.policy.deterministic_eval = not stochastic
    return algo


def read_weights(path: str, device: Any) -> dict[str, Any]:
    """The dict ``Run.save_weights`` wrote: ``{"policy": state_dict, "config": dict}``."""
    import torch

    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means unreadable
        raise EvalError(f"unreadable weights file {path}: {type(exc).__name__}") from None
    ok = isinstance(state, dict) and isinstance(state.get("policy"), dict)
    _require(ok, f"{path} is not a weights file of mujoco_sac.py (no 'policy' state)")
    return state


def check_weights_config(saved: Any, cfg: Any, path: str) -> None:
    """The config stored in the weights file agrees with ``config.json`` on the network."""
    if not isinstance(saved, dict):
        return
    current = cfg.to_dict()
    for key in IDENTITY:
        if key in saved and saved[key] != current[key]:
            raise EvalError(
                f"{path} was saved with {key}={saved[key]!r}, config.json says {current[key]!r}"
            )


# ----------------------------------------------------------------------------- scored episodes


def scored_episodes(
    algo: Any, cfg: Any, seed: int, episodes: int, rewind: int = 0
) -> dict[str, Any]:
    """The harness's evaluation: ``evaluation_collector(algo.policy, envs.test)`` reset, then
    ``collect(n_episode=episodes)``, on freshly built, seeded test envs, first reset as
    ``rewind`` earlier evaluations reset them."""
    from harness.envs import make_envs, rewind_test_envs
    from harness.policy import evaluation_collector
    from harness.seeding import seed_everything

    seed_everything(seed)  # used only by --stochastic (a deterministic eval draws nothing)
    envs = make_envs(cfg.task, seed, min(episodes, 10), cfg.envpool)
    envs.train.close()
    try:
        rewind_test_envs(envs.test, episodes, rewind)  # episodes <= 10 when rewind > 0
        collector = evaluation_collector(algo.policy, envs.test)
        collector.reset(reset_stats=False)  # as Tianshou's trainer before each evaluation
        stats = collector.collect(n_episode=episodes)
    finally:
        envs.test.close()
    return {
        "return_mean": float(stats.returns_stat.mean),
        "return_std": float(stats.returns_stat.std),
        "length_mean": float(stats.lens_stat.mean),
        "length_std": float(stats.lens_stat.std),
        "returns": [float(r) for r in stats.returns],
        "lengths": [int(n) for n in stats.lens],
        "test_envs": min(episodes, 10),
        "rewind": rewind,
        "env_backend": envs.backend,
    }


# ----------------------------------------------------------------------------- rendering


def prepare_rendering() -> str:
    """Pick and check the OpenGL backend; must run before ``mujoco`` is imported."""
    backend, problem = pick_gl_backend(os.environ)
    _require(problem is None, str(problem))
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


# ----------------------------------------------------------------------------- report


def eval_json_path(run_dir: str, weights: str, seed: int, stochastic: bool, rewind: int = 0) -> str:
    """``eval_<weights>_<seed>.json`` beside the run (``_stochastic`` for sampled actions,
    ``_rewind<K>`` for rewound test envs)."""
    suffix = ("_stochastic" if stochastic else "") + (f"_rewind{rewind}" if rewind else "")
    return os.path.join(run_dir, f"eval_{weights}_{seed}{suffix}.json")


def trained_step(run_dir: str, weights: str) -> int | None:
    """The env step of the saved weights, from ``result.json`` when the run finished."""
    try:
        with open(os.path.join(run_dir, "result.json")) as fh:
            result = json.load(fh)
    except (OSError, ValueError):
        return None
    value = result.get("final_env_step" if weights == "final" else "best_env_step")
    return value if isinstance(value, int) else None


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


def print_scored(run_dir: str, weights: str, cfg: Any, s: dict[str, Any], rule: str) -> None:
    print(
        f"policy_{weights}.pt of {run_dir} ({cfg.task} {cfg.variant} seed {cfg.seed}): "
        f"return {s['return_mean']:.2f} ± {s['return_std']:.2f}, "
        f"length {s['length_mean']:.1f} ± {s['length_std']:.1f} over {len(s['returns'])} "
        f"episode(s) ({rule}; {s['env_backend']} test envs seeded {s['env_seed']})",
        flush=True,
    )


def print_rendered(r: Rendered, backend: str, seed: int) -> None:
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


# ----------------------------------------------------------------------------- main


@dataclass
class Plan:
    """Checked inputs of one evaluation."""

    run_dir: str
    data: dict[str, Any]
    weights_path: str
    out: Outputs


def check_inputs(args: argparse.Namespace) -> Plan:
    """Every check that needs no network: numbers, the run, the weights file, the outputs."""
    check_numbers(args)
    run_dir = os.path.normpath(args.run_dir)
    data = read_run_config(run_dir)
    out = outputs_from_args(args)
    weights_path = os.path.join(run_dir, f"policy_{args.weights}.pt")
    hint = " (written when the run finishes; --weights best exists from the first evaluation)"
    _require(
        os.path.isfile(weights_path),
        f"no policy_{args.weights}.pt in {run_dir}" + (hint if args.weights == "final" else ""),
    )
    if args.episodes:
        from harness.io import check_writable

        try:
            check_writable(run_dir)
        except OSError as exc:
            raise EvalError(f"cannot write the eval JSON into {run_dir}: {exc.strerror}") from None
    return Plan(run_dir, data, weights_path, out)


def evaluate(args: argparse.Namespace) -> int:
    """Check every input, then score and render; returns the exit code."""
    t0 = time.time()
    plan = check_inputs(args)
    backend = prepare_rendering() if plan.out.wanted else ""  # before mujoco is imported
    cfg = config_from_json(plan.data, plan.run_dir)
    seed = cfg.seed if args.seed is None else args.seed
    device = resolve_device(args.device)
    algo = load_policy(cfg, plan.weights_path, device, args.stochastic)
    import torch

    torch.set_num_threads(args.threads)  # process-wide settings, as the engine sets them
    torch.distributions.Distribution.set_default_validate_args(False)
    rule = "actions sampled from pi" if args.stochastic else "distribution mean"
    report: dict[str, Any] = {}
    if args.episodes:
        scored = scored_episodes(algo, cfg, seed, args.episodes, args.rewind)
        scored["env_seed"] = seed + 1
        print_scored(plan.run_dir, args.weights, cfg, scored, rule)
        report.update(scored)
    if plan.out.wanted:
        rendered = rendered_episodes(algo, cfg.task, seed, plan.out)
        print_rendered(rendered, backend, seed)
        report["rendered"] = rendered_summary(rendered, backend, plan.out)
    if args.episodes:
        meta = dict(weights=args.weights, seed=seed, stochastic=args.stochastic, action=rule)
        meta.update(argv=args.argv)
        meta.update(device=str(device), threads=args.threads, wall_s=round(time.time() - t0, 3))
        write_report(plan.run_dir, cfg, plan.data, {**meta, **report})
    return EXIT_OK


def write_report(run_dir: str, cfg: Any, data: dict[str, Any], report: dict[str, Any]) -> None:
    """``eval_<weights>_<seed>[_stochastic][_rewind<K>].json`` beside the run (atomic)."""
    from harness.io import write_json

    path = eval_json_path(
        run_dir, report["weights"], report["seed"], report["stochastic"], report["rewind"]
    )
    existed = os.path.exists(path)
    full = {
        "run_dir": run_dir,
        "task": cfg.task,
        "variant": cfg.variant,
        "run_seed": cfg.seed,
        "weights_file": f"policy_{report['weights']}.pt",
        "trained_env_step": trained_step(run_dir, report["weights"]),
        "episodes": len(report["returns"]),
        "trained_env_backend": data.get("env_backend"),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "command": [PROG, *report.pop("argv")],
        **report,
    }
    write_json(path, full)
    print(f"{'replaced' if existed else 'wrote'} {path}", flush=True)
    if data.get("env_backend") not in (None, full["env_backend"]):
        print(f"note: the run trained on {data['env_backend']} envs", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse and evaluate; bad input exits 2 with one line on stderr."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return evaluate(args)
    except EvalError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except FloatingPointError as exc:  # NonFiniteParameterError: NaN/inf distribution params
        print(f"{PROG}: error: the weights give {exc}", file=sys.stderr)
        return EXIT_USAGE
    except TianshouVersionError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
