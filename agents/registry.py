"""The agents by name: one registry for ``t42 compare``, ``t42 report``, ``t42 sweep`` and the
hardware-in-the-loop run.

Each entry builds its agent from the paper's graph policy (its library and node step) and a
seed. **A new agent** is a class with SB3's ``predict`` (``decide`` too if it can give up, see
:class:`agents.episode.Planner`) in its own module of ``agents/``, plus one entry here. The
learned agents (DQN, DQN+HER, PPO) are trained or loaded by :mod:`agents.rl` (its algorithm
table), not built here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from agents.episode import Agent
from agents.policies import GraphPlannerPolicy, GreedyGradientPolicy, RandomPolicy


@dataclass(frozen=True)
class AgentEntry:
    """A registered agent: ``build(graph_policy, seed, strict)`` and a one-line summary."""

    name: str
    build: Callable[[GraphPlannerPolicy, int, bool], Agent]
    summary: str


def _graph(policy: GraphPlannerPolicy, seed: int, strict: bool) -> Agent:
    return policy


def _graph_flow(policy: GraphPlannerPolicy, seed: int, strict: bool) -> Agent:
    return GraphPlannerPolicy.from_library(policy.library, kind="flow",
                                           node_step=policy.planner.graph.node_step)


def _mdp(policy: GraphPlannerPolicy, seed: int, strict: bool) -> Agent:
    from agents.mdp import MDPPolicy  # the MDP build takes seconds: only when asked for

    return MDPPolicy.from_library(policy.library, node_step=policy.planner.graph.node_step,
                                  seed=seed)


def _mdp_servo(policy: GraphPlannerPolicy, seed: int, strict: bool) -> Agent:
    from agents.servo_mdp import ServoMDPPolicy  # ≈ 4·10⁶ rows: seconds to build

    # Its own node spacing (servo_mdp.DEFAULT_SERVO_NODE_STEP), not the graph's.
    return ServoMDPPolicy.from_library(policy.library, seed=seed)


def _greedy(policy: GraphPlannerPolicy, seed: int, strict: bool) -> Agent:
    return GreedyGradientPolicy(policy.library, give_up=strict)


def _random(policy: GraphPlannerPolicy, seed: int, strict: bool) -> Agent:
    return RandomPolicy(policy.library.n_maps, seed=seed)


AGENTS: dict[str, AgentEntry] = {e.name: e for e in (
    AgentEntry("graph", _graph, "the paper's planner: Algorithm 1 on the energy-gradient graph"),
    AgentEntry("graph-flow", _graph_flow, "Algorithm 1 on the flow graph (one control period "
                                          "of the simulator per edge)"),
    AgentEntry("mdp", _mdp, "closed-loop planner on the sampled MDP of the flow"),
    AgentEntry("mdp-servo", _mdp_servo, "closed-loop planner on the sampled MDP over (node, "
                                        "servo pair), commands within one period's reach"),
    AgentEntry("greedy", _greedy, "point-to-point: the map whose γ points most at the goal"),
    AgentEntry("random", _random, "uniformly random actuation pairs"),
)}
"""The non-learning agents, by the names their result rows carry."""

BASELINES = tuple(AGENTS)
"""Their names, in the order the tables list them."""


def make_agent(name: str, graph_policy: GraphPlannerPolicy, *, seed: int = 0,
               strict: bool = False) -> Agent:
    """Agent ``name`` (one of :data:`BASELINES`) on ``graph_policy``'s library and node step:
    "graph" is ``graph_policy`` itself (the paper). ``seed`` feeds the random ones;
    ``strict``: an agent with no action of its own gives up instead of falling back (the
    greedy policy where no map qualifies: the hardware-in-the-loop rule)."""
    entry = AGENTS.get(name)
    if entry is None:
        raise ValueError(f"unknown agent {name!r}; baselines are {', '.join(BASELINES)}")
    return entry.build(graph_policy, seed, strict)
