"""A saved run rebuilt for ``evaluate.py``: its ``config.json`` as a :class:`Config`, its
policy weights loaded into the SAC the training code builds, the env step they were saved at,
the id of its W&B run.

Every refusal is an :class:`EvalError`: bad input, reported as one line with exit code 2.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from typing import Any

IDENTITY = {
    "task": str,
    "dist": str,
    "seed": int,
    "ablation": list,
    "hidden_sizes": list,
    "log_prob_jacobian": bool,
}
"""Fields of ``config.json`` without which the network and its action rule are unknown."""


class EvalError(ValueError):
    """Bad input; reported as one line with exit code 2."""


def require(cond: bool, message: str) -> None:
    """Raise :class:`EvalError` with ``message`` unless ``cond``."""
    if not cond:
        raise EvalError(message)


def read_run_config(run_dir: str) -> dict[str, Any]:
    """``config.json`` of a run directory, as a dict."""
    require(os.path.isdir(run_dir), f"{run_dir!r} is not a directory")
    path = os.path.join(run_dir, "config.json")
    require(os.path.isfile(path), f"{run_dir!r} is not a run directory (no config.json)")
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise EvalError(f"cannot read {path}: {exc}") from None
    require(isinstance(data, dict), f"{path} is not a JSON object")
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
    from harness.config import Config, validate
    from harness.exits import UsageError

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

    from harness.resources import resolve_device as harness_resolve

    try:
        device = harness_resolve(name)
    except RuntimeError:
        raise EvalError(f"invalid --device {name!r}") from None
    require(device.type != "cuda" or torch.cuda.is_available(), f"--device {name}: no CUDA")
    return device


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
    require(ok, f"{path} is not a weights file of mujoco_sac.py (no 'policy' state)")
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


def _result(run_dir: str) -> dict[str, Any]:
    """``result.json`` of a finished run; ``{}`` where there is none or it is unreadable."""
    from harness.io import json_object

    return json_object(os.path.join(run_dir, "result.json")) or {}


def wandb_id(run_dir: str, data: dict[str, Any]) -> str | None:
    """The id of the run's W&B run (``--logger wandb``): ``result.json``'s ``wandb_id`` once
    it finished, else that of its member in the group's ``checkpoint.pt`` (in the directory
    of ``config.json``'s first seed); ``None`` where neither names one."""
    found = _result(run_dir).get("wandb_id")
    if isinstance(found, str) and found:
        return found
    from harness.checkpoint import CheckpointError, load
    from harness.io import CHECKPOINT

    seed, group = data.get("seed"), data.get("group") or [data.get("seed")]
    if not isinstance(seed, int) or not isinstance(group, list) or not group:
        return None  # a malformed config.json: refused later, by config_from_json
    path = os.path.join(os.path.dirname(os.path.abspath(run_dir)), f"seed_{group[0]}", CHECKPOINT)
    if not os.path.exists(path):
        return None
    try:
        members = load(path).get("members", [])
    except CheckpointError:
        return None
    ids = [m.get("wandb_id") for m in members if m.get("seed") == seed]
    return ids[0] if ids and isinstance(ids[0], str) else None


def trained_step(run_dir: str, weights: str) -> int | None:
    """The env step of the saved weights, from ``result.json`` when the run finished."""
    value = _result(run_dir).get("final_env_step" if weights == "final" else "best_env_step")
    return value if isinstance(value, int) else None
