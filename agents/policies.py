"""Policies with the stable-baselines3 ``predict`` interface on ``T42Caging-v0`` observations.

* :class:`GraphPlannerPolicy` — the paper's Algorithm 1 (:class:`agents.planner.GraphPlanner`)
  re-planned from every observation, executing the first action only.
* :class:`GreedyGradientPolicy` — the point-to-point baseline the paper argues against: the map
  whose gradient at the object points most directly at the goal.
* :class:`RandomPolicy` — uniform over the 100 actuation pairs.

Each can *give up* where it has no plan: ``decide`` (the :class:`agents.episode.Planner`
protocol) returns the actions ``predict`` returns and the give-up flags; an evaluation ends the
episode there, as the paper's Algorithm 1 ends on Failure.

All take the env's goal-conditioned ``Dict`` observation (``observation`` = object xy, m,
``desired_goal`` = goal xy, m), single ``(2,)`` entries or batches ``(N, 2)``, and return
``(actions, state)`` like SB3: an int64 array of shape ``()`` for a single observation, ``(N,)``
for a batch; ``state`` is always ``None`` (the policies are memoryless: re-planning from each
observation is the point of Algorithm 1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.graph import (
    DEFAULT_EPSILON,
    DEFAULT_MIN_GRADIENT,
    DEFAULT_NODE_STEP,
    EnergyGradientGraph,
    best_aligned_action,
    node_gradients,
)
from agents.planner import DEFAULT_ETA, DEFAULT_M, DEFAULT_MAX_ITER, GraphPlanner
from t42_env.maps import EnergyMapLibrary

GraphKind = Literal["gradient", "flow"]
ActionRule = Literal["lstar", "edge"]


def split_observation(
    observation: Mapping[str, ArrayLike],
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """Object positions (N, 2) m, goals (N, 2) m and whether the input was a single observation.

    Accepts the env's Dict observation with ``observation`` and ``desired_goal`` of shape (2,)
    (single) or (N, 2) (batched) — an ``observation`` of 4 (``observe_actuation``: position,
    then actuation) gives its position; anything else is a ``ValueError``.
    """
    if not isinstance(observation, Mapping) or not {"observation", "desired_goal"} <= set(
        observation
    ):
        raise ValueError("observation must be the env's Dict observation with keys "
                         "'observation' and 'desired_goal' (object and goal xy, m), got "
                         f"{type(observation).__name__}")
    p = np.asarray(observation["observation"], dtype=np.float64)
    if p.ndim >= 1 and p.shape[-1] == 4:
        p = p[..., :2]  # (x, y, a_left, a_right)
    g = np.asarray(observation["desired_goal"], dtype=np.float64)
    single = p.ndim == 1
    p2, g2 = np.atleast_2d(p), np.atleast_2d(g)
    if p2.ndim != 2 or p2.shape[1] != 2 or p2.shape != g2.shape:
        raise ValueError(f"'observation' and 'desired_goal' must both be (2,) or (N, 2) in m, "
                         f"got {p.shape} and {g.shape}")
    if not (np.all(np.isfinite(p2)) and np.all(np.isfinite(g2))):
        raise ValueError("observations must be finite positions in m")
    return p2, g2, single


def _shape_actions(actions: NDArray[np.int64], single: bool) -> NDArray[np.int64]:
    return actions.reshape(()) if single else actions


def aligned_actions(
    library: EnergyMapLibrary,
    positions: ArrayLike,
    directions: ArrayLike,
    *,
    min_gradient: float = DEFAULT_MIN_GRADIENT,
) -> NDArray[np.int64]:
    """Per row, the map whose γ at ``positions`` (N, 2) m makes the smallest angle with
    ``directions`` (N, 2), among maps that cage the object there with |γ| ≥ ``min_gradient``
    N; −1 where no map qualifies (or the position is off the map grid).

    The same rule as :meth:`GraphPlanner.select_action`: both call
    :func:`agents.graph.best_aligned_action`.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 2)
    out = np.full(p.shape[0], -1, dtype=np.int64)
    inside = np.asarray(library.contains(p), dtype=bool)
    if not inside.any():
        return out
    gam, caged = node_gradients(library, p[inside])  # (L, n, 2) N, (L, n)
    out[inside] = best_aligned_action(gam, caged, d[inside][None], min_gradient)
    return out


