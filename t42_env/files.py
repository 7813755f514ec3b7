"""Writing files without leaving anything behind: atomic replacement, stale temporaries, a lock.

:func:`atomic_write` is how every result file of the project is written (the energy-map cache,
the hardware calibration): into ``NAME.tmpPID`` next to the target, then renamed over it, and
the temporary file removed if anything fails or is interrupted. A writer killed outright
(SIGKILL, power loss) still leaves its ``NAME.tmpPID``; :func:`sweep_stale_temporaries` removes
those whose PID is no longer running. :func:`exclusive_lock` serialises builders of one file
and removes its lock file when done.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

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
    ``OSError`` if the lock file cannot be created (e.g. the directory is not writable).

    The holder removes the lock file when it is done, so none is left behind (a build that
    succeeded or was refused alike). A waiter that then gets the lock of the removed file sees
    that the path no longer names its file and locks the path anew: at most one holder of a
    path at a time."""
    lock_path = Path(lock_path)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    waited = False
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if on_wait is not None and not waited:
                    on_wait()
                waited = True
                fcntl.flock(fd, fcntl.LOCK_EX)
            if _same_file(fd, lock_path):
                break
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)  # its holder removed it while we waited: lock the path again
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            lock_path.unlink()
        os.close(fd)  # releases the lock


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the open file ``fd``."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


def array_checksum(*arrays: Any) -> str:
    """SHA-256 over the raw bytes of ``arrays`` (C order), in the order given."""
    import numpy as np

    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def json_checksum(payload: Any) -> str:
    """SHA-256 of ``payload``'s canonical JSON (sorted keys; floats as Python writes them,
    which read back to the same float)."""
    text = json.dumps(payload, sort_keys=True, allow_nan=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def seal(key: str, payload: Any) -> dict[str, Any]:
    """``payload`` wrapped with the ``key`` it was computed for and its checksum: the form every
    JSON cache file is stored in (:func:`unseal` reads it back). The checksum is of the payload
    as JSON reads it back (tuples as lists, keys as strings)."""
    payload = json.loads(json.dumps(payload, allow_nan=True))
    return {"key": key, "checksum": json_checksum(payload), "payload": payload}


def unseal(document: Any, key: str) -> Any:
    """The payload of a :func:`seal`-ed ``document``; ``ValueError`` saying why if it is not
    one, was stored for another key, or fails its checksum (edited or damaged)."""
    if not (isinstance(document, dict) and set(document) == {"key", "checksum", "payload"}):
        raise ValueError("not a checksummed cache file")
    if document["key"] != key:
        raise ValueError(f"stored for key {str(document['key'])[:16]!r}, not {key[:16]!r}")
    if json_checksum(document["payload"]) != document["checksum"]:
        raise ValueError("fails its checksum (edited or damaged)")
    return document["payload"]
