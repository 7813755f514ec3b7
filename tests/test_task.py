"""T42Task: the task both envs take (sampling, reward terms, success) and the library checks."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from env_fixtures import RADIUS, bowl_library

import t42_env  # noqa: F401
from t42_env import HandParams
from t42_env.dynamics import EnergyFlowDynamics, FlowParams
from t42_env.env import T42CagingEnv
from t42_env.task import T42Task
from t42_env.vector_env import T42CagingVectorEnv


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


def test_a_passed_library_must_agree_with_radius_and_hand(bowl):
    T42CagingEnv(library=bowl, object_radius=RADIUS)  # agreeing: fine
    with pytest.raises(ValueError, match="does not match the library"):
        T42CagingEnv(library=bowl, object_radius=0.018)
    with pytest.raises(ValueError, match="does not match the library"):
        gym.make_vec("T42Caging-v0", num_envs=2, library=bowl, object_radius=0.022)
    T42CagingEnv(library=bowl, hand=bowl.hand)
    with pytest.raises(ValueError, match="hand does not match"):
        T42CagingEnv(library=bowl, hand=HandParams.t42_parallel_estimate())


def test_task_object_or_its_fields_not_both(bowl):
    task = T42Task(goal_tolerance=0.004, reward_type="dense")
    env = T42CagingEnv(library=bowl, task=task)
    assert env.task is task
    assert T42CagingEnv(library=bowl, goal_tolerance=0.004, reward_type="dense").task == task
    with pytest.raises(ValueError, match="either task= or its fields"):
        T42CagingEnv(library=bowl, task=task, goal_tolerance=0.005)
    with pytest.raises(ValueError, match="either params= or its fields"):
        T42CagingVectorEnv(2, library=bowl, params=FlowParams(), mobility=0.01)


@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_reward_is_the_sum_of_its_named_terms_in_info(bowl, reward_type):
    env = gym.make("T42Caging-v0", library=bowl, reward_type=reward_type, drop_penalty=2.0)
    venv = T42CagingVectorEnv(3, library=bowl, reward_type=reward_type, drop_penalty=2.0)
    env.reset(seed=4)
    venv.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(30):
        _, r, te, tr, info = env.step(int(rng.integers(100)))
        assert r == info["reward_goal"] + info["reward_drop"]
        assert info["reward_drop"] == (-2.0 if info["dropped"] else 0.0)
        _, vr, _, _, vinfo = venv.step(rng.integers(100, size=3))
        np.testing.assert_array_equal(vr, vinfo["reward_goal"] + vinfo["reward_drop"])
        if te or tr:
            env.reset()


def test_task_formulas_take_floats_and_arrays_alike():
    task = T42Task(goal_tolerance=0.003, drop_penalty=1.5)
    d = np.array([0.001, 0.002, 0.01])
    dropped = np.array([False, True, False])
    batched = task.reward(d, dropped)
    single = [task.reward(float(x), bool(y)) for x, y in zip(d, dropped, strict=True)]
    assert batched.tolist() == single == [1.0, -1.5, 0.0]
    assert task.is_success(0.002, True) and not task.is_success(0.002, False)
    np.testing.assert_array_equal(task.is_success(d, ~dropped), [True, False, False])
    for bad in ({"reward_type": "shaped"}, {"goal_tolerance": 0.0}, {"drop_penalty": -1.0}):
        with pytest.raises(ValueError):
            T42Task(**bad)


def test_injected_dynamics_is_the_backend(bowl):
    dyn = EnergyFlowDynamics(bowl, FlowParams(observation_noise=0.0))
    env = T42CagingEnv(library=bowl, dynamics=dyn)
    assert env.dynamics is dyn
    env.reset(seed=0)
    np.testing.assert_array_equal(dyn.true_position, dyn.position)
    with pytest.raises(ValueError, match="dynamics= is the backend itself"):
        T42CagingEnv(library=bowl, dynamics=dyn, backend="mujoco")


def test_the_single_envs_distance_is_the_vector_envs():
    from t42_env.task import goal_distance, point_distance

    rng = np.random.default_rng(5)
    a = rng.uniform(-0.05, 0.08, (5000, 2)).astype(np.float32)
    b = rng.uniform(-0.05, 0.08, (5000, 2)).astype(np.float32)
    batched = goal_distance(a, b)
    single = [point_distance(*p.tolist(), *q.tolist()) for p, q in zip(a, b, strict=True)]
    np.testing.assert_array_equal(batched, single)


def test_drawn_positions_are_placeable_in_the_open_hand(rng):
    """A start is a caged node jittered within its cell; near the open fingers' edge a jitter
    can leave the set where the object fits the open hand (no equilibrium exists there: the
    twin refuses such a start). The sampler never returns one. Its shortcut for interior
    nodes rests on ``placement_margin`` being a distance with the sign of ``placeable``."""
    from env_fixtures import real_library

    from t42_env.energy import placeable, placement_margin
    from t42_env.task import _nodes, sample_caged_position

    lib = real_library()
    p = np.column_stack([rng.uniform(-0.12, 0.12, 20000), rng.uniform(0.0, 0.14, 20000)])
    margin = placement_margin(lib.hand, lib.object_radius, p)
    fits = placeable(lib.hand, lib.object_radius, p)
    assert fits[margin > 1e-7].all() and not fits[margin < -1e-7].any()
    assert 0.05 < fits.mean() < 0.95
    # Lipschitz: moving by d changes the margin by at most d.
    step = rng.normal(size=p.shape) * 1e-3
    moved = placement_margin(lib.hand, lib.object_radius, p + step)
    assert np.all(np.abs(moved - margin) <= np.linalg.norm(step, axis=1) + 1e-12)
    table = _nodes(lib)
    edge = [n for n, c in zip(table.nodes, table.clear, strict=True) if not c]
    assert edge  # nodes whose jitter square reaches past the edge exist (the test bites)
    draws = np.array([sample_caged_position(lib, np.random.default_rng(s)) for s in range(3000)])
    assert placeable(lib.hand, lib.object_radius, draws).all()
