"""One writer per run directory: an OS lock held for as long as a process owns the run.

Each run directory holds ``.lock``. A process that trains, resumes or overwrites the run takes
an exclusive ``fcntl.flock`` on it and writes its PID and host into it; the kernel drops the
lock when the process ends, however it ends (``kill -9`` included), so no stale lock survives
its holder. A second process that meets a held lock is refused (:class:`RunLocked`, exit 2 in
every CLI) and writes nothing. A group takes every member's lock before it writes anything,
or none.

Where ``flock`` does not work (some network filesystems answer ``ENOLCK`` or
``EOPNOTSUPP``), the lock is the file's existence instead: created with ``O_EXCL`` and holding
the holder's host and PID. Such a lock is stale, and taken over, when its host is this host and
its PID is no longer alive; a lock of another host is never taken over (delete ``.lock`` by
hand once that host's process is gone). See ``docs/sweep.md``.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

LOCK = ".lock"
_NO_FLOCK = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS)


class RunLocked(RuntimeError):
    """A run directory is owned by another process."""


@dataclass
class _Held:
    path: str
    fd: int | None  # None: a lock by existence (no flock on this filesystem)


def _holder(path: str) -> str:
    try:
        with open(path) as fh:
            text = fh.read().strip()
    except OSError:
        text = ""
    return text or "unknown process"


def _message(run_dir: str, path: str) -> str:
    return (
        f"run {run_dir} is in use by {_holder(path)}; wait for it to end, or stop it "
        "(its lock dies with it)"
    )


def _stamp() -> str:
    return f"pid {os.getpid()} on host {socket.gethostname()}"


def _take(run_dir: str) -> _Held:
    """Lock ``run_dir`` (which exists) or raise :class:`RunLocked`."""
    path = os.path.join(run_dir, LOCK)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise RunLocked(_message(run_dir, path)) from None
    except OSError as exc:
        os.close(fd)
        if exc.errno in _NO_FLOCK:
            return _take_by_existence(run_dir, path)
        raise
    os.ftruncate(fd, 0)
    os.write(fd, _stamp().encode())
    os.fsync(fd)
    return _Held(path, fd)


def _take_by_existence(run_dir: str, path: str) -> _Held:
    os.unlink(path)  # the empty file _take just made (flock failed on it)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            if not _stale(path):
                raise RunLocked(_message(run_dir, path)) from None
            os.unlink(path)
            continue
        os.write(fd, _stamp().encode())
        os.close(fd)
        return _Held(path, None)
    raise RunLocked(_message(run_dir, path))


def _stale(path: str) -> bool:
    """A lock by existence whose holder, on this host, is gone."""
    words = _holder(path).split()
    if len(words) != 5 or words[0] != "pid" or words[3] != socket.gethostname():
        return False
    try:
        os.kill(int(words[1]), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, ValueError):
        return False
    return False


def _release(held: _Held) -> None:
    if held.fd is None:
        if os.path.exists(held.path):
            os.unlink(held.path)
        return
    os.close(held.fd)  # closing the descriptor drops the flock


def acquire(run_dirs: Sequence[str]) -> list[_Held]:
    """Lock every directory of ``run_dirs`` or none: the held locks, or :class:`RunLocked`
    naming the first one in use. Existing directories are tried first, so a refused group
    creates no directory."""
    order = sorted(run_dirs, key=lambda d: not os.path.isdir(d))
    held: list[_Held] = []
    made: list[str] = []
    try:
        for run_dir in order:
            if not os.path.isdir(run_dir):
                os.makedirs(run_dir)
                made.append(run_dir)
            held.append(_take(run_dir))
    except BaseException:
        for h in held:
            _release(h)
        for run_dir in made:
            for name in os.listdir(run_dir):
                os.unlink(os.path.join(run_dir, name))
            os.rmdir(run_dir)
        raise
    return held


def release(held: Sequence[_Held]) -> None:
    """Drop the locks :func:`acquire` took."""
    for h in held:
        _release(h)


@contextmanager
def holding(run_dirs: Sequence[str]) -> Iterator[None]:
    """Hold the locks of ``run_dirs`` for the body (:func:`acquire`)."""
    held = acquire(run_dirs)
    try:
        yield
    finally:
        release(held)


def held_by(run_dir: str) -> str | None:
    """Who holds ``run_dir``'s lock (``pid N on host H``), or ``None`` if nobody does. Only
    looks: it creates nothing and holds nothing afterwards."""
    path = os.path.join(run_dir, LOCK)
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _holder(path)
    except OSError as exc:
        if exc.errno in _NO_FLOCK:
            return None if _stale(path) else _holder(path)
        raise
    finally:
        os.close(fd)
    return None


def in_use(run_dir: str) -> str | None:
    """The refusal's text where another process holds ``run_dir``, else ``None``."""
    holder = held_by(run_dir)
    return None if holder is None else _message(run_dir, os.path.join(run_dir, LOCK))
