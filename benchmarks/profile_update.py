#!/usr/bin/env python
"""Where one engine update's time goes: ``torch.profiler`` over ``GroupedSAC.update``.

    python benchmarks/profile_update.py                  # K = 1 and 5, beta_omt, Hopper, 256x256
    python benchmarks/profile_update.py --ks 1 --dist tanh_normal --updates 100
    python benchmarks/profile_update.py --precision bf16   # where bf16 pays (--precision bf16)

Builds the engine as ``mujoco_sac.py --seeds`` does (``--warmup`` uniform-random steps per
member), gathers one mini-batch per member and profiles ``--updates`` updates on it after 20
untimed ones (one torch thread). Prints, per K, the machine line and a Markdown table of the
operators with the most self CPU time per update, the share of the matrix products (``bmm``,
``baddbmm``, ``mm``, ``addmm``), the time outside them, and the operators per update
(``aten::`` operators called from Python or from autograd's backward, not those inside
another). The profiler adds its own cost per operator, so the shares matter more than the
milliseconds; ``benchmarks/throughput.py`` gives the speed.

    python benchmarks/profile_update.py --timer dispatch --updates 10 --rows 25

``--timer dispatch`` times instead every kernel call below autograd by wall clock (the
products listed by operand shapes) and the update's wall time without the timer beside it.
``--timer step`` times whole env steps of the engine (``Engine.step``) by wall clock, split
into the update, the mini-batch gathering, the collection forward and the env steps.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import torch  # noqa: E402

import harness  # noqa: E402,F401

PRODUCTS = ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm")


def top_level_ops(events: Any) -> int:
    """Operators called from Python or autograd: ``aten::`` events not inside another."""
    return sum(
        e.name.startswith("aten::")
        and not (e.cpu_parent is not None and e.cpu_parent.name.startswith("aten::"))
        for e in events
    )


def _started_engine(k: int, dist: str, warmup: int, precision: str, logdir: str) -> Any:
    """An engine of K members as ``mujoco_sac.py --seeds --precision`` builds it, after its
    ``--warmup`` uniform steps each, logging into ``logdir``."""
    from benchmarks.variants import Settings, Variant, config_for
    from harness.engine import Engine

    variant = Variant(dist, "engine", base=dist, dist=dist, members=k, precision=precision)
    engine = Engine(config_for(variant, Settings(warmup=warmup), logdir), list(range(k)))
    engine.start()
    return engine


def _group_and_batch(
    k: int, dist: str, warmup: int, precision: str = "fp32"
) -> tuple[Any, Any, Any]:
    """A started engine's group (:func:`_started_engine`), one mini-batch per member and the
    temporary log directory."""
    from benchmarks.variants import Settings
    from harness.batches import gather_batch

    logdir = tempfile.TemporaryDirectory()
    engine = _started_engine(k, dist, warmup, precision, logdir.name)
    buffers = [run.buffer for run in engine.runs]
    indices = [b.sample_indices(Settings().batch_size) for b in buffers]
    return engine.group, gather_batch(buffers, indices, engine.device), logdir


def profile_table(
    k: int, dist: str, updates: int, warmup: int, rows: int, precision: str = "fp32"
) -> str:
    """The Markdown table of one K (``torch.profiler``)."""
    from torch.profiler import ProfilerActivity, profile

    group, batch, logdir = _group_and_batch(k, dist, warmup, precision)
    with logdir:
        for _ in range(20):
            group.update(batch)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(updates):
                group.update(batch)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events) / updates / 1e3
    products = sum(e.self_cpu_time_total for e in events if e.key in PRODUCTS) / updates / 1e3
    out = [
        f"K = {k}, {dist}, {precision}: {top_level_ops(prof.events()) / updates:.0f} operators "
        "per update; "
        f"{total:.2f} ms self CPU per update under the profiler, of which matrix products "
        f"{products:.2f} ms ({products / total:.0%}) and {total - products:.2f} ms outside them",
        "",
        "| operator | ms per update | share | calls per update |",
        "| --- | ---: | ---: | ---: |",
    ]
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:rows]:
        ms = e.self_cpu_time_total / updates / 1e3
        out.append(f"| `{e.key}` | {ms:.3f} | {ms / total:.1%} | {e.count / updates:.0f} |")
    return "\n".join(out)


def dispatch_table(
    k: int, dist: str, updates: int, warmup: int, rows: int, precision: str = "fp32"
) -> str:
    """The Markdown table of one K by wall clock per ATen call (``--timer dispatch``): a
    ``TorchDispatchMode`` times every kernel call below autograd (backward ones included), and
    the products are listed by operand shapes. Cheaper per call than the profiler; the update's
    wall time without the mode is measured beside it."""
    import time
    from collections import defaultdict

    from torch.utils._python_dispatch import TorchDispatchMode

    seconds: dict[str, float] = defaultdict(float)
    calls: dict[str, int] = defaultdict(int)

    class Timer(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # noqa: ANN001
            t0 = time.perf_counter()
            out = func(*args, **(kwargs or {}))
            key = func._schema.name  # "aten::bmm"
            if key in PRODUCTS:
                key += " " + " x ".join(
                    str(list(a.shape)) for a in args if isinstance(a, torch.Tensor)
                )
            seconds[key] += time.perf_counter() - t0
            calls[key] += 1
            return out

    group, batch, logdir = _group_and_batch(k, dist, warmup, precision)
    with logdir:
        for _ in range(20):
            group.update(batch)
        with Timer():
            for _ in range(updates):
                group.update(batch)
        t0 = time.perf_counter()
        for _ in range(updates):
            group.update(batch)
        wall = (time.perf_counter() - t0) / updates * 1e3
    ms = {key: v / updates * 1e3 for key, v in seconds.items()}
    total = sum(ms.values())
    products = sum(v for key, v in ms.items() if key.split()[0] in PRODUCTS)
    out = [
        f"K = {k}, {dist}, {precision}: {wall:.2f} ms per update (wall, no timer); under the "
        "timer "
        f"{sum(calls.values()) / updates:.0f} kernel calls, {total:.2f} ms, of which matrix "
        f"products {products:.2f} ms ({products / total:.0%}) and {total - products:.2f} ms "
        "outside them",
        "",
        "| kernel | ms per update | share | calls per update |",
        "| --- | ---: | ---: | ---: |",
    ]
    for key in sorted(ms, key=lambda key: -ms[key])[:rows]:
        out.append(
            f"| `{key}` | {ms[key]:.3f} | {ms[key] / total:.1%} | {calls[key] / updates:.0f} |"
        )
    return "\n".join(out)


def step_table(
    k: int, dist: str, updates: int, warmup: int, rows: int, precision: str = "fp32"
) -> str:
    """One env step of the whole engine split by wall clock (``--timer step``): the
    collection forward and sampling (``Engine._actions``), the env steps and buffer writes
    (``Engine._collect``), the mini-batch gathering and bookkeeping of ``Engine._update``
    and the update itself (``GroupedSAC.update``), over ``updates`` steps after 50 untimed
    ones. ``rows`` is unused (the table has its five rows)."""
    import time
    from collections import defaultdict

    seconds: dict[str, float] = defaultdict(float)

    def timed(name: str, fn: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds[name] += time.perf_counter() - t0

        return wrapper

    with tempfile.TemporaryDirectory() as logdir:
        engine = _started_engine(k, dist, warmup, precision, logdir)
        for run in engine.runs:
            run.log.open(None)
        for name in ("_actions", "_collect", "_update"):
            setattr(engine, name, timed(name, getattr(engine, name)))
        engine.group.update = timed("update", engine.group.update)  # type: ignore[method-assign]
        for _ in range(50):
            engine.step()
        seconds.clear()
        t0 = time.perf_counter()
        for _ in range(updates):
            engine.step()
        wall = (time.perf_counter() - t0) / updates * 1e3
        for run in engine.runs:
            run.log.close()
    ms = {key: v / updates * 1e3 for key, v in seconds.items()}
    parts = {
        "`GroupedSAC.update`": ms["update"],
        "gathering, bookkeeping (`Engine._update` less the update)": ms["_update"] - ms["update"],
        "collection forward and sampling (`Engine._actions`)": ms["_actions"],
        "env steps, buffer writes (`Engine._collect`)": ms["_collect"],
    }
    parts["the rest of `Engine.step`"] = wall - sum(parts.values())
    out = [
        f"K = {k}, {dist}, {precision}: {wall:.2f} ms per env step of the group (wall)",
        "",
        "| part | ms per step | share |",
        "| --- | ---: | ---: |",
    ]
    out += [f"| {name} | {v:.3f} | {v / wall:.1%} |" for name, v in parts.items()]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    from benchmarks.variants import machine_line
    from harness.machine import machine_facts

    p = argparse.ArgumentParser(prog="profile_update.py", description=__doc__.split("\n")[0])
    p.add_argument("--ks", type=int, nargs="+", default=[1, 5])
    p.add_argument("--dist", default="beta_omt")
    p.add_argument("--updates", type=int, default=50)
    p.add_argument("--warmup", type=int, default=2000)
    p.add_argument("--rows", type=int, default=15)
    p.add_argument(
        "--timer",
        choices=("profiler", "dispatch", "step"),
        default="profiler",
        help="torch.profiler (operator counts), wall time per kernel call by dispatch, or "
        "a whole env step split into update, gathering, collection forward and env steps",
    )
    p.add_argument(
        "--precision",
        choices=("fp32", "bf16"),
        default="fp32",
        help="the update's hidden layers (bf16 only where mujoco_sac.py allows it)",
    )
    ns = p.parse_args(argv)
    torch.set_num_threads(1)
    if ns.precision == "bf16":
        from harness.machine import PrecisionError, resolve_precision

        try:
            resolve_precision("bf16", torch.device("cpu"), 1)
        except PrecisionError as exc:
            print(f"profile_update.py: {exc}", file=sys.stderr)
            return 2
    print(machine_line(machine_facts("cpu", 1)), "\n")
    for k in ns.ks:
        table = {"profiler": profile_table, "dispatch": dispatch_table, "step": step_table}[
            ns.timer
        ]
        print(table(k, ns.dist, ns.updates, ns.warmup, ns.rows, ns.precision), "\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
