"""``python -m experiments.warmup`` (run by the bootstrap) reaches every numba kernel that
Python code calls, so that no command compiles one on a fresh clone."""

from __future__ import annotations

import ast
import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.warmup import main

KERNEL_MODULES = ("t42_env.contact", "t42_env.dynamics", "t42_env.task", "agents.mdp",
                  "agents.servo_mdp")
"""The modules that define numba kernels (``@njit``)."""
REPO = Path(__file__).resolve().parents[1]


def _kernels_called_from_python(module: str) -> set[str]:
    """The module's kernels that one of its plain Python functions calls: the entry points
    (a kernel called only from other kernels is compiled into its caller)."""
    mod = importlib.import_module(module)
    from numba.core.dispatcher import Dispatcher

    kernels = {name for name, obj in vars(mod).items() if isinstance(obj, Dispatcher)}
    tree = ast.parse(Path(mod.__file__).read_text())
    called: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef) and node.name not in kernels:
            called |= {n.func.id for n in ast.walk(node) if isinstance(n, ast.Call)
                       and isinstance(n.func, ast.Name) and n.func.id in kernels}
    return called


@pytest.mark.slow
@pytest.mark.subprocess
def test_every_kernel_called_from_python_is_warmed_up():
    entry = {m: sorted(_kernels_called_from_python(m)) for m in KERNEL_MODULES}
    assert sum(map(len, entry.values())) >= 15  # the scan finds the kernels
    # A fresh interpreter (this one has compiled kernels of other tests): run the parts, then
    # list the entry kernels that have no compiled (or cache-loaded) signature.
    script = (
        "import importlib, json, sys\n"
        "from experiments.warmup import PARTS\n"
        "for part in PARTS.values(): part()\n"
        f"entry = {entry!r}\n"
        "cold = [f'{m}.{k}' for m, ks in entry.items() for k in ks\n"
        "        if not getattr(importlib.import_module(m), k).signatures]\n"
        "print(json.dumps(cold))\n")
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.splitlines()[-1]) == []


@pytest.mark.parametrize("argv", [["nope"], ["flow", "contacts"]])
def test_an_unknown_part_is_refused_before_any_work(argv, capsys):
    assert main(argv) == 2
    assert "unknown part" in capsys.readouterr().err
