"""The paper's planner (Algorithm 1, Sec. III-B) on an :class:`~agents.graph.EnergyGradientGraph`.

Snap the continuous start and goal to their ``m`` nearest graph nodes (KNN), try the
(start, goal) candidate pairs in order of snapping distance, take the first BFS path found, and
choose the action at the *continuous* start: L* = argmin_l δ(n_s→π_1, γ(M_l, n_s)) (the paper's
second Eq. 6). Execute only L*, re-observe, re-plan; success when ‖n_s − n_g‖ ≤ η, failure when
no pair has a path or after ``max_iter`` actions.

The goal is fixed while the object moves, so BFS runs backwards from each goal candidate once:
its BFS tree gives every node's next hop toward that candidate, and re-planning from a new start
is a table look-up. Positions are metres; actions are map indices (= env action indices).
"""

from __future__ import annotations

import itertools
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from agents.episode import Status
from agents.graph import EnergyGradientGraph, best_aligned_action
from t42_env.dynamics import Dynamics
from t42_env.maps import EnergyMapLibrary
from t42_env.task import DEFAULT_GOAL_TOLERANCE

DEFAULT_M = 4
"""KNN candidates per end. The paper does not state m. 4 = the nodes of the grid cell around a
continuous point, so a point that sits between nodes is tried against all of them."""

DEFAULT_ETA = DEFAULT_GOAL_TOLERANCE
"""Success radius η, m: the env's (one η for the project). The paper does not state it; 3 mm is
1.5 node steps at the default 2 mm spacing:
above the worst snapping error of a point in a grid cell (step/√2 ≈ 1.4 mm) plus one control
period's overshoot, well below the object radius."""

DEFAULT_MAX_ITER = 200
"""Largest number of actions one run executes. The paper does not state it; a path across the
whole workspace at 2 mm spacing is ≈50 edges, so 200 leaves room for re-planning detours."""


@dataclass(frozen=True)
class Plan:
    """A planned path. ``nodes`` (k,) from the snapped start to the snapped goal, ``positions``
    (k, 2) m, ``edge_actions`` (k − 1,) the best action of each edge, ``first_action`` L* chosen
    at the continuous start, ``pair`` the (start, goal) candidate ranks that produced it."""

    nodes: NDArray[np.int64]
    positions: NDArray[np.float64]
    edge_actions: NDArray[np.int64]
    first_action: int
    pair: tuple[int, int]

    @property
    def n_edges(self) -> int:
        """Hops on the path."""
        return int(self.nodes.size - 1)


@dataclass(frozen=True)
class Outcome:
    """Result of :meth:`GraphPlanner.run`: ``status`` (success, no_path, timeout after
    ``max_iter`` actions, dropped), observed ``positions`` (k + 1, 2) m and executed
    ``actions`` (k,)."""

    status: Status
    positions: NDArray[np.float64]
    actions: NDArray[np.int64]

    @property
    def success(self) -> bool:
        """Whether the goal was reached."""
        return self.status == Status.SUCCESS


