"""Status lines on stderr for long work, so a user watching a minutes-long command sees what it
is doing (stdout stays for results: JSON, tables, paths)."""

from __future__ import annotations

import sys
import time


class Status:
    """One line on stderr per long step, with the seconds since this object was made;
    ``enabled=False`` makes it silent (``--no-progress``, ``--json``)."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, message: str) -> None:
        if self.enabled:
            print(f"[{time.perf_counter() - self.t0:5.0f} s] {message}", file=sys.stderr,
                  flush=True)
