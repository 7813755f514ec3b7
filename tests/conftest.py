"""Shared fixtures: a private cache directory and small physical libraries built once."""

from __future__ import annotations

import numpy as np
import pytest

from t42_env import EnergyMapLibrary, HandParams


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """No test reads or writes the user's real cache, nor leaves anything in the system temp
    dir: the energy-map cache and SB3's default log directory (an empty ``SB3-<date>`` per
    ``learn()`` otherwise) live in pytest's base temporary directory."""
    base = tmp_path_factory.getbasetemp()
    monkeypatch.setenv("T42_CACHE_DIR", str(base / "t42-cache"))
    monkeypatch.setenv("SB3_LOGDIR", str(base / "sb3-logs"))


@pytest.fixture(scope="session")
def hand() -> HandParams:
    return HandParams.t42()


@pytest.fixture(scope="session")
def lib18_coarse(hand: HandParams) -> EnergyMapLibrary:
    """The 18 mm library on a 2 mm grid (about a second to build)."""
    return EnergyMapLibrary.build(hand, 0.018, grid_spacing=0.002)


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(20190520)