class GraphPlanner:
    """Algorithm 1 over ``graph`` using the gradients of ``library`` at continuous positions.

    ``m`` KNN candidates per end, success radius ``eta`` (m), at most ``max_iter`` actions per
    :meth:`run`; ``cache_size`` reverse-BFS trees (one per goal candidate node) are kept.
    """

    def __init__(
        self,
        graph: EnergyGradientGraph,
        library: EnergyMapLibrary,
        *,
        m: int = DEFAULT_M,
        eta: float = DEFAULT_ETA,
        max_iter: int = DEFAULT_MAX_ITER,
        cache_size: int = 64,
    ) -> None:
        if graph.n_nodes == 0:
            raise ValueError("the graph has no nodes: nothing to plan on")
        if graph.n_actions != library.n_maps:
            raise ValueError(
                f"graph built from {graph.n_actions} maps, library has {library.n_maps}"
            )
        if not (isinstance(m, int | np.integer) and m >= 1):
            raise ValueError(f"m must be an integer ≥ 1, got {m!r}")
        if not (np.isfinite(eta) and eta > 0):
            raise ValueError(f"eta must be a positive distance in m, got {eta!r}")
        if not (isinstance(max_iter, int | np.integer) and max_iter >= 0):
            raise ValueError(f"max_iter must be an integer ≥ 0, got {max_iter!r}")
        if not (isinstance(cache_size, int | np.integer) and cache_size >= 1):
            raise ValueError(f"cache_size must be an integer ≥ 1, got {cache_size!r}")
        self.graph = graph
        self.library = library
        self.m = int(min(m, graph.n_nodes))
        self.eta = float(eta)
        self.max_iter = int(max_iter)
        self.cache_size = int(cache_size)
        self._tree = cKDTree(graph.positions)
        self._reverse = graph.adjacency.T.tocsr()
        self._all_maps = np.arange(library.n_maps)
        self._trees: OrderedDict[int, tuple[NDArray[np.float64], NDArray[np.int32]]] = (
            OrderedDict()
        )

    # ------------------------------------------------------------------ snapping
    def candidates(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The ``m`` nodes nearest to ``xy`` (2,), m, nearest first, and their distances, m."""
        p = _position(xy, "position")
        d, i = self._tree.query(p, k=self.m)
        return np.atleast_1d(i).astype(np.int64), np.atleast_1d(d).astype(float)

    def candidate_pairs(self, start_xy: ArrayLike, goal_xy: ArrayLike) -> NDArray[np.int64]:
        """(start node, goal node) pairs (m², 2) in the order they are tried: by summed snapping
        distance, ties to the nearer start candidate, then the nearer goal candidate."""
        return self._pairs(*self.candidates(start_xy), *self.candidates(goal_xy))[0]

    @staticmethod
    def _pairs(
        s: NDArray[np.int64], ds: NDArray[np.float64], g: NDArray[np.int64],
        dg: NDArray[np.float64],
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Ordered pairs (k, 2) and their (start rank, goal rank) (k, 2)."""
        # m² ≤ a few dozen pairs: a Python sort beats numpy's per-call overhead here.
        dsl, dgl = ds.tolist(), dg.tolist()
        ranks = sorted(((a, b) for a in range(len(dsl)) for b in range(len(dgl))),
                       key=lambda r: (dsl[r[0]] + dgl[r[1]], r[0], r[1]))
        r = np.asarray(ranks, dtype=np.int64).reshape(-1, 2)
        return np.stack([s[r[:, 0]], g[r[:, 1]]], axis=-1), r

    # ------------------------------------------------------------------ reverse BFS per goal
    def goal_tree(self, goal_node: int) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        """Hop distance (n,) of every node to ``goal_node`` (inf if it cannot get there) and its
        next hop (n,) on a BFS shortest path (−9999 at the goal and where unreachable)."""
        hit = self._trees.get(goal_node)
        if hit is not None:
            self._trees.move_to_end(goal_node)
            return hit
        # BFS on the reversed graph: the node that discovers u is u's successor toward the goal.
        _, pred = csgraph.breadth_first_order(
            self._reverse, goal_node, directed=True, return_predecessors=True
        )
        dist = csgraph.shortest_path(
            self._reverse, method="D", directed=True, unweighted=True, indices=goal_node
        )
        self._trees[goal_node] = (dist, pred)
        if len(self._trees) > self.cache_size:
            self._trees.popitem(last=False)
        return dist, pred

    def clear_cache(self) -> None:
        """Forget the reverse-BFS trees."""
        self._trees.clear()

    # ------------------------------------------------------------------ planning
    def _first_pair(
        self, start_xy: ArrayLike, goal_xy: ArrayLike
    ) -> tuple[int, int, int, int] | None:
        """The first pair with a path: (start node, goal node, start rank, goal rank)."""
        both = np.stack([_position(start_xy, "start"), _position(goal_xy, "goal")])
        d, i = self._tree.query(both, k=self.m)  # one KD query for both ends
        d, i = d.reshape(2, -1), i.reshape(2, -1).astype(np.int64)
        pairs, ranks = self._pairs(i[0], d[0], i[1], d[1])
        # Implements the text of Sec. III-B: the first pair with a path wins. The printed
        # pseudocode returns Failure inside the pair loop (after the first pair without a path)
        # and never breaks after a success; both contradict the text.
        for (s_node, g_node), (rs, rg) in zip(pairs.tolist(), ranks.tolist(), strict=True):
            dist, _ = self.goal_tree(g_node)
            if dist[s_node] < np.inf:
                return s_node, g_node, rs, rg
        return None

    def plan(self, start_xy: ArrayLike, goal_xy: ArrayLike) -> Plan | None:
        """The path from the first (start, goal) candidate pair that has one, with L* at the
        continuous start; ``None`` if no pair is connected or no map moves the object there."""
        first = self._first_pair(start_xy, goal_xy)
        if first is None:
            return None
        s_node, g_node, rs, rg = first
        _, pred = self.goal_tree(g_node)
        nodes = [s_node]
        while nodes[-1] != g_node:
            nodes.append(int(pred[nodes[-1]]))
        path = np.asarray(nodes, dtype=np.int64)
        edge_actions = np.asarray(
            [self.graph.best_action[self.graph.edge_index(u, v)] for u, v in
             itertools.pairwise(path)], dtype=np.int64,
        )
        first_action = self._action_toward(start_xy, path)
        if first_action is None:
            return None
        return Plan(
            nodes=path, positions=self.graph.positions[path], edge_actions=edge_actions,
            first_action=first_action, pair=(rs, rg),
        )

    def next_action(self, current_xy: ArrayLike, goal_xy: ArrayLike) -> int | None:
        """L* for the object at ``current_xy`` (m) heading for ``goal_xy`` (m), or ``None`` when
        no candidate pair is connected (or the object is off the map grid). Does not test η:
        see :meth:`reached`."""
        first = self._first_pair(current_xy, goal_xy)
        if first is None:
            return None
        s_node, g_node, _, _ = first
        _, pred = self.goal_tree(g_node)
        path = np.array([s_node] if s_node == g_node else [s_node, int(pred[s_node])])
        return self._action_toward(current_xy, path)

    def _action_toward(self, xy: ArrayLike, path: NDArray[np.int64]) -> int | None:
        """L* = argmin_l δ(n_s→π_1, γ(M_l, n_s)) at the continuous n_s. π_1 is the first waypoint
        after the snapped start (the goal node itself for a one-node path). Only maps that cage
        the object at n_s with |γ| ≥ the graph's threshold take part: the others would drop it
        or not move it. If n_s sits exactly on π_1, the first edge's own best action is used."""
        p = _position(xy, "position")
        if not bool(self.library.contains(p)):
            return None
        waypoint = self.graph.positions[path[1] if path.size > 1 else path[0]]
        direction = waypoint - p
        if not np.any(direction):
            if path.size < 2:
                return None
            return int(self.graph.best_action[self.graph.edge_index(path[0], path[1])])
        return self.select_action(p, direction)

    def select_action(self, xy: ArrayLike, direction: ArrayLike) -> int | None:
        """The map whose gradient at ``xy`` (m) is best aligned with ``direction``, among those
        that cage the object there with |γ| ≥ the graph's threshold; ``None`` if there is none."""
        p = _position(xy, "position")
        gam = self.library.gamma_all(p)
        caged = self.library.is_caged(self._all_maps, np.broadcast_to(p, gam.shape))
        best = int(best_aligned_action(gam, caged, direction, self.graph.min_gradient))
        return None if best < 0 else best

    def reached(self, current_xy: ArrayLike, goal_xy: ArrayLike) -> bool:
        """‖current − goal‖ ≤ η."""
        c = _position(current_xy, "current position")
        g = _position(goal_xy, "goal")
        return bool(np.linalg.norm(c - g) <= self.eta)

    # ------------------------------------------------------------------ execution
    def run(self, dynamics: Dynamics, goal_xy: ArrayLike) -> Outcome:
        """Algorithm 1 on a backend already reset: observe, stop on success, else execute L* and
        re-plan, for at most ``max_iter`` actions."""
        goal = _position(goal_xy, "goal")
        positions: list[NDArray[np.float64]] = []
        actions: list[int] = []
        obs = dynamics.observe()
        # Not agents.episode.run_episode: Algorithm 1 runs on a bare backend already reset and
        # judges success on the snapped nodes (‖n_s − n_g‖ ≤ η), not on the env's distance.
        status = Status.TIMEOUT
        for it in range(self.max_iter + 1):
            positions.append(np.asarray(obs.position, dtype=float).copy())
            if not obs.caged:
                status = Status.DROPPED
                break
            if self.reached(obs.position, goal):
                status = Status.SUCCESS
                break
            if it == self.max_iter:
                break
            action = self.next_action(obs.position, goal)
            if action is None:
                status = Status.NO_PATH
                break
            actions.append(action)
            obs = dynamics.apply(action)
        return Outcome(
            status=status, positions=np.asarray(positions).reshape(-1, 2),
            actions=np.asarray(actions, dtype=np.int64),
        )


def _position(xy: ArrayLike, name: str) -> NDArray[np.float64]:
    p = np.asarray(xy, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be a finite (x, y) pair in m, got {xy!r}")
    return p
