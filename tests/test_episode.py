"""agents.episode.run_episode: one loop, one status vocabulary, the give-up protocol."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from agent_fields import bowls, plus_x

import t42_env  # noqa: F401
from agents.episode import EpisodeTask, Planner, Status, run_episode
from agents.policies import GraphPlannerPolicy, GreedyGradientPolicy, RandomPolicy


@pytest.fixture(scope="module")
def lib():
    return bowls()


class Boom(RuntimeError):
    pass


class Constant:
    """An SB3-like agent (``predict`` only) that always sends the same action."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.array(3), None


def test_statuses_and_on_step(lib):
    env = gym.make("T42Caging-v0", library=lib, max_episode_steps=4, observation_noise=0.0)
    task = EpisodeTask(np.array([-0.010, 0.034]), np.array([0.008, 0.022]), 0)
    seen = []
    ep = run_episode(env, Constant(), task, on_step=lambda o, i: seen.append(i["distance"]))
    assert ep.status == Status.TIMEOUT == "timeout" and ep.steps == 4
    assert len(seen) == 5 and ep.positions.shape == ep.observed.shape == (5, 2)
    assert not isinstance(Constant(), Planner) and isinstance(RandomPolicy(), Planner)

    policy = GraphPlannerPolicy.from_library(lib)
    win = run_episode(gym.make("T42Caging-v0", library=lib), policy, task)
    assert win.status == Status.SUCCESS and win.decision_s.size == win.steps

    class Faulty(Constant):
        def predict(self, *a, **k):
            raise Boom("servo 1: overload")

    ep = run_episode(env, Faulty(), task, faults=(Boom,))
    assert ep.status == Status.FAULT and "overload" in ep.fault


def test_giving_up_is_declared_not_read_from_a_side_channel():
    lib = plus_x()
    env = gym.make("T42Caging-v0", library=lib)
    task = EpisodeTask(np.array([0.006, 0.024]), np.array([-0.002, 0.024]), 0)
    ep = run_episode(env, GraphPlannerPolicy.from_library(lib), task)
    assert ep.status == Status.NO_PATH and ep.steps == 0
    # The greedy policy gives up only when asked to (the HIL rule); it never does by default.
    obs = {"observation": np.array([0.5, 0.5]), "desired_goal": np.array([0.0, 0.02])}
    assert not GreedyGradientPolicy(lib).decide(obs)[1]
    assert GreedyGradientPolicy(lib, give_up=True).decide(obs)[1]
