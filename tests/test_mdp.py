"""The sampled MDP and its policy (agents/mdp.py): value iteration against brute force, the
samples against the env's own flow, closed-loop success on a world with known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from env_fixtures import bowl_centres, bowl_library, lattice_tasks

from agents.evaluation import evaluate
from agents.mdp import MDPPolicy, SampledMDP, _value_iteration
from t42_env.dynamics import FlowParams, flow_step


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


@pytest.fixture(scope="module")
def bowl_mdp(bowl):
    return SampledMDP.build(bowl, node_step=0.002, samples=4, seed=3)


def _random_mdp(rng, n=4, actions=2, k=3):
    """Every node has ``actions`` rows; samples go to random nodes, end (−1) or hit (reward)."""
    row_start = np.arange(n + 1, dtype=np.int64) * actions
    go_on = rng.integers(-1, n, size=(n * actions, k)).astype(np.int64)
    reward = rng.integers(0, k + 1, size=n * actions) / k * (go_on < 0).mean(axis=1)
    return row_start, go_on, reward


def test_value_iteration_equals_the_best_of_all_policies():
    """Gauss–Seidel value iteration = max over every deterministic policy π of
    (I − γP_π)⁻¹ r_π, enumerated exhaustively on small random MDPs."""
    rng = np.random.default_rng(0)
    for trial in range(20):
        n, actions, k = 4, 2, 3
        row_start, go_on, reward = _random_mdp(rng, n, actions, k)
        gamma = 0.9 if trial % 2 else 1.0 - 1e-9
        value, q = np.zeros(n), np.zeros(n * actions)
        order = rng.permutation(n)  # any sweep order has the same fixed point
        _value_iteration(row_start, go_on, reward, gamma, 1e-13, 100_000, value, q, order)
        best = np.zeros(n)
        for pi in itertools.product(range(actions), repeat=n):
            rows = row_start[:-1] + np.array(pi)
            p = np.zeros((n, n))
            for s, r in enumerate(rows):
                for t in go_on[r]:
                    if t >= 0:
                        p[s, t] += 1.0 / k
            v = np.linalg.solve(np.eye(n) - gamma * p, reward[rows])
            best = np.maximum(best, v)
        np.testing.assert_allclose(value, best, atol=1e-7)
        # Q is consistent with V: Q = r + γ·mean V[next], V = max Q per node.
        expect_q = reward + gamma * np.where(go_on >= 0, value[np.maximum(go_on, 0)], 0).mean(1)
        np.testing.assert_allclose(q, expect_q, atol=1e-7)
        np.testing.assert_allclose(value, q.reshape(n, actions).max(1).clip(min=0), atol=1e-9)


def test_samples_are_the_env_flow_with_the_same_noise(bowl, bowl_mdp):
    """Every row's samples are flow_step from its node under its action with the build's
    noise (servos at the commanded pair); only caging pairs have rows; same seed → same MDP."""
    mdp = bowl_mdp
    k = mdp.samples
    node = np.repeat(np.arange(mdp.n_nodes), np.diff(mdp.row_start))
    assert np.all(np.diff(node * 1000 + mdp.row_action) > 0)  # sorted by node, then action
    caged = bowl.is_caged(mdp.row_action, mdp.grid.positions[node])
    assert caged.all()
    noise = np.random.default_rng(3).standard_normal((mdp.n_rows * k, 2))
    pick = np.array([0, 17, mdp.n_rows // 2, mdp.n_rows - 1])
    for r in pick:
        out, held = flow_step(bowl, np.repeat(mdp.grid.positions[node[r]][None], k, 0),
                              np.full(k, mdp.row_action[r]), FlowParams(),
                              rng=noise[r * k:(r + 1) * k])
        np.testing.assert_array_equal(mdp.landing[r], out)
        np.testing.assert_array_equal(mdp.held[r], held)
    again = SampledMDP.build(bowl, node_step=0.002, samples=4, seed=3)
    np.testing.assert_array_equal(again.landing, mdp.landing)
    with pytest.raises(ValueError, match="samples"):
        SampledMDP.build(bowl, samples=0)
    with pytest.raises(ValueError, match="held_actuation"):
        SampledMDP.build(bowl, held_actuation="previous")


def test_reachability_is_what_the_bowls_can_do(bowl_mdp):
    """In the bowl world the object rests only near a bowl minimum (the 10 × 10 lattice, ±12 mm
    about the centre): a goal on the lattice is reachable, one near the cage's rim is not, and
    V near the goal exceeds V far away (discounting)."""
    c = bowl_centres()
    start = c[0] + [0.0005, 0.0005]
    assert bowl_mdp.goal_reachable(start, c[77])
    assert not bowl_mdp.goal_reachable(start, c[99] + [0.008, 0.008])
    sol = bowl_mdp.solve(c[77])
    near, far = bowl_mdp.node_of(c[76]), bowl_mdp.node_of(c[0])
    assert sol.value[near] > sol.value[far] > 0


def test_policy_reaches_lattice_goals_in_closed_loop(bowl, bowl_mdp):
    """On goals at bowl minima (reachable by construction), the closed-loop MDP policy succeeds
    on every task of a seeded set, tracking the servos' actuation itself."""
    tasks = lattice_tasks(bowl)
    metrics, episodes = evaluate(MDPPolicy(bowl_mdp), tasks, bowl)
    assert metrics.success_rate == 1.0, [e.status for e in episodes]


def test_world_reachable_task_sets(bowl, bowl_mdp):
    """Goals drawn by WorldGoalSampler are reachable in the MDP (V > 0 from the start: its
    landings fall within η); the rim, which the bowls never carry an object to, is not
    reachable; a task set built with it is one seed: the same seed, the same tasks."""
    from agents.evaluation import make_task_set
    from agents.mdp import WorldGoalSampler

    sampler = WorldGoalSampler(bowl_mdp)
    tasks = make_task_set(bowl, 6, seed=2, goal_sampler=sampler)
    c = bowl_centres()
    for s, g in zip(tasks.starts, tasks.goals, strict=True):
        assert bowl_mdp.goal_reachable(s, g)
        assert np.linalg.norm(g - s) > 0.003
    again = make_task_set(bowl, 6, seed=2, goal_sampler=sampler)
    np.testing.assert_array_equal(again.goals, tasks.goals)
    reach = bowl_mdp.reachable_nodes(c[0])
    rim = bowl_mdp.node_of(c[99] + [0.008, 0.008])
    assert reach[bowl_mdp.node_of(c[55])] and not reach[rim]
