"""``evaluate.py``'s evaluation of a saved run: its inputs checked before anything runs, the
scored episodes played exactly as training evaluates, the rendered ones
(:mod:`harness.filming`), ``eval_<weights>_<seed>[_stochastic][_rewind<K>].json`` beside
the run and, with ``--wandb``, all of it in the run's W&B run (:func:`log_to_wandb`)."""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from typing import Any

from harness.exits import EXIT_OK
from harness.filming import (
    Outputs,
    outputs_from_args,
    prepare_rendering,
    print_rendered,
    rendered_episodes,
    rendered_summary,
)
from harness.saved_run import (
    EvalError,
    config_from_json,
    load_policy,
    read_run_config,
    require,
    resolve_device,
    trained_step,
    wandb_id,
)

PROG = "evaluate.py"


def check_numbers(args: argparse.Namespace) -> None:
    """Ranges of the numeric options."""
    rendering = bool(args.video or args.filmstrip)
    require(args.episodes >= 0, f"--episodes must be >= 0, got {args.episodes}")
    require(args.episodes > 0 or rendering, "--episodes 0 needs --video or --filmstrip")
    require(args.rewind >= 0, f"--rewind must be >= 0, got {args.rewind}")
    require(args.rewind == 0 or 1 <= args.episodes <= 10, "--rewind needs --episodes 1..10")
    require(args.video_episodes >= 1, f"--video-episodes must be >= 1, got {args.video_episodes}")
    require(2 <= args.filmstrip_frames <= 32, "--filmstrip-frames must be in [2, 32]")
    require(args.max_steps is None or args.max_steps >= 1, "--max-steps must be >= 1")
    for flag, value in (("--width", args.width), ("--height", args.height)):
        require(16 <= value <= 4096 and value % 2 == 0, f"{flag} must be even, 16..4096")
    require(0 < args.fps <= 1000, f"--fps must be in (0, 1000], got {args.fps}")
    require(args.threads >= 1, f"--threads must be >= 1, got {args.threads}")
    from harness.config import SEED_MAX  # EnvPool's int32 seeds; the envs get seed + 1

    seed = args.seed
    require(seed is None or 0 <= seed <= SEED_MAX, f"--seed must be in [0, {SEED_MAX}]")


@dataclass
class Plan:
    """Checked inputs of one evaluation."""

    run_dir: str
    data: dict[str, Any]
    weights_path: str
    out: Outputs
    wandb_id: str | None = None
    """The W&B run to log into (``--wandb``)."""


def check_inputs(args: argparse.Namespace) -> Plan:
    """Every check that needs no network: numbers, the run, the weights file, the outputs."""
    check_numbers(args)
    run_dir = os.path.normpath(args.run_dir)
    data = read_run_config(run_dir)
    out = outputs_from_args(args)
    weights_path = os.path.join(run_dir, f"policy_{args.weights}.pt")
    run_id = _check_wandb(run_dir, data) if args.wandb else None
    _check_not_training(run_dir, args.weights)
    hint = " (written when the run finishes; --weights best exists from the first evaluation)"
    require(
        os.path.isfile(weights_path),
        f"no policy_{args.weights}.pt in {run_dir}" + (hint if args.weights == "final" else ""),
    )
    if args.episodes:
        from harness.io import check_writable

        try:
            check_writable(run_dir)
        except OSError as exc:
            raise EvalError(f"cannot write the eval JSON into {run_dir}: {exc.strerror}") from None
    return Plan(run_dir, data, weights_path, out, run_id)


def _check_wandb(run_dir: str, data: dict[str, Any]) -> str:
    """``--wandb``: wandb usable (:func:`harness.tracking.check_wandb`), the run not training
    (its W&B run would be open twice) and its W&B run's id known; returns the id."""
    from harness.exits import UsageError
    from harness.runlock import held_by
    from harness.tracking import check_wandb

    try:
        check_wandb("--wandb")
    except UsageError as exc:
        raise EvalError(str(exc)) from None
    holder = held_by(run_dir)
    require(
        holder is None,
        f"{run_dir} is training ({holder}): --wandb would reopen its W&B run beside the "
        "training's; evaluate without --wandb, or wait",
    )
    run_id = wandb_id(run_dir, data)
    require(run_id is not None, f"{run_dir} has no W&B run: train with --logger wandb")
    return run_id


def _check_not_training(run_dir: str, weights: str) -> None:
    """A run that another process is training (:mod:`harness.runlock`) is read only where
    that is safe: ``policy_best.pt``, written atomically, as it stands now (said in one
    line); ``policy_final.pt`` would be an earlier launch's, so it is refused."""
    from harness.runlock import held_by

    holder = held_by(run_dir)
    if holder is None:
        return
    require(
        weights == "best",
        f"{run_dir} is training ({holder}): its policy_final.pt is written when it finishes; "
        "evaluate --weights best now, or wait",
    )
    print(
        f"evaluate.py: {run_dir} is training ({holder}); reading policy_best.pt as it stands "
        "now (each write is atomic; a better evaluation replaces it)",
        flush=True,
    )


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


