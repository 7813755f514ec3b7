"""Policies (agents/policies.py): predict shapes, the greedy rule, the graph policy on a
synthetic library with a known field."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from agent_fields import CENTRES, XS, YS, bowls, plus_x

import t42_env  # noqa: F401
from agents.graph import angle_between
from agents.policies import (
    GraphPlannerPolicy,
    GreedyGradientPolicy,
    RandomPolicy,
    aligned_actions,
    split_observation,
)
from t42_env.maps import EnergyMapLibrary


@pytest.fixture(scope="module")
def lib() -> EnergyMapLibrary:
    return bowls()


@pytest.fixture(scope="module")
def graph_policy(lib) -> GraphPlannerPolicy:
    return GraphPlannerPolicy.from_library(lib)


def _obs(p, g):
    p = np.asarray(p, dtype=np.float32)
    return {"observation": p, "achieved_goal": p.copy(), "desired_goal": np.asarray(g, np.float32)}


@pytest.mark.parametrize("make", ["graph", "flow", "greedy", "random"])
def test_predict_shapes_single_and_batched(lib, graph_policy, make):
    policy = {
        "graph": lambda: graph_policy,
        "flow": lambda: GraphPlannerPolicy.from_library(lib, kind="flow"),
        "greedy": lambda: GreedyGradientPolicy(lib),
        "random": lambda: RandomPolicy(lib.n_maps, seed=1),
    }[make]()
    env = gym.make("T42Caging-v0", library=lib)
    obs, _ = env.reset(seed=3)
    a, state = policy.predict(obs, deterministic=True)
    assert state is None
    assert isinstance(a, np.ndarray) and a.shape == () and a.dtype == np.int64
    assert env.action_space.contains(int(a))
    rng = np.random.default_rng(0)
    p = rng.uniform([-0.01, 0.02], [0.01, 0.035], size=(6, 2))
    g = rng.uniform([-0.01, 0.02], [0.01, 0.035], size=(6, 2))
    batch = {"observation": p, "achieved_goal": p, "desired_goal": g}
    a, _ = policy.predict(batch, state=None, episode_start=np.ones(6, bool))
    assert a.shape == (6,) and a.dtype == np.int64
    assert np.all((a >= 0) & (a < lib.n_maps))
    # Batched predictions are the per-row predictions (deterministic policies).
    if make != "random":
        single = [int(policy.predict(_obs(p[k], g[k]))[0]) for k in range(6)]
        assert a.tolist() == single


def test_bad_observations_raise(lib):
    policy = GreedyGradientPolicy(lib)
    with pytest.raises(ValueError, match="Dict observation"):
        policy.predict(np.zeros(2))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        policy.predict({"observation": np.zeros((3, 2)), "desired_goal": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="finite"):
        split_observation({"observation": [np.nan, 0.02], "desired_goal": [0.0, 0.02]})
    with pytest.raises(ValueError, match="fallback_action"):
        GreedyGradientPolicy(lib, fallback_action=25)
    with pytest.raises(ValueError, match="action_rule"):
        GraphPlannerPolicy(GraphPlannerPolicy.from_library(lib).planner, action_rule="best")
    with pytest.raises(ValueError, match="kind"):
        GraphPlannerPolicy.from_library(lib, kind="tree")


def test_greedy_picks_the_gradient_pointing_at_the_goal(lib):
    policy = GreedyGradientPolicy(lib)
    rng = np.random.default_rng(5)
    p = rng.uniform([-0.011, 0.019], [0.011, 0.036], size=(30, 2))
    g = rng.uniform([-0.011, 0.019], [0.011, 0.036], size=(30, 2))
    a, _ = policy.predict({"observation": p, "desired_goal": g})
    # Bowls: γ_l ∝ c_l − p exactly (finite differences of a quadratic are exact).
    expect = [int(np.argmin(angle_between(CENTRES - p[k], g[k] - p[k]))) for k in range(30)]
    assert a.tolist() == expect


def test_aligned_actions_marks_uncaged_positions():
    def field(idx, X, Y):  # caged only for x < 0
        return 0.5 * X**2 + 0.0 * idx, np.broadcast_to(X < 0, (idx.shape[0], *X.shape[1:]))

    half = EnergyMapLibrary.from_field(field, xs=XS, ys=YS, actuations=np.zeros((2, 2)))
    a = aligned_actions(half, [[-0.005, 0.025], [0.006, 0.025], [0.5, 0.5]],
                        [[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    assert a.tolist()[1:] == [-1, -1] and a[0] in (0, 1)

    def split(idx, X, Y):  # map 0 cages x > 0 only, map 1 x < 0 only
        caged = np.where(idx == 0, X > 0, X < 0)
        return 0.5 * X**2 + 0.0 * idx, caged

    two = EnergyMapLibrary.from_field(split, xs=XS, ys=YS, actuations=np.zeros((2, 2)))
    # A zero desired direction (object on the goal) still returns a map that cages it.
    assert aligned_actions(two, [[-0.005, 0.025], [0.005, 0.025]],
                           [[0.0, 0.0], [0.0, 0.0]]).tolist() == [1, 0]


def test_random_policy_is_seeded(lib):
    obs = _obs([0.0, 0.025], [0.005, 0.03])
    a = [int(RandomPolicy(lib.n_maps, seed=9).predict(obs)[0]) for _ in range(3)]
    r1, r2 = RandomPolicy(lib.n_maps, seed=9), RandomPolicy(lib.n_maps, seed=9)
    s1 = [int(r1.predict(obs)[0]) for _ in range(20)]
    s2 = [int(r2.predict(obs)[0]) for _ in range(20)]
    assert s1 == s2 and len(set(a)) == 1 and len(set(s1)) > 5


@pytest.mark.parametrize("kind", ["gradient", "flow"])
@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_graph_policy_reaches_goals_on_a_known_field(lib, kind, noise):
    """Bowls pull toward 25 centres: every goal near a centre is reachable from anywhere."""
    policy = GraphPlannerPolicy.from_library(lib, kind=kind)
    env = gym.make("T42Caging-v0", library=lib, process_noise=noise, observation_noise=0.0002)
    reached = 0
    for k, (start, goal) in enumerate([((-0.010, 0.034), (0.008, 0.022)),
                                       ((0.009, 0.021), (-0.006, 0.033)),
                                       ((0.0, 0.028), (-0.010, 0.020))]):
        obs, _ = env.reset(seed=k, options={"start": start, "goal": goal})
        for _ in range(60):
            a, give_up = policy.decide(obs)
            assert not give_up
            assert a == policy.predict(obs)[0]
            obs, _, terminated, truncated, info = env.step(int(a))
            if terminated or truncated:
                break
        reached += bool(info["is_success"])
        assert not info["dropped"]
    assert reached == 3


def test_graph_policy_flags_no_path_and_still_acts():
    lib = plus_x()
    policy = GraphPlannerPolicy.from_library(lib)
    obs = {"observation": np.array([[0.005, 0.025], [-0.005, 0.025]]),
           "desired_goal": np.array([[-0.005, 0.025], [0.005, 0.025]])}
    a, give_up = policy.decide(obs)
    assert give_up.tolist() == [True, False]
    assert a.tolist() == [0, 0]  # the only action, returned by the greedy fallback too
    assert policy.predict(obs)[0].tolist() == [0, 0]


def test_edge_rule_uses_the_first_edge_of_the_plan(lib):
    policy = GraphPlannerPolicy.from_library(lib, kind="flow")
    assert policy.action_rule == "edge"
    start, goal = np.array([-0.0093, 0.0331]), np.array([0.0088, 0.0212])
    plan = policy.planner.plan(start, goal)
    assert plan is not None and plan.n_edges >= 1
    assert int(policy.predict(_obs(start, goal))[0]) == int(plan.edge_actions[0])
    lstar = GraphPlannerPolicy(policy.planner, action_rule="lstar")
    assert int(lstar.predict(_obs(start, goal))[0]) == policy.planner.next_action(start, goal)
