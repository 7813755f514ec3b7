"""The energy-gradient graph (paper Sec. III-A, Eq. 5–6) and its analysis (Sec. IV-A).

Nodes sit on a regular grid over the hand's workspace. From node n_i an edge goes to one of its
8 neighbours n_j when, for some energy map M_l, the gradient γ(M_l, n_i) = −∇M_l points within
ε of n_i→n_j, the object is caged under M_l at both n_i and n_j, and |γ| is large enough that
the object actually moves. Every edge keeps the set of actions (map indices = env action
indices) that produce it and the best one (the smallest angle). V = the nodes touching an edge.

A second constructor, :meth:`EnergyGradientGraph.from_flow`, builds the *flow graph*: edges go
to wherever one control period of gradient flow under M_l actually takes the object (any node,
not only the 8 neighbours).

Positions are metres, angles radians, gradients newtons. Graph algorithms run on
``scipy.sparse.csgraph``; networkx is only an export.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse
from scipy.sparse import csgraph

from t42_env.geometry import node_index
from t42_env.maps import EnergyMapLibrary

DEFAULT_NODE_STEP = 0.002
"""Node spacing, m. The paper does not state it. 2 mm is twice the 1 mm map grid, so every node
is a map node (no interpolation of γ), fine enough that one edge (2–2.8 mm) is smaller than the
object's snapping error on the real camera (≈1–2 mm), and coarse enough that the full analysis
(all shortest-path trees) of a whole workspace takes well under a second. Sensitivity:
``t42 graph-analysis``."""

DEFAULT_EPSILON = math.radians(22.5)
"""ε, rad. The paper does not state it. Half the 45° between neighbour directions: every gradient
direction is projected onto its nearest neighbour direction (exactly one, two on a tie), which
is what "projected to match the discretization" (Sec. III-A) asks for; a smaller ε leaves gaps in
which a gradient produces no edge, a larger one lets one gradient claim two neighbours."""

DEFAULT_MIN_GRADIENT = 1e-3
"""|γ| threshold, N. The paper does not state it. Where no finger touches the object the energy
is flat and γ is exactly 0 (a stationary object goes nowhere); finite differences of J-scale
energies on a 1 mm grid are exact to ≈1e-10 N, so 1 mN separates "no push" from "push" without
modelling friction. The object's static friction (≈0.1 N for a ≈40 g printed cylinder, μ≈0.3,
*estimate*) is a property of the dynamics, not of the graph; raise this to study it."""

NEIGHBOUR_OFFSETS: NDArray[np.int64] = np.array(
    [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], dtype=np.int64
)
"""Grid offsets (di, dj) of the 8 neighbours, counter-clockwise from +x."""

NEIGHBOUR_DIRECTIONS: NDArray[np.float64] = NEIGHBOUR_OFFSETS / np.linalg.norm(
    NEIGHBOUR_OFFSETS, axis=1, keepdims=True
)
"""Unit vectors of the 8 neighbour directions."""

_ANGLE_TOL = 1e-9  # rad: a gradient exactly on the ε boundary counts as inside.

FlowFunction = Callable[[NDArray[np.int64], NDArray[np.float64]], tuple[NDArray, NDArray]]
HeldActuation = Literal["commanded", "loosest"]
"""Where a flow edge assumes the servos are when its action starts (see ``from_flow``)."""
"""``flow(l, xy) -> (xy_next, caged)``: one control period of motion under map ``l`` from
positions ``xy`` (N, 2), m, for map indices ``l`` (N,); ``caged`` (N,) says the object is still
held at the end."""


# ---------------------------------------------------------------------------- node grid
def node_axes(
    library: EnergyMapLibrary, node_step: float = DEFAULT_NODE_STEP
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Node grid axes (m) inside the library's grid: x = k·step symmetric about 0 (the mirror of a
    node is a node), y = y_min + k·step."""
    spacing = library.grid_spacing
    if not (np.isfinite(node_step) and spacing * (1 - 1e-9) <= node_step <= 0.01):
        raise ValueError(
            f"node_step must be in [{spacing:.4g}, 0.01] m (no finer than the map grid), "
            f"got {node_step!r}"
        )
    (x0, x1), (y0, y1) = library.bounds
    kx = int(np.floor(min(-x0, x1) / node_step + 1e-9))
    gx = np.arange(-kx, kx + 1) * node_step
    ky = int(np.floor((y1 - y0) / node_step + 1e-9))
    gy = y0 + np.arange(ky + 1) * node_step
    return gx, gy


