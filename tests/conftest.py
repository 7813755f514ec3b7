"""Shared fixtures: the test session's library cache and small physical libraries built once.

The energy-map cache of a test session (``$T42_CACHE_DIR``) is not the user's: it is
``.pytest_cache/t42/<hash of the t42_env and agents sources>`` in the repository
(``$T42_TEST_CACHE_DIR`` overrides it), shared by the xdist workers (a library one of them is
building, the others wait for: the cache's lock files) and kept across sessions. Its entries
are keyed by every parameter like the user's; the source hash in the path also retires them
whenever the physics or the agents change without a ``MODEL_VERSION`` bump, so a test never
loads a library an older code built. Older hash directories are removed at the session's start.
Tests that exercise the cache itself (corruption, locks, a first build) use their own
``tmp_path``.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from t42_env import EnergyMapLibrary, HandParams

REPO = Path(__file__).resolve().parents[1]
CACHED_SOURCES = ("t42_env", "agents")
"""The packages whose code decides what the session cache holds (libraries, task sets)."""


def _source_hash() -> str:
    h = hashlib.sha256()
    for package in CACHED_SOURCES:
        for f in sorted((REPO / package).rglob("*.py")):
            h.update(f.relative_to(REPO).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


@functools.cache
def session_cache_dir() -> Path:
    """The test session's energy-map cache (see the module)."""
    override = os.environ.get("T42_TEST_CACHE_DIR")
    root = Path(override) if override else REPO / ".pytest_cache" / "t42"
    return root / _source_hash()


def pytest_configure(config: pytest.Config) -> None:
    cache = session_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    if not hasattr(config, "workerinput"):  # the controller (or a run without xdist)
        for old in cache.parent.iterdir():
            if old.is_dir() and old != cache:
                shutil.rmtree(old, ignore_errors=True)
    # Set here, not in a fixture: session-scoped fixtures build libraries before any
    # function-scoped fixture runs, and must not build them into the user's cache.
    os.environ["T42_CACHE_DIR"] = str(cache)


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """No test reads or writes the user's real cache, nor leaves anything in the system temp
    dir: the energy-map cache is the session's (a test that changes it gets it back), and
    SB3's default log directory (an empty ``SB3-<date>`` per ``learn()`` otherwise) lives in
    pytest's base temporary directory."""
    monkeypatch.setenv("T42_CACHE_DIR", str(session_cache_dir()))
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path_factory.getbasetemp() / "sb3-logs"))


@pytest.fixture(scope="session")
def hand() -> HandParams:
    return HandParams.t42()


@pytest.fixture(scope="session")
def lib18_coarse() -> EnergyMapLibrary:
    """The identified hand's 18 mm library on a 2 mm grid, from the session cache (a few
    seconds to build)."""
    lib, _ = EnergyMapLibrary.cached(HandParams.t42(), 0.018, grid_spacing=0.002)
    return lib


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(20190520)
