"""The evaluation harness (agents/evaluation.py): task sets, identical tasks for every agent,
metrics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from agent_fields import bowls, plus_x

from agents.evaluation import (
    ReachableGoalSampler,
    TaskSet,
    compare,
    evaluate,
    format_table,
    make_task_set,
    summarize,
    wilson_interval,
)
from agents.policies import GraphPlannerPolicy, GreedyGradientPolicy, RandomPolicy


@pytest.fixture(scope="module")
def lib():
    return bowls()


@pytest.fixture(scope="module")
def policy(lib):
    return GraphPlannerPolicy.from_library(lib)


class Recorder:
    """Wraps an agent and records every observation it is shown."""

    def __init__(self, inner):
        self.inner = inner
        self.seen: list[tuple[np.ndarray, np.ndarray]] = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen.append((np.array(obs["observation"]), np.array(obs["desired_goal"])))
        return self.inner.predict(obs, state, episode_start, deterministic)


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(20, 20)
    assert hi == 1.0 and lo == pytest.approx(0.8389, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_task_sets_are_seeded_and_reachable(lib, policy):
    a = make_task_set(lib, 12, seed=4, planner=policy.planner)
    b = make_task_set(lib, 12, seed=4, planner=policy.planner)
    c = make_task_set(lib, 12, seed=5, planner=policy.planner)
    np.testing.assert_array_equal(a.starts, b.starts)
    np.testing.assert_array_equal(a.goals, b.goals)
    np.testing.assert_array_equal(a.seeds, b.seeds)
    assert not np.array_equal(a.starts, c.starts)
    assert a.reachable and len(a) == 12
    assert np.all(a.straight_line() > 0.003)
    for s, g in zip(a.starts, a.goals, strict=True):
        assert policy.planner.plan(s, g) is not None
    free = make_task_set(lib, 12, seed=4, reachable=False)
    assert not free.reachable and np.all(lib.contains(free.goals))
    with pytest.raises(ValueError, match="planner"):
        make_task_set(lib, 3, reachable=True)
    with pytest.raises(ValueError, match="n_tasks"):
        make_task_set(lib, 0, reachable=False)


def test_tasks_farther_than_eta_are_the_episodes_a_wider_eta_can_run(lib, policy):
    """A goal tolerance wider than the sampler's leaves some starts already within η of their
    goal; ``farther_than`` keeps exactly the others, each with its own goal and seed, and the
    env runs every one of them at that η (it refuses a start within η)."""
    tasks = make_task_set(lib, 40, seed=2, reachable=False)
    d = tasks.straight_line()
    eta = float(np.quantile(d, 0.3))
    kept = tasks.farther_than(eta)
    keep = d > eta
    assert 0 < len(kept) < len(tasks)
    np.testing.assert_array_equal(kept.starts, tasks.starts[keep])
    np.testing.assert_array_equal(kept.goals, tasks.goals[keep])
    np.testing.assert_array_equal(kept.seeds, tasks.seeds[keep])
    assert kept.reachable == tasks.reachable and kept.seed == tasks.seed
    metrics, _ = evaluate(policy, kept.head(3), lib, max_episode_steps=2,
                          env_kwargs={"goal_tolerance": eta})
    assert metrics.episodes == 3
    close = dataclasses.replace(tasks, starts=tasks.starts[~keep][:1],
                                goals=tasks.goals[~keep][:1], seeds=tasks.seeds[~keep][:1])
    with pytest.raises(ValueError, match="won before its first step"):
        evaluate(policy, close, lib, max_episode_steps=2, env_kwargs={"goal_tolerance": eta})


def test_reachable_goal_sampler_respects_the_graph():
    lib = plus_x()  # everything flows +x: reachable goals lie to the right, on the same row
    planner = GraphPlannerPolicy.from_library(lib).planner
    sampler = ReachableGoalSampler(planner)
    rng = np.random.default_rng(0)
    start = np.array([-0.004, 0.026])
    for _ in range(10):
        g = sampler(rng, start)
        assert g[0] > start[0] + 0.003 and planner.plan(start, g) is not None
    assert sampler.fallbacks == 0
    # From the right edge nothing is reachable: the sampler says so, or falls back (counted).
    edge = np.array([0.012, 0.026])
    assert sampler.sample(rng, edge) is None
    sampler(rng, edge)
    assert sampler.fallbacks == 1


def test_every_agent_sees_the_same_tasks_and_noise(lib, policy):
    tasks = make_task_set(lib, 6, seed=1, planner=policy.planner)
    recorders = {"graph": Recorder(policy), "greedy": Recorder(GreedyGradientPolicy(lib)),
                 "random": Recorder(RandomPolicy(lib.n_maps, seed=0))}
    first = {}
    for name, rec in recorders.items():
        _, episodes = evaluate(rec, tasks, lib, name=name, env_kwargs={"observation_noise": 1e-3})
        # The first observation of each episode: noisy start, same for every agent.
        idx = np.cumsum([0] + [max(len(e.decision_s), 1) for e in episodes])[:-1]
        first[name] = np.array([rec.seen[i][0] for i in idx])
        goals = np.array([rec.seen[i][1] for i in idx])
        np.testing.assert_allclose(goals, tasks.goals, atol=1e-6)  # float32 observation
        assert len(episodes) == len(tasks)
        for e, s in zip(episodes, tasks.starts, strict=True):
            np.testing.assert_array_equal(e.positions[0], s)
    np.testing.assert_array_equal(first["graph"], first["greedy"])
    np.testing.assert_array_equal(first["graph"], first["random"])
    assert not np.allclose(first["graph"], tasks.starts, atol=1e-6)  # noise is really there


def test_same_seed_same_trajectory(lib, policy):
    tasks = make_task_set(lib, 4, seed=2, planner=policy.planner)
    _, e1 = evaluate(policy, tasks, lib)
    _, e2 = evaluate(policy, tasks, lib)
    for a, b in zip(e1, e2, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.actions, b.actions)


def test_metrics_on_a_known_field(lib, policy):
    tasks = make_task_set(lib, 10, seed=0, planner=policy.planner)
    m, episodes = evaluate(policy, tasks, lib, name="graph")
    k = sum(e.status == "success" for e in episodes)
    assert m.success_rate == k / 10 and m.success_ci95 == wilson_interval(k, 10)
    assert m.success_rate >= 0.9  # the bowls' graph is strongly connected
    ok = [e for e in episodes if e.status == "success"]
    assert m.mean_steps == pytest.approx(np.mean([e.steps for e in ok]))
    ratios = [e.path_length / np.linalg.norm(t_g - t_s) for e, t_s, t_g in
              zip(episodes, tasks.starts, tasks.goals, strict=True) if e.status == "success"]
    assert m.path_ratio_median == pytest.approx(np.median(ratios))
    assert m.path_ratio_median > 0.5
    assert math.isclose(m.drop_rate + m.no_path_rate + m.timeout_rate + m.success_rate, 1.0)
    assert m.decision_ms > 0
    row = m.row()
    assert list(row)[:5] == ["agent", "success_rate", "mean_steps", "drop_rate", "decision_ms"]


def test_no_path_ends_the_episode():
    lib = plus_x()
    policy = GraphPlannerPolicy.from_library(lib)
    # Impossible tasks: everything flows +x, the goals lie to the left of the starts.
    starts = np.array([[0.006, 0.024], [0.002, 0.030], [0.008, 0.020]])
    tasks = TaskSet(object_radius=lib.object_radius, starts=starts,
                    goals=starts - [0.008, 0.0], seeds=np.arange(3), reachable=False, seed=0)
    m, episodes = evaluate(policy, tasks, lib)
    assert [e.status for e in episodes] == ["no_path"] * 3 and m.no_path_rate == 1.0
    assert all(e.steps == 0 for e in episodes)
    summary = summarize("x", episodes, tasks)
    assert summary.success_rate == 0.0 and summary.mean_steps is None


def test_compare_rows_and_table(lib, policy):
    tasks = make_task_set(lib, 3, seed=0, planner=policy.planner)
    rows = compare({"graph": policy, "random": RandomPolicy(lib.n_maps)}, tasks, lib)
    assert [r["agent"] for r in rows] == ["graph", "random"]
    for r in rows:
        assert {"success_rate", "mean_steps", "drop_rate", "decision_ms"} <= set(r)
    text = format_table(rows)
    assert "graph" in text and "random" in text
    md = format_table(rows, markdown=True)
    assert md.splitlines()[1].startswith("|---")
    other = bowls(object_radius=0.022)
    with pytest.raises(ValueError, match="task set is for"):
        evaluate(policy, tasks, other)


def test_fig5_draws_the_whole_executed_path_and_the_judged_observation(lib, policy, tmp_path):
    from experiments.trajectory import executed, find_example, plot_trajectory

    tasks = make_task_set(lib, 6, seed=2, planner=policy.planner)
    t = find_example(policy, tasks, limit=6)
    assert t is not None and t.status == "success"
    last = len(t.steps) - 1
    # The last panel ends on the final position, not one action short of it.
    np.testing.assert_array_equal(executed(t, last)[-1], t.positions[-1])
    assert executed(t, last).shape == t.positions.shape
    # Success is judged on the observation, within η of the goal.
    assert t.observed.shape == t.positions.shape
    assert np.linalg.norm(t.observed[-1] - t.goal) <= t.goal_tolerance
    out = plot_trajectory(t, lib, tmp_path / "fig5")
    assert out == str(tmp_path / "fig5.png") and (tmp_path / "fig5.png").stat().st_size > 1000
