"""Where and when a result was measured: the commit, the machine and the date, stamped on every
generated record (``docs/results/`` by ``t42 report --publish``, ``docs/benchmarks.md``), so
that a number in the documentation names the code and the conditions that produced it."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
"""The repository this package runs from (an editable install: the git work tree)."""


def git_commit(repo: Path = REPO) -> dict[str, Any]:
    """``{"commit": short hash, "dirty": uncommitted changes to tracked files}``, or
    ``{"commit": None}`` outside a git work tree (an installed package)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """The machine: CPU model, cores, memory (GB), OS, Python."""
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    except (ValueError, OSError, AttributeError):
        memory = None
    return {"cpu": _cpu_model(), "cores": os.cpu_count(),
            "memory_gb": None if memory is None else round(memory, 1),
            "os": f"{platform.system()} {platform.release()}",
            "python": platform.python_version()}


def stamp(**extra: Any) -> dict[str, Any]:
    """Commit, machine, UTC date and the 1/5/15-minute load averages now, plus ``extra``."""
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {**git_commit(), "date": datetime.datetime.now(datetime.UTC).isoformat(
        timespec="seconds"), "machine": machine(), "load_average": load, **extra}


def stamp_text(s: dict[str, Any]) -> str:
    """One line for a Markdown header: commit, date, machine, load."""
    commit = s.get("commit") or "no git commit"
    if s.get("dirty"):
        commit += " (with uncommitted changes)"
    m = s.get("machine", {})
    load = s.get("load_average")
    load_text = "" if not load else f", load {load[0]:g} / {load[1]:g} / {load[2]:g}"
    return (f"commit `{commit}`, {s.get('date', '?')}, {m.get('cores', '?')} × "
            f"{m.get('cpu', '?')}, {m.get('memory_gb', '?')} GB{load_text}")
