"""agents.registry: one registry of the non-learning agents; agents.rl: one algorithm table."""

from __future__ import annotations

import numpy as np
import pytest
from agent_fields import bowls

from agents.episode import Planner
from agents.policies import GraphPlannerPolicy, GreedyGradientPolicy
from agents.registry import AGENTS, BASELINES, make_agent


def test_every_baseline_builds_and_predicts():
    lib = bowls()
    graph = GraphPlannerPolicy.from_library(lib)
    obs = {"observation": np.array([0.0, 0.025]), "desired_goal": np.array([0.005, 0.03])}
    assert BASELINES == ("graph", "graph-flow", "mdp", "mdp-servo", "greedy", "random")
    for name in BASELINES:
        agent = make_agent(name, graph, seed=1)
        action, _ = agent.predict(obs)
        assert 0 <= int(action) < lib.n_maps and isinstance(agent, Planner), name
        assert AGENTS[name].summary
    assert make_agent("graph", graph) is graph
    strict = make_agent("greedy", graph, strict=True)
    assert isinstance(strict, GreedyGradientPolicy) and strict.give_up
    with pytest.raises(ValueError, match="unknown agent 'sac'"):
        make_agent("sac", graph)


def test_one_algorithm_table():
    rl = pytest.importorskip("agents.rl")
    assert tuple(rl.ALGORITHMS) == rl.ALGOS
    for name, algo in rl.ALGORITHMS.items():
        assert rl.HYPERPARAMS[name] == {"env": algo.env, "model": algo.model}
    assert rl.ALGORITHMS["dqn-her"].cls is rl.ALGORITHMS["dqn"].cls
