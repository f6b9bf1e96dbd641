"""The Ray runner: each of the sweep's processes as a Ray task that runs the same command as
a subprocess, in the process's own working directory (:mod:`harness.sweep.workdir`)."""

from __future__ import annotations

import os
import shlex
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from harness.sweep import workdir
from harness.sweep.jobs import Job, classify
from harness.sweep.workdir import enter, leave


def _make_ray_runner() -> Callable[..., tuple[int, float]]:
    """The function a Ray task runs; built in a closure so that Ray pickles it by value, with
    :mod:`harness.sweep.workdir`'s functions (workers need not import the harness)."""

    def run_subprocess(
        cmd: list[str], log: str, cwd: str, home: str, header: str
    ) -> tuple[int, float]:
        import os as _os
        import subprocess as _sp
        import time as _time

        _os.makedirs(_os.path.dirname(log), exist_ok=True)
        t0 = _time.monotonic()
        with open(log, "a", buffering=1) as fh:
            fh.write(header)
            proc = _sp.run(
                cmd,
                check=False,
                stdout=fh,
                stderr=_sp.STDOUT,
                stdin=_sp.DEVNULL,
                cwd=enter(cwd),
            )
        leave(cwd, home)
        return proc.returncode, _time.monotonic() - t0

    return run_subprocess


def _init(jobs: Sequence[Job], address: str | None) -> None:
    """``ray.init``: a local instance with ``os.cpu_count()`` CPUs (at least the largest
    ``--threads``), or the running cluster at ``address``."""
    import ray

    max_threads = max((j.threads for j in jobs), default=1)
    init_kwargs: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "ignore_reinit_error": True,
    }
    if address is None:
        init_kwargs["num_cpus"] = max(os.cpu_count() or 1, max_threads)
        init_kwargs["object_store_memory"] = 100 * 1024**2
    else:
        init_kwargs["address"] = address
    ray.init(**init_kwargs)


def _submit(jobs: Sequence[Job], gpus_per_run: float) -> dict[Any, tuple[Job, float]]:
    """One Ray task per job (``num_cpus`` its threads, no retries); their refs."""
    import ray

    ray.cloudpickle.register_pickle_by_value(workdir)
    remote = ray.remote(_make_ray_runner())
    refs = {}
    for job in jobs:
        opts: dict[str, Any] = {"num_cpus": job.threads, "max_retries": 0}
        if gpus_per_run:
            opts["num_gpus"] = gpus_per_run
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        header = f"# sweep.py {stamp} {job.action} (ray): {shlex.join(job.cmd)}\n"
        args = (job.cmd, str(job.log), str(job.workdir), str(job.home), header)
        refs[remote.options(**opts).remote(*args)] = (job, time.monotonic())
    return refs


def _collect(ref: Any, job: Job, t0: float, root: Path) -> None:
    """Record the outcome of a finished task; a lost worker is a failed run."""
    import ray

    try:
        rc, duration = ray.get(ref)
    except Exception as exc:  # noqa: BLE001 - a lost worker is a failed run
        classify(job, 1, time.monotonic() - t0, root)
        for run in job.runs:
            if run.failed:
                run.note = f"ray task error: {type(exc).__name__}: {exc}"[:300]
    else:
        classify(job, rc, duration, root)


def run_ray(
    jobs: Sequence[Job],
    root: Path,
    on_done: Callable[[Job], None],
    address: str | None = None,
    gpus_per_run: float = 0.0,
) -> None:
    """Submit each job as a Ray task running the same command as a subprocess.

    ``address`` ``None`` starts a local Ray instance with ``os.cpu_count()``
    CPUs (at least the largest ``--threads``); otherwise it connects to a
    running cluster (e.g. ``auto`` or ``ray://host:10001``). Each task asks
    for ``num_cpus`` = the run's threads and ``num_gpus`` = ``gpus_per_run``.
    A shared filesystem is assumed: ``root`` is an absolute path and the
    command is the same on every node.
    """
    import ray

    _init(jobs, address)
    try:
        refs = _submit(jobs, gpus_per_run)
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            job, t0 = refs.pop(done[0])
            _collect(done[0], job, t0, root)
            on_done(job)
    finally:
        ray.shutdown()