class _Policy:
    """Shared ``predict``/``decide`` plumbing: batch the Dict observation, call ``_act``."""

    n_actions: int

    def decide(
        self,
        observation: Mapping[str, ArrayLike],
        state: Any = None,
        episode_start: ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Actions for one observation (shape ()) or a batch (shape (N,)) — where the policy
        gives up, its fallback action — and the give-up flags (same shape).

        ``state``/``episode_start`` are accepted for SB3 compatibility and ignored."""
        p, g, single = split_observation(observation)
        actions, give_up = self._act(p, g, deterministic)
        return _shape_actions(actions, single), _shape_actions(give_up, single)

    def predict(
        self,
        observation: Mapping[str, ArrayLike],
        state: Any = None,
        episode_start: ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.int64], None]:
        """SB3's ``predict``: the actions of :meth:`decide` and ``None`` state."""
        return self.decide(observation, state, episode_start, deterministic)[0], None

    def _act(self, p: NDArray, g: NDArray, deterministic: bool
             ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Actions and give-up flags for positions and goals (N, 2), m."""
        raise NotImplementedError


class RandomPolicy(_Policy):
    """Uniformly random actuation pairs from a generator seeded with ``seed`` (the same seed
    gives the same action sequence; ``deterministic`` does not change that)."""

    def __init__(self, n_actions: int = 100, *, seed: int | None = 0) -> None:
        if not (isinstance(n_actions, int | np.integer) and n_actions >= 1):
            raise ValueError(f"n_actions must be a positive integer, got {n_actions!r}")
        self.n_actions = int(n_actions)
        self.rng = np.random.default_rng(seed)

    def _act(self, p: NDArray, g: NDArray, deterministic: bool
             ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        return (self.rng.integers(self.n_actions, size=p.shape[0]).astype(np.int64),
                np.zeros(p.shape[0], dtype=bool))


class GreedyGradientPolicy(_Policy):
    """Point-to-point: the map whose gradient at the object points most directly at the goal.

    Only maps that cage the object with |γ| ≥ ``min_gradient`` (N) count. Where none does (the
    object is already lost or off the grid) it returns ``fallback_action`` — and, with
    ``give_up``, gives up there (the hardware-in-the-loop rule).
    """

    def __init__(
        self,
        library: EnergyMapLibrary,
        *,
        min_gradient: float = DEFAULT_MIN_GRADIENT,
        fallback_action: int = 0,
        give_up: bool = False,
    ) -> None:
        if not (math.isfinite(min_gradient) and min_gradient >= 0):
            raise ValueError(f"min_gradient must be a finite number ≥ 0 N, got {min_gradient!r}")
        if not (isinstance(fallback_action, int | np.integer)
                and 0 <= fallback_action < library.n_maps):
            raise ValueError(f"fallback_action must be an action in [0, {library.n_maps}), "
                             f"got {fallback_action!r}")
        self.library = library
        self.n_actions = library.n_maps
        self.min_gradient = float(min_gradient)
        self.fallback_action = int(fallback_action)
        self.give_up = bool(give_up)

    def actions(self, p: ArrayLike, g: ArrayLike) -> NDArray[np.int64]:
        """The greedy actions for positions ``p`` and goals ``g`` (N, 2), m (the fallback
        where no map qualifies)."""
        return self._act(np.asarray(p, dtype=float), np.asarray(g, dtype=float), True)[0]

    def _act(self, p: NDArray, g: NDArray, deterministic: bool
             ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        a = aligned_actions(self.library, p, g - p, min_gradient=self.min_gradient)
        none = a < 0
        return np.where(none, self.fallback_action, a), none & self.give_up


class GraphPlannerPolicy(_Policy):
    """Algorithm 1 as a policy: re-plan from each observation, return the first action.

    ``action_rule="lstar"`` (the paper): L* = the map whose γ at the *continuous* object
    position points best at the first waypoint (:meth:`GraphPlanner.next_action`).
    ``"edge"``: the stored best action of the first edge of the planned path — the natural
    choice on the flow graph, whose edges are one control period of the env's own dynamics.

    When the planner finds no path (Algorithm 1's Failure) the policy still has to return an
    action: it returns the greedy point-to-point action, and :meth:`decide` flags the row as
    given up so an evaluation harness can end the episode as the paper does.
    """

    def __init__(self, planner: GraphPlanner, *, action_rule: ActionRule = "lstar") -> None:
        if action_rule not in ("lstar", "edge"):
            raise ValueError(f"action_rule must be 'lstar' or 'edge', got {action_rule!r}")
        self.planner = planner
        self.library = planner.library
        self.n_actions = planner.library.n_maps
        self.action_rule: ActionRule = action_rule
        self._greedy = GreedyGradientPolicy(planner.library,
                                            min_gradient=planner.graph.min_gradient)

    @classmethod
    def from_library(
        cls,
        library: EnergyMapLibrary,
        *,
        kind: GraphKind = "gradient",
        node_step: float = DEFAULT_NODE_STEP,
        epsilon: float = DEFAULT_EPSILON,
        min_gradient: float = DEFAULT_MIN_GRADIENT,
        m: int = DEFAULT_M,
        eta: float = DEFAULT_ETA,
        max_iter: int = DEFAULT_MAX_ITER,
        action_rule: ActionRule | None = None,
    ) -> GraphPlannerPolicy:
        """Build the graph (``kind`` "gradient": Eq. 5–6 with ε rad; "flow": one control period
        of the default dynamics per edge), its planner (m, η m) and the policy. The action rule
        defaults to "lstar" on the gradient graph and "edge" on the flow graph."""
        if kind == "gradient":
            graph = EnergyGradientGraph.from_library(library, node_step=node_step,
                                                     epsilon=epsilon, min_gradient=min_gradient)
        elif kind == "flow":
            graph = EnergyGradientGraph.from_flow(library, node_step=node_step,
                                                  min_gradient=min_gradient)
        else:
            raise ValueError(f"kind must be 'gradient' or 'flow', got {kind!r}")
        planner = GraphPlanner(graph, library, m=m, eta=eta, max_iter=max_iter)
        rule = action_rule or ("lstar" if kind == "gradient" else "edge")
        return cls(planner, action_rule=rule)

    def action(self, position: ArrayLike, goal: ArrayLike) -> int | None:
        """The first action toward ``goal`` from ``position`` (m), or ``None`` (no path)."""
        if self.action_rule == "lstar":
            return self.planner.next_action(position, goal)
        plan = self.planner.plan(position, goal)
        if plan is None:
            return None
        # A one-node plan (start and goal snap to the same node) has no edge: aim with L*.
        return int(plan.edge_actions[0]) if plan.n_edges else plan.first_action

    def _act(self, p: NDArray, g: NDArray, deterministic: bool
             ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        out = np.empty(p.shape[0], dtype=np.int64)
        no_path = np.zeros(p.shape[0], dtype=bool)
        for k in range(p.shape[0]):
            a = self.action(p[k], g[k]) if bool(self.library.contains(p[k])) else None
            if a is None:
                no_path[k] = True
                a = int(self._greedy.actions(p[k : k + 1], g[k : k + 1])[0])
            out[k] = a
        return out, no_path