def eval_json_path(run_dir: str, weights: str, seed: int, stochastic: bool, rewind: int = 0) -> str:
    """``eval_<weights>_<seed>.json`` beside the run (``_stochastic`` for sampled actions,
    ``_rewind<K>`` for rewound test envs)."""
    suffix = ("_stochastic" if stochastic else "") + (f"_rewind{rewind}" if rewind else "")
    return os.path.join(run_dir, f"eval_{weights}_{seed}{suffix}.json")


def print_scored(run_dir: str, weights: str, cfg: Any, s: dict[str, Any], rule: str) -> None:
    """The scored episodes' line: mean return and length, the action rule, the test envs."""
    print(
        f"policy_{weights}.pt of {run_dir} ({cfg.task} {cfg.variant} seed {cfg.seed}): "
        f"return {s['return_mean']:.2f} ± {s['return_std']:.2f}, "
        f"length {s['length_mean']:.1f} ± {s['length_std']:.1f} over {len(s['returns'])} "
        f"episode(s) ({rule}; {s['env_backend']} test envs seeded {s['env_seed']})",
        flush=True,
    )


def _set_torch(threads: int) -> None:
    """Process-wide torch settings, as the engine sets them."""
    import torch

    torch.set_num_threads(threads)
    torch.distributions.Distribution.set_default_validate_args(False)


def evaluate(args: argparse.Namespace) -> int:
    """Check every input, then score and render; returns the exit code."""
    t0 = time.time()
    plan = check_inputs(args)
    backend = prepare_rendering() if plan.out.wanted else ""  # before mujoco is imported
    cfg = config_from_json(plan.data, plan.run_dir)
    seed = cfg.seed if args.seed is None else args.seed
    device = resolve_device(args.device)
    algo = load_policy(cfg, plan.weights_path, device, args.stochastic)
    _set_torch(args.threads)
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
    written: dict[str, Any] = {}
    if args.episodes:
        meta = dict(weights=args.weights, seed=seed, stochastic=args.stochastic, action=rule)
        meta.update(argv=args.argv)
        meta.update(device=str(device), threads=args.threads, wall_s=round(time.time() - t0, 3))
        written = write_report(plan.run_dir, cfg, plan.data, {**meta, **report})
    if plan.wandb_id:
        other_seed = None if seed == cfg.seed else seed
        tag = eval_tag(args.weights, other_seed, args.stochastic, args.rewind)
        log_to_wandb(plan, cfg, tag, written, report.get("rendered", {}))
    return EXIT_OK


WANDB_NUMBERS = ("return_mean", "return_std", "length_mean", "length_std", "episodes")
"""The eval JSON's numbers logged by ``--wandb`` (with ``trained_env_step`` where known)."""


def eval_tag(weights: str, seed: int | None, stochastic: bool, rewind: int) -> str:
    """The W&B key prefix of an evaluation, ``eval/<tag>/``: the weights, then ``_seed<N>``
    (``seed``: a ``--seed`` other than the run's), ``_stochastic``, ``_rewind<K>``."""
    tag = weights + (f"_seed{seed}" if seed is not None else "")
    return tag + ("_stochastic" if stochastic else "") + (f"_rewind{rewind}" if rewind else "")


def log_to_wandb(
    plan: Plan, cfg: Any, tag: str, written: dict[str, Any], rendered: dict[str, Any]
) -> None:
    """``--wandb``: the eval JSON's numbers (``written``), the video and the filmstrip
    (``rendered``) into the run's W&B run (:func:`harness.tracking.log_evaluation`), holding
    the run's lock meanwhile so that no training launch reopens it at the same time."""
    from harness import runlock
    from harness.io import json_object
    from harness.tracking import log_evaluation

    names = (*WANDB_NUMBERS, "trained_env_step")
    numbers = {k: written[k] for k in names if isinstance(written.get(k), (int, float))}
    media = {k: rendered[k] for k in ("video", "filmstrip") if k in rendered}
    try:
        with runlock.holding([plan.run_dir]):
            result = json_object(os.path.join(plan.run_dir, "result.json")) or {}
            diverged = result.get("status") == "diverged"  # W&B keeps it failed
            log_evaluation(cfg, plan.run_dir, str(plan.wandb_id), tag, numbers, media, diverged)
    except runlock.RunLocked as exc:
        raise EvalError(f"--wandb: {exc}") from None
    logged = ", ".join([*numbers, *media])
    print(f"logged eval/{tag}/ ({logged}) to W&B run {plan.wandb_id}", flush=True)


def write_report(
    run_dir: str, cfg: Any, data: dict[str, Any], report: dict[str, Any]
) -> dict[str, Any]:
    """``eval_<weights>_<seed>[_stochastic][_rewind<K>].json`` beside the run (atomic); returns
    what it holds."""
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
    return full
