"""The local runner: the sweep's processes as subprocesses, at most ``--jobs`` at a time,
each in its own working directory (:mod:`harness.sweep.workdir`) with its own log."""

from __future__ import annotations

import shlex
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

from harness.sweep import workdir
from harness.sweep.jobs import Job, classify

Running = tuple[Job, "subprocess.Popen[bytes]", TextIO, float]


def _open_log(job: Job) -> TextIO:
    job.log.parent.mkdir(parents=True, exist_ok=True)
    fh = open(job.log, "a", buffering=1)  # noqa: SIM115 - closed by the caller
    stamp = time.strftime("%Y-%m-%d %H:%M:%S")
    fh.write(f"# sweep.py {stamp} {job.action}: {shlex.join(job.cmd)}\n")
    return fh


def _start(job: Job) -> Running:
    """Start ``job``'s process in its own working directory, its output into its log."""
    fh = _open_log(job)
    proc = subprocess.Popen(
        job.cmd,
        stdout=fh,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        cwd=workdir.enter(str(job.workdir)),
    )
    return job, proc, fh, time.monotonic()


def _finish(running: Running, root: Path) -> None:
    """Close the log, tidy the working directory and record the outcome of an ended job."""
    job, proc, fh, t0 = running
    fh.close()
    workdir.leave(str(job.workdir), str(job.home))
    classify(job, proc.returncode, time.monotonic() - t0, root)


def _stop(running: Sequence[Running], root: Path) -> None:
    """Terminate the running processes (kill those still there after 30 s), record them
    as interrupted."""
    for _job, proc, _fh, _ in running:
        proc.terminate()
    for entry in running:
        job, proc = entry[0], entry[1]
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        _finish(entry, root)
        for run in job.runs:
            run.note = "interrupted"


def run_local(
    jobs: Sequence[Job],
    n_parallel: int,
    root: Path,
    on_done: Callable[[Job], None],
    poll_s: float = 0.1,
) -> None:
    """Run ``jobs`` as subprocesses, at most ``n_parallel`` at a time.

    Each process writes to its own log file and runs in its own working directory;
    ``on_done`` is called as each one ends. On KeyboardInterrupt the running processes are
    terminated.
    """
    pending = list(jobs)
    running: list[Running] = []
    try:
        while pending or running:
            while pending and len(running) < n_parallel:
                running.append(_start(pending.pop(0)))
            still = []
            for entry in running:
                if entry[1].poll() is None:
                    still.append(entry)
                    continue
                _finish(entry, root)
                on_done(entry[0])
            running = still
            if running:
                time.sleep(poll_s)
    except KeyboardInterrupt:
        _stop(running, root)
        raise
