"""The evaluation worlds (experiments/worlds.py): what a world's name turns into."""

from __future__ import annotations

import numpy as np
import pytest

from agents.evaluation import make_task_set
from experiments.report import load_library
from experiments.worlds import ROBUSTNESS_WORLDS, WORLDS, world_case
from t42_env.dynamics import DEFAULT_OBSERVATION_NOISE, DEFAULT_PROCESS_NOISE, start_actions


@pytest.fixture(scope="module")
def lib18():
    return load_library(18.0, 2.0)


def test_noise_world_doubles_both_noises(lib18):
    tasks = make_task_set(lib18, 4, seed=0, reachable=False)
    lib, same, kwargs = world_case("noise-x2", lib18, tasks)
    assert lib is lib18 and same is tasks
    assert kwargs == {"process_noise": 2 * DEFAULT_PROCESS_NOISE,
                      "observation_noise": 2 * DEFAULT_OBSERVATION_NOISE}
    assert set(ROBUSTNESS_WORLDS) <= set(WORLDS)


@pytest.mark.parametrize("world, offset", [("radius+2mm", 0.002), ("radius-2mm", -0.002)])
def test_radius_worlds_swap_the_object_and_keep_valid_tasks(lib18, world, offset):
    """The env gets the world object's library (same hand and grid); the tasks kept are exactly
    those whose start and goal that object can be caged at, in order, with their seeds."""
    tasks = make_task_set(lib18, 30, seed=1, reachable=False)
    lib, sub, kwargs = world_case(world, lib18, tasks)
    assert kwargs == {}
    assert lib.object_radius == pytest.approx(lib18.object_radius + offset)
    assert lib.hand == lib18.hand and lib.grid_spacing == lib18.grid_spacing
    ok = (start_actions(lib, tasks.starts) >= 0) & (start_actions(lib, tasks.goals) >= 0)
    assert 0 < len(sub) == int(ok.sum())
    np.testing.assert_array_equal(sub.starts, tasks.starts[ok])
    np.testing.assert_array_equal(sub.seeds, tasks.seeds[ok])
    assert sub.object_radius == lib.object_radius


def test_unknown_world_is_a_clear_error(lib18):
    tasks = make_task_set(lib18, 2, seed=0, reachable=False)
    with pytest.raises(ValueError, match="unknown world 'moon'"):
        world_case("moon", lib18, tasks)