def angle_between(u: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """δ(u, v) of Eq. 6, rad in [0, π]; NaN where either vector is zero or not finite."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    nu = np.linalg.norm(u, axis=-1)
    nv = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sum(u * v, axis=-1) / (nu * nv)
    return np.where((nu > 0) & (nv > 0), np.arccos(np.clip(c, -1.0, 1.0)), np.nan)


def best_aligned_action(
    gammas: NDArray[np.float64],
    caged: NDArray[np.bool_],
    directions: ArrayLike,
    min_gradient: float,
) -> NDArray[np.int64]:
    """L* of the paper's second Eq. 6, batched: the index along axis 0 of γ (L, ..., 2), N, that
    makes the smallest angle with ``directions`` (..., 2), among maps that cage the object
    (``caged`` (L, ...)) and push with |γ| ≥ ``min_gradient`` N; −1 where none qualifies. A zero
    direction expresses no preference: the first qualifying map wins."""
    mag = np.linalg.norm(gammas, axis=-1)
    ok = caged & np.isfinite(mag) & (mag >= max(min_gradient, 1e-300))
    angle = angle_between(gammas, directions)
    angle = np.where(ok, np.where(np.isnan(angle), 4.0, angle), np.inf)  # 4 rad > any angle
    return np.where(ok.any(axis=0), np.argmin(angle, axis=0), -1).astype(np.int64)


def node_gradients(
    library: EnergyMapLibrary, positions: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """γ of every map at ``positions`` (n, 2), m → (L, n, 2) N, and caged (L, n) there."""
    n_maps = library.n_maps
    xy = np.broadcast_to(positions, (n_maps, *positions.shape))
    maps = np.broadcast_to(np.arange(n_maps)[:, None], xy.shape[:-1])
    return library.gamma(maps, xy), library.is_caged(maps, xy)


# ---------------------------------------------------------------------------- the graph
@dataclass(eq=False)
class EnergyGradientGraph:
    """A directed graph over workspace nodes whose edges are actions that move the object.

    Attributes: ``positions`` (n, 2), m, of the nodes in V; ``grid_index`` (n, 2) their (i, j)
    on the node grid ``axes``; ``src``, ``dst`` (E,) edge endpoints sorted by (src, dst), so edge
    e is entry e of the CSR ``adjacency`` (n, n) whose data are edge lengths, m;
    ``edge_actions`` (E, L) bool, the maps that produce each edge; ``best_action`` (E,) and
    ``best_cost`` (E,) — the angle δ, rad, for the gradient graph, the landing error, m, for the
    flow graph; ``kind`` "gradient" or "flow"; the build parameters.
    """

    positions: NDArray[np.float64]
    grid_index: NDArray[np.int64]
    axes: tuple[NDArray[np.float64], NDArray[np.float64]]
    src: NDArray[np.int64]
    dst: NDArray[np.int64]
    edge_actions: NDArray[np.bool_]
    best_action: NDArray[np.int64]
    best_cost: NDArray[np.float64]
    node_step: float
    epsilon: float
    min_gradient: float
    object_radius: float
    kind: str = "gradient"
    build_seconds: float = 0.0
    adjacency: sparse.csr_matrix = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.positions.shape[0]
        lengths = np.linalg.norm(self.positions[self.dst] - self.positions[self.src], axis=1)
        order = np.lexsort((self.dst, self.src))
        if not np.array_equal(order, np.arange(order.size)):
            raise ValueError("edges must be sorted by (src, dst)")
        self.adjacency = sparse.csr_matrix((lengths, (self.src, self.dst)), shape=(n, n))
        if self.adjacency.nnz != self.src.size:
            raise ValueError("duplicate edges")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_library(
        cls,
        library: EnergyMapLibrary,
        *,
        node_step: float = DEFAULT_NODE_STEP,
        epsilon: float = DEFAULT_EPSILON,
        min_gradient: float = DEFAULT_MIN_GRADIENT,
    ) -> EnergyGradientGraph:
        """The paper's graph (Eq. 5–6) over a ``node_step`` (m) grid; ε in rad, |γ| ≥
        ``min_gradient`` N."""
        import time

        if not (np.isfinite(epsilon) and 0.0 < epsilon <= math.pi):
            raise ValueError(f"epsilon must be in (0, π] rad, got {epsilon!r}")
        _check_min_gradient(min_gradient)
        t0 = time.perf_counter()
        grid = NodeGrid(library, node_step)
        gam, caged = node_gradients(library, grid.positions)  # (L, n, 2), (L, n)
        mag = np.linalg.norm(gam, axis=-1)
        active = caged & np.isfinite(mag) & (mag >= min_gradient)  # (L, n)
        nb = grid.neighbours  # (n, 8), −1 outside
        nb_caged = np.where(nb[None] >= 0, caged[:, np.maximum(nb, 0)], False)  # (L, n, 8)
        angle = angle_between(gam[:, :, None, :], NEIGHBOUR_DIRECTIONS[None, None])  # (L, n, 8)
        ok = active[:, :, None] & nb_caged & (angle <= epsilon + _ANGLE_TOL)
        cost = np.where(ok, angle, np.inf)
        src_c, k = np.nonzero(ok.any(axis=0))
        dst_c = nb[src_c, k]
        actions = ok[:, src_c, k].T  # (E, L)
        best = np.argmin(cost[:, src_c, k], axis=0)
        best_cost = cost[best, src_c, k]
        return cls._assemble(
            grid, src_c, dst_c, actions, best, best_cost, node_step=node_step, epsilon=epsilon,
            min_gradient=min_gradient, library=library, kind="gradient", t0=t0,
        )

    @classmethod
    def from_flow(
        cls,
        library: EnergyMapLibrary,
        flow: FlowFunction | None = None,
        *,
        node_step: float = DEFAULT_NODE_STEP,
        min_gradient: float = DEFAULT_MIN_GRADIENT,
        held_actuation: HeldActuation = "commanded",
    ) -> EnergyGradientGraph:
        """The flow graph: from node n_i an edge under map l goes to the node nearest to where one
        control period of ``flow`` takes the object from n_i, when it stays caged and lands on
        another node. Only maps that cage the object at n_i with |γ| ≥ ``min_gradient`` N are
        applied. ``best_cost`` is the distance (m) from the landing point to the target node.

        ``flow`` defaults to the environment's own dynamics without noise
        (:func:`t42_env.dynamics.flow_step` with default :class:`~t42_env.dynamics.FlowParams`:
        friction, speed cap, control period and the servos' ramp included), so the graph and the
        simulator agree. The actuation is not a node attribute of this graph, so the default
        flow assumes where the servos are when the action starts (``held_actuation``):
        ``"commanded"`` — already at map l's pair, so an edge is what *repeating* l does (the
        servos have arrived; a plan's first step from elsewhere ramps first); ``"loosest"`` —
        at the node's loosest caging pair (the env's reset rule,
        :func:`t42_env.dynamics.start_actions`), ramping toward l within the period. The state
        with the actuation in it is an MDP over (node, actuation), not this graph.
        """
        import time

        _check_min_gradient(min_gradient)
        if held_actuation not in ("commanded", "loosest"):
            raise ValueError(f"held_actuation must be 'commanded' or 'loosest', got "
                             f"{held_actuation!r}")
        if flow is None:
            from t42_env.dynamics import flow_step, start_actions

            def flow(maps: NDArray[np.int64], xy: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
                held_by = (None if held_actuation == "commanded"
                           else library.actuations[start_actions(library, xy)])
                return flow_step(library, xy, maps, actuations=held_by)

        t0 = time.perf_counter()
        grid = NodeGrid(library, node_step)
        gam, caged = node_gradients(library, grid.positions)
        mag = np.linalg.norm(gam, axis=-1)
        active = caged & np.isfinite(mag) & (mag >= min_gradient)
        l_idx, n_idx = np.nonzero(active)
        xy_next, still = flow(l_idx, grid.positions[n_idx])
        xy_next = np.asarray(xy_next, dtype=float)
        target, err = grid.nearest(xy_next)
        keep = np.asarray(still, dtype=bool) & (target >= 0) & (target != n_idx)
        l_idx, n_idx, target, err = l_idx[keep], n_idx[keep], target[keep], err[keep]
        # One edge per (source, target); collect its actions, best = the closest landing.
        n_maps = library.n_maps
        pair = n_idx.astype(np.int64) * grid.n + target
        uniq, inv = np.unique(pair, return_inverse=True)
        actions = np.zeros((uniq.size, n_maps), dtype=bool)
        actions[inv, l_idx] = True
        order = np.lexsort((l_idx, err, inv))  # per edge: smallest error, then lowest l
        first = order[np.r_[True, inv[order][1:] != inv[order][:-1]][: order.size]]
        best = np.empty(uniq.size, dtype=np.int64)
        best_cost = np.empty(uniq.size)
        best[inv[first]] = l_idx[first]
        best_cost[inv[first]] = err[first]
        return cls._assemble(
            grid, uniq // grid.n, uniq % grid.n, actions, best, best_cost, node_step=node_step,
            epsilon=math.nan, min_gradient=min_gradient, library=library, kind="flow", t0=t0,
        )

    @classmethod
    def _assemble(
        cls, grid: NodeGrid, src_c: NDArray, dst_c: NDArray, actions: NDArray, best: NDArray,
        best_cost: NDArray, *, node_step: float, epsilon: float, min_gradient: float,
        library: EnergyMapLibrary, kind: str, t0: float,
    ) -> EnergyGradientGraph:
        """Keep V (nodes touching an edge), renumber, sort edges by (src, dst)."""
        import time

        in_v = np.zeros(grid.n, dtype=bool)
        in_v[src_c] = True
        in_v[dst_c] = True
        new_id = np.cumsum(in_v) - 1
        src, dst = new_id[src_c], new_id[dst_c]
        order = np.lexsort((dst, src))
        return cls(
            positions=grid.positions[in_v],
            grid_index=grid.ij[in_v],
            axes=(grid.gx, grid.gy),
            src=src[order].astype(np.int64),
            dst=dst[order].astype(np.int64),
            edge_actions=np.ascontiguousarray(actions[order]),
            best_action=np.asarray(best, dtype=np.int64)[order],
            best_cost=np.asarray(best_cost, dtype=float)[order],
            node_step=float(node_step),
            epsilon=float(epsilon),
            min_gradient=float(min_gradient),
            object_radius=library.object_radius,
            kind=kind,
            build_seconds=time.perf_counter() - t0,
        )

    # ------------------------------------------------------------------ basic queries
    @property
    def n_nodes(self) -> int:
        """|V|."""
        return int(self.positions.shape[0])

    @property
    def n_edges(self) -> int:
        """|E|."""
        return int(self.src.size)

    @property
    def n_actions(self) -> int:
        """Number of maps the graph was built from."""
        return int(self.edge_actions.shape[1])

    def edge_index(self, u: int, v: int) -> int:
        """Index of edge u → v; ``ValueError`` if there is none."""
        lo, hi = self.adjacency.indptr[u], self.adjacency.indptr[u + 1]
        k = lo + int(np.searchsorted(self.adjacency.indices[lo:hi], v))
        if k >= hi or self.adjacency.indices[k] != v:
            raise ValueError(f"no edge {u} → {v}")
        return k

    def actions(self, u: int, v: int) -> NDArray[np.int64]:
        """All actions (map indices) that produce edge u → v."""
        return np.flatnonzero(self.edge_actions[self.edge_index(u, v)])

    def degree(self, kind: str = "total") -> NDArray[np.int64]:
        """Edges per node: ``"in"``, ``"out"`` or ``"total"`` (in + out, the shading of Fig. 4)."""
        out_deg = np.bincount(self.src, minlength=self.n_nodes)
        in_deg = np.bincount(self.dst, minlength=self.n_nodes)
        table = {"in": in_deg, "out": out_deg, "total": in_deg + out_deg}
        if kind not in table:
            raise ValueError(f"degree kind must be 'in', 'out' or 'total', got {kind!r}")
        return table[kind]

    def nearest_nodes(self, xy: ArrayLike) -> NDArray[np.int64]:
        """Index of the node of V nearest to each position (..., 2), m."""
        from scipy.spatial import cKDTree

        if not hasattr(self, "_tree"):
            self._tree = cKDTree(self.positions)
        return self._tree.query(np.asarray(xy, dtype=float))[1]

    def to_networkx(self):  # -> networkx.DiGraph (import kept local: networkx is optional here)
        """A ``networkx.DiGraph``: node attribute ``pos`` (m), edge attributes ``actions`` (list
        of map indices), ``best_action``, ``length`` (m)."""
        import networkx as nx

        g = nx.DiGraph()
        for i, p in enumerate(self.positions):
            g.add_node(i, pos=(float(p[0]), float(p[1])))
        lengths = self.adjacency.data
        for e in range(self.n_edges):
            g.add_edge(
                int(self.src[e]), int(self.dst[e]),
                actions=np.flatnonzero(self.edge_actions[e]).tolist(),
                best_action=int(self.best_action[e]), length=float(lengths[e]),
            )
        return g

    # ------------------------------------------------------------------ analysis
    def strongly_connected_components(self) -> list[NDArray[np.int64]]:
        """SCCs as arrays of node indices, largest first (ties: smallest member first)."""
        n_comp, labels = csgraph.connected_components(
            self.adjacency, directed=True, connection="strong"
        )
        # Group by label with one stable sort (members stay ascending), not one scan per label.
        order = np.argsort(labels, kind="stable").astype(np.int64)
        comps = np.split(order, np.cumsum(np.bincount(labels, minlength=n_comp))[:-1])
        comps.sort(key=lambda c: (-c.size, int(c[0])))
        return comps

    def shortest_path_tree_sums(
        self, *, weight: str = "length", chunk: int = 512
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """For every start node, the summed distance of the shortest paths to all nodes it
        reaches (Fig. 6), and how many nodes it reaches (itself excluded).

        ``weight="length"``: shortest paths by edge length (Dijkstra), sums in m — the tree is
        then unique in length, unlike a BFS tree whose summed length depends on tie-breaking.
        ``weight="hops"``: BFS hop counts (the planner's metric), sums in edges.
        """
        if weight not in ("length", "hops"):
            raise ValueError(f"weight must be 'length' or 'hops', got {weight!r}")
        sums = np.zeros(self.n_nodes)
        reach = np.zeros(self.n_nodes, dtype=np.int64)
        for lo in range(0, self.n_nodes, chunk):
            idx = np.arange(lo, min(lo + chunk, self.n_nodes))
            d = csgraph.shortest_path(
                self.adjacency, method="D", directed=True, unweighted=(weight == "hops"),
                indices=idx,
            )
            finite = np.isfinite(d)
            sums[idx] = np.where(finite, d, 0.0).sum(axis=1)
            reach[idx] = finite.sum(axis=1) - 1
        return sums, reach

    def statistics(self, *, top: int = 10) -> dict[str, object]:
        """Connectivity summary: sizes, SCCs (top ``top``, descending), the largest SCC's share
        of V, the fraction of ordered pairs (u ≠ v) with a path u → v, timings (s)."""
        import time

        t0 = time.perf_counter()
        comps = self.strongly_connected_components() if self.n_nodes else []
        _, reach = self.shortest_path_tree_sums(weight="hops")
        n = self.n_nodes
        sizes = [int(c.size) for c in comps]
        largest = comps[0] if comps else np.zeros(0, dtype=np.int64)
        return {
            "kind": self.kind,
            "object_radius_mm": round(self.object_radius * 1e3, 6),
            "node_mm": round(self.node_step * 1e3, 6),
            "epsilon_deg": (
                None if math.isnan(self.epsilon) else round(math.degrees(self.epsilon), 6)
            ),
            "n_nodes": n,
            "n_edges": self.n_edges,
            "n_scc": len(comps),
            "scc_sizes": sizes[:top],
            "largest_scc_fraction": sizes[0] / n if n else 0.0,
            "largest_scc_centroid_mm": (
                (self.positions[largest].mean(axis=0) * 1e3).round(3).tolist() if n else None
            ),
            "reachable_pair_fraction": float(reach.sum() / (n * (n - 1))) if n > 1 else 0.0,
            "build_seconds": self.build_seconds,
            "analysis_seconds": time.perf_counter() - t0,
        }


def _check_min_gradient(min_gradient: float) -> None:
    if not (np.isfinite(min_gradient) and min_gradient >= 0.0):
        raise ValueError(f"min_gradient must be a finite number ≥ 0 N, got {min_gradient!r}")


class NodeGrid:
    """Candidate nodes: grid points where at least one map cages the object."""

    def __init__(self, library: EnergyMapLibrary, node_step: float) -> None:
        self.gx, self.gy = node_axes(library, node_step)
        self.step = float(node_step)
        self._tree: Any = None  # KD-tree of the positions, built on the first off-grid query
        gi, gj = np.meshgrid(np.arange(self.gx.size), np.arange(self.gy.size), indexing="ij")
        pts = np.stack([self.gx[gi], self.gy[gj]], axis=-1).reshape(-1, 2)
        ij = np.stack([gi.ravel(), gj.ravel()], axis=-1)
        l0 = np.zeros(pts.shape[0], dtype=np.int64)
        caged_any = np.zeros(pts.shape[0], dtype=bool)
        for k in range(library.n_maps):
            caged_any |= library.is_caged(l0 + k, pts)
        self.positions = pts[caged_any]
        self.ij = ij[caged_any]
        self.n = int(self.positions.shape[0])
        self.lookup = np.full((self.gx.size, self.gy.size), -1, dtype=np.int64)
        self.lookup[self.ij[:, 0], self.ij[:, 1]] = np.arange(self.n)
        nij = self.ij[:, None, :] + NEIGHBOUR_OFFSETS[None]
        inside = (
            (nij[..., 0] >= 0) & (nij[..., 0] < self.gx.size)
            & (nij[..., 1] >= 0) & (nij[..., 1] < self.gy.size)
        )
        self.neighbours = np.where(
            inside,
            self.lookup[np.clip(nij[..., 0], 0, self.gx.size - 1),
                        np.clip(nij[..., 1], 0, self.gy.size - 1)],
            -1,
        )

    def node_of(self, xy: ArrayLike) -> int:
        """The node nearest to one position ``xy`` (m): the candidate at its grid point, else
        (a point between candidates or off the grid) the nearest candidate at all."""
        p = np.asarray(xy, dtype=float).reshape(1, 2)
        node, _ = self.nearest(p)
        if node[0] >= 0:
            return int(node[0])
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.positions)
        return int(self._tree.query(p[0])[1])

    def nearest(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Candidate node at the grid point nearest to each position (−1 if that grid point is
        not a candidate or lies off the grid), and the distance to it, m."""
        i = node_index(xy[:, 0], self.gx[0], self.step, self.gx.size, clip=False)
        j = node_index(xy[:, 1], self.gy[0], self.step, self.gy.size, clip=False)
        inside = (i >= 0) & (i < self.gx.size) & (j >= 0) & (j < self.gy.size)
        node = np.where(
            inside,
            self.lookup[np.clip(i, 0, self.gx.size - 1), np.clip(j, 0, self.gy.size - 1)],
            -1,
        )
        err = np.linalg.norm(xy - np.stack([self.gx[0] + i * self.step,
                                            self.gy[0] + j * self.step], axis=-1), axis=1)
        return node, err

