#!/usr/bin/env python
"""Re-evaluate a saved run and optionally render it (video, filmstrip).

    python evaluate.py experiments/Hopper-v4/beta_omt/seed_0
    python evaluate.py RUN --weights best --episodes 1 --filmstrip docs/hopper_filmstrip.png
    python evaluate.py RUN --video hopper.mp4 --wandb   # also into the run's W&B run

The policy is rebuilt from the run's ``config.json`` by the training code itself
(``harness.policy.build_algorithm``: same registry, heads and action mapping) and the weights of
``policy_final.pt`` or ``policy_best.pt`` are loaded into it. ``python evaluate.py --help``
says which episodes are scored and which are rendered. Exit codes: 0 done, 2 bad input (one
line on stderr).

The logic lives in :mod:`harness.evaluation` (checks, scored episodes, the JSON),
:mod:`harness.saved_run` (config and weights) and :mod:`harness.filming` (rendered episodes).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from harness.cli import OneLineParser
from harness.evaluation import PROG, evaluate
from harness.exits import EXIT_INTERRUPTED, EXIT_USAGE, TianshouVersionError, UsageError
from harness.saved_run import EvalError, config_from_json, load_policy, read_run_config

__all__ = ["build_parser", "config_from_json", "load_policy", "main", "read_run_config"]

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
  fails), else osmesa (needs the system library: apt-get install libosmesa6).

Weights & Biases (--wandb):
  reopens the W&B run that --logger wandb trained (its id from result.json, or from the
  checkpoint of an unfinished run; WANDB_MODE=offline needs no network) and logs the scored
  numbers as eval/<weights>/return_mean, return_std, length_mean, length_std, episodes,
  trained_env_step (<weights> gets _seed<N>, _stochastic, _rewind<K> as they apply), the
  video as eval/<weights>/video and the filmstrip as eval/<weights>/filmstrip; the run's
  summary status stays the training's. Refused (exit 2) without wandb, online without an API
  key, for a run trained without W&B and for a run that is training."""


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in the help, the epilog as written."""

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
    a("--wandb", action="store_true", help="also log all of it into the run's W&B run (below)")
    return p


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
    except (TianshouVersionError, UsageError) as exc:  # UsageError: W&B failed to reopen
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
