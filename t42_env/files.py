"""Writing files without leaving anything behind: atomic replacement, stale temporaries, a lock.

:func:`atomic_write` is how every result file of the project is written (the energy-map cache,
the hardware calibration): into ``NAME.tmpPID`` next to the target, then renamed over it, and
the temporary file removed if anything fails or is interrupted. A writer killed outright
(SIGKILL, power loss) still leaves its ``NAME.tmpPID``; :func:`sweep_stale_temporaries` removes
those whose PID is no longer running. :func:`exclusive_lock` serialises builders of one file.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable, Iterator
from pathlib import Path

TMP_MARK = ".tmp"
"""A temporary file is ``NAME + TMP_MARK + PID``."""


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it over ``path``, on any
    failure (an exception, Ctrl-C) remove it and re-raise. The directory must exist."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}{TMP_MARK}{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def sweep_stale_temporaries(directory: str | os.PathLike[str], pattern: str = "*") -> list[Path]:
    """Remove the temporary files (``pattern + TMP_MARK + PID``) in ``directory`` whose writer
    is no longer running; returns what was removed. Files of live writers stay."""
    removed = []
    for tmp in Path(directory).glob(f"{pattern}{TMP_MARK}*"):
        pid = tmp.name.rsplit(TMP_MARK, 1)[1]
        if pid.isdigit() and not pid_alive(int(pid)):
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed.append(tmp)
    return removed


def pid_alive(pid: int) -> bool:
    """Whether a process with this PID is running (on this machine)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def file_id(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(inode, mtime in ns) of ``path``, ``None`` if it does not exist: tells a replaced file."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns


@contextlib.contextmanager
def exclusive_lock(lock_path: str | os.PathLike[str], *,
                   on_wait: Callable[[], None] | None = None) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``lock_path`` (created with its directory if needed);
    another holder makes this wait, after calling ``on_wait()`` once if given. Raises
    ``OSError`` if the lock file cannot be created (e.g. the directory is not writable)."""
    lock_path = Path(lock_path)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if on_wait is not None:
                on_wait()
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock
