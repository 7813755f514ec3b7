"""The one bad-input table (``benchmarks/bad_inputs.py``), case by case: each case, in a fresh
process, ends in a clear error or a correct result — no traceback, hang or kill, no damaged
cache file used silently — and leaves nothing behind (temporary files, locks, empty
directories, files of a refused run)."""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import session_cache_dir

pytestmark = [pytest.mark.subprocess, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
JOBS = 2
"""Cases run at once (the machine has 2 cores); under pytest-xdist each test runs its own."""
TIMEOUT = 600.0
"""s per case before it counts as a hang: only a bound for a regression, no timing check."""


def _load_table():
    spec = importlib.util.spec_from_file_location("bad_inputs",
                                                  ROOT / "benchmarks" / "bad_inputs.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["bad_inputs"] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


table = _load_table()


@pytest.fixture(scope="module")
def run(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
        ) -> Callable[[object], object]:
    """``run(case)`` → its ``Result``. The first call submits every selected case of this module
    to a pool of :data:`JOBS` processes at a time; the warm cases share the session's private
    cache (the one ``conftest`` gives every test), warmed once."""
    cache = session_cache_dir()
    work = tmp_path_factory.mktemp("bad-inputs")
    table.warm(cache)
    if os.environ.get("PYTEST_XDIST_WORKER"):
        yield lambda case: table.run_case(case, work, cache, TIMEOUT)
        return
    selected = [item.callspec.params["case"] for item in request.session.items
                if item.module is request.module and hasattr(item, "callspec")]
    with ThreadPoolExecutor(JOBS) as pool:
        futures: dict[str, Future] = {}

        def result(case: object) -> object:
            if not futures:
                futures.update({c.name: pool.submit(table.run_case, c, work, cache, TIMEOUT)
                                for c in selected})
            return futures[case.name].result()

        yield result
        for f in futures.values():
            f.cancel()


def test_case_names_are_unique():
    names = [c.name for c in table.CASES]
    assert len(set(names)) == len(names)


@pytest.mark.parametrize("case", table.CASES, ids=[c.name for c in table.CASES])
def test_bad_input_ends_clearly_and_leaves_nothing(case, run):
    result = run(case)
    assert result.outcome == "clear", result
    assert result.leftovers == [], result
