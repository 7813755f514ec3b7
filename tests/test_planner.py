"""The paper's planner (agents/planner.py) on synthetic graphs and libraries."""

from __future__ import annotations

import itertools
import math

import networkx as nx
import numpy as np
import pytest

from agents.graph import EnergyGradientGraph, angle_between
from agents.planner import GraphPlanner
from t42_env.dynamics import Observation
from t42_env.maps import EnergyMapLibrary
from t42_env.testing import bowl_library

XS = np.arange(-10, 11) * 1e-3
YS = 0.018 + np.arange(16) * 1e-3
CENTRES = np.stack(
    np.meshgrid(np.linspace(-0.008, 0.008, 5), np.linspace(0.020, 0.031, 5), indexing="ij"), -1
).reshape(-1, 2)


def bowls(k: float = 10.0) -> EnergyMapLibrary:
    """25 quadratic bowls M_l = ½k|p − c_l|², γ_l = k(c_l − p), caged everywhere."""
    return bowl_library(CENTRES, xs=XS, ys=YS, actuations=np.zeros((25, 2)), stiffness=k)


def plus_x() -> EnergyMapLibrary:
    """One map pushing +x everywhere (linear energy)."""
    return EnergyMapLibrary.from_field(
        lambda idx, X, Y: (-0.5 * X + 0.0 * idx, np.ones_like(X * idx, dtype=bool)),
        xs=XS, ys=YS, actuations=np.zeros((1, 2)),
    )


def random_graph(rng: np.random.Generator, n: int, p: float, n_actions: int):
    """An EnergyGradientGraph with random edges over random positions (for BFS checks)."""
    pos = rng.uniform([-0.01, 0.018], [0.01, 0.033], size=(n, 2))
    adj = rng.random((n, n)) < p
    np.fill_diagonal(adj, False)
    src, dst = np.nonzero(adj)  # row-major: sorted by (src, dst)
    acts = np.zeros((src.size, n_actions), dtype=bool)
    acts[np.arange(src.size), rng.integers(0, n_actions, src.size)] = True
    return EnergyGradientGraph(
        positions=pos, grid_index=np.zeros((n, 2), dtype=np.int64), axes=(XS, YS),
        src=src, dst=dst, edge_actions=acts, best_action=acts.argmax(axis=1),
        best_cost=np.zeros(src.size), node_step=0.002, epsilon=0.4, min_gradient=1e-3,
        object_radius=0.018,
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bfs_paths_are_shortest_against_networkx(seed):
    rng = np.random.default_rng(seed)
    g = random_graph(rng, 60, 0.04, 1)
    ref = g.to_networkx()
    planner = GraphPlanner(g, plus_x())
    for goal in rng.choice(g.n_nodes, 8, replace=False):
        dist, nxt = planner.goal_tree(int(goal))
        lengths = nx.single_target_shortest_path_length(ref, int(goal))
        lengths = dict(lengths)
        for u in range(g.n_nodes):
            if u not in lengths:
                assert not np.isfinite(dist[u])
                continue
            assert dist[u] == lengths[u]
            path = [u]
            while path[-1] != goal:
                path.append(int(nxt[path[-1]]))
            assert len(path) - 1 == lengths[u]
            assert all(ref.has_edge(a, b) for a, b in itertools.pairwise(path))


def test_unreachable_goal_returns_none():
    lib = plus_x()
    g = EnergyGradientGraph.from_library(lib)
    planner = GraphPlanner(g, lib, m=4)
    # Everything flows +x: going left is impossible, going right works.
    assert planner.plan([0.005, 0.025], [-0.005, 0.025]) is None
    assert planner.next_action([0.005, 0.025], [-0.005, 0.025]) is None
    plan = planner.plan([-0.005, 0.025], [0.005, 0.025])
    assert plan is not None and plan.first_action == 0
    assert np.all(np.diff(plan.positions[:, 0]) > 0)
    np.testing.assert_allclose(np.diff(plan.positions[:, 1]), 0.0)


def test_knn_pair_ordering():
    lib = bowls()
    g = EnergyGradientGraph.from_library(lib)
    planner = GraphPlanner(g, lib, m=5)
    start, goal = np.array([0.0013, 0.0247]), np.array([-0.0041, 0.0299])
    pairs = planner.candidate_pairs(start, goal)
    ds = np.linalg.norm(g.positions - start, axis=1)
    dg = np.linalg.norm(g.positions - goal, axis=1)
    s_c, g_c = np.argsort(ds, kind="stable")[:5], np.argsort(dg, kind="stable")[:5]
    brute = sorted(((ds[s] + dg[t], rs, rt, s, t) for rs, s in enumerate(s_c)
                    for rt, t in enumerate(g_c)))
    assert pairs.tolist() == [[s, t] for *_, s, t in brute]
    totals = ds[pairs[:, 0]] + dg[pairs[:, 1]]
    assert np.all(np.diff(totals) >= -1e-15)


def test_first_connected_pair_wins():
    lib = plus_x()
    g = EnergyGradientGraph.from_library(lib)  # rows y = 18, 20, … mm, edges only +x
    planner = GraphPlanner(g, lib, m=2)
    # The goal's nearest node is on the row above the start (unreachable), its second on the
    # start's row: the planner must fall through to goal candidate 1.
    plan = planner.plan([-0.006, 0.0240], [0.004, 0.0252])
    assert plan is not None and plan.pair == (0, 1)
    np.testing.assert_allclose(plan.positions[-1], [0.004, 0.024])
    np.testing.assert_allclose(plan.positions[0], [-0.006, 0.024])


def test_l_star_picks_the_best_aligned_action():
    lib = bowls()
    g = EnergyGradientGraph.from_library(lib)
    planner = GraphPlanner(g, lib)
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.uniform([-0.009, 0.019], [0.009, 0.032])
        d = rng.normal(size=2)
        analytic = CENTRES - p  # γ_l ∝ c_l − p for bowls
        expect = int(np.argmin(angle_between(analytic, d)))
        assert planner.select_action(p, d) == expect
    # next_action aims from the continuous start at the first waypoint π_1.
    start, goal = np.array([0.0031, 0.0207]), np.array([-0.006, 0.031])
    plan = planner.plan(start, goal)
    assert plan is not None and plan.n_edges >= 2
    direction = plan.positions[1] - start
    assert plan.first_action == int(np.argmin(angle_between(CENTRES - start, direction)))
    assert planner.next_action(start, goal) == plan.first_action


def right_and_up() -> EnergyMapLibrary:
    """Two maps: γ_0 = (0.5, 0) N and γ_1 = (0, 0.5) N everywhere; goals below or left of the
    start are unreachable, so candidate pairs often fall through."""
    return EnergyMapLibrary.from_field(
        lambda idx, X, Y: (-0.5 * np.where(idx == 0, X, Y), np.ones_like(X * idx, dtype=bool)),
        xs=XS, ys=YS, actuations=np.zeros((2, 2)),
    )


@pytest.mark.parametrize(
    ("make", "analytic_gamma"),
    [(bowls, lambda p: CENTRES - p), (right_and_up, lambda p: np.eye(2))],
    ids=["bowls", "right_and_up"],
)
def test_reverse_bfs_next_hop_equals_replanning_from_scratch(make, analytic_gamma):
    """The cached reverse-BFS next hop gives what Algorithm 1 computes from scratch: the first
    connected candidate pair (brute force with networkx), a shortest path for it, and L* aimed
    at that path's first waypoint; a planner without a cache agrees step by step."""
    lib = make()
    g = EnergyGradientGraph.from_library(lib, epsilon=math.radians(15))
    ref = g.to_networkx()
    m = 3
    cached = GraphPlanner(g, lib, m=m)
    rng = np.random.default_rng(7)
    goal = np.array([0.0052, 0.0301])
    dg = np.linalg.norm(g.positions - goal, axis=1)
    g_c = np.argsort(dg, kind="stable")[:m]
    to_goal = {int(t): dict(nx.single_target_shortest_path_length(ref, int(t))) for t in g_c}
    hits = misses = fallbacks = 0
    for _ in range(40):
        p = rng.uniform([-0.009, 0.019], [0.009, 0.032])
        ds = np.linalg.norm(g.positions - p, axis=1)
        s_c = np.argsort(ds, kind="stable")[:m]
        order = sorted((ds[s] + dg[t], rs, rt, int(s), int(t)) for rs, s in enumerate(s_c)
                       for rt, t in enumerate(g_c))
        first = next(((s, t) for *_, s, t in order if s in to_goal[t]), None)
        plan = cached.plan(p, goal)
        fresh = GraphPlanner(g, lib, m=m).plan(p, goal)
        if first is None:
            misses += 1
            assert plan is None and fresh is None and cached.next_action(p, goal) is None
            continue
        hits += 1
        s, t = first
        fallbacks += (s, t) != (int(s_c[0]), int(g_c[0]))
        assert (int(plan.nodes[0]), int(plan.nodes[-1])) == (s, t)
        assert plan.n_edges == to_goal[t][s]
        np.testing.assert_array_equal(plan.nodes, fresh.nodes)
        waypoint = plan.nodes[1] if plan.n_edges else plan.nodes[0]
        if plan.n_edges:
            assert ref.has_edge(s, int(waypoint))
            assert to_goal[t][int(waypoint)] == to_goal[t][s] - 1
        expect = int(np.argmin(angle_between(analytic_gamma(p), g.positions[waypoint] - p)))
        assert plan.first_action == fresh.first_action == expect
        assert cached.next_action(p, goal) == expect
    assert hits >= 10 and hits + misses == 40
    if make is right_and_up:  # the brute-force pair order really was exercised
        assert misses > 0 and fallbacks > 0
    tree = cached.goal_tree(int(g_c[0]))
    assert cached.goal_tree(int(g_c[0])) is tree  # reused, not rebuilt


class StepDynamics:
    """Moves the object 1.5 mm along the unit γ of the chosen map (a deterministic toy backend)."""

    control_period = 0.1

    def __init__(self, lib: EnergyMapLibrary, start, drop_after: int | None = None) -> None:
        self.lib, self.p, self.n, self.drop_after = lib, np.asarray(start, float), 0, drop_after

    def observe(self) -> Observation:
        caged = self.drop_after is None or self.n < self.drop_after
        return Observation(position=self.p.copy(), caged=caged)

    def apply(self, action: int) -> Observation:
        g = self.lib.gamma(action, self.p)
        self.p = self.p + 0.0015 * g / np.linalg.norm(g)
        self.n += 1
        return self.observe()

    def reset(self, position, rng):  # pragma: no cover - protocol completeness
        self.p = np.asarray(position, float)
        return self.observe()

    def close(self) -> None:  # pragma: no cover
        pass


def test_run_reaches_the_goal_and_reports_failures():
    lib = bowls()
    g = EnergyGradientGraph.from_library(lib)
    start, goal = [-0.007, 0.021], [0.006, 0.030]
    out = GraphPlanner(g, lib, eta=0.002, max_iter=60).run(StepDynamics(lib, start), goal)
    assert out.status == "success"
    assert np.linalg.norm(out.positions[-1] - goal) <= 0.002
    assert len(out.actions) == len(out.positions) - 1
    # Each step gets closer to the goal on this convex toy: re-planning makes progress.
    assert np.linalg.norm(out.positions[0] - goal) > np.linalg.norm(out.positions[-1] - goal)
    few = GraphPlanner(g, lib, eta=0.002, max_iter=2).run(StepDynamics(lib, start), goal)
    assert few.status == "timeout" and len(few.actions) == 2
    drop = GraphPlanner(g, lib).run(StepDynamics(lib, start, drop_after=1), goal)
    assert drop.status == "dropped" and len(drop.actions) == 1
    lx = plus_x()
    gx = EnergyGradientGraph.from_library(lx)
    stuck = GraphPlanner(gx, lx).run(StepDynamics(lx, [0.005, 0.025]), [-0.005, 0.025])
    assert stuck.status == "no_path" and len(stuck.actions) == 0


def test_bad_input():
    lib = bowls()
    g = EnergyGradientGraph.from_library(lib)
    with pytest.raises(ValueError, match="m must be"):
        GraphPlanner(g, lib, m=0)
    with pytest.raises(ValueError, match="eta"):
        GraphPlanner(g, lib, eta=-1.0)
    with pytest.raises(ValueError, match="maps"):
        GraphPlanner(g, plus_x())
    planner = GraphPlanner(g, lib)
    with pytest.raises(ValueError, match=r"\(x, y\)"):
        planner.plan([0.0, np.nan], [0.0, 0.02])
    with pytest.raises(ValueError, match=r"\(x, y\)"):
        planner.next_action([0.0, 0.02, 0.0], [0.0, 0.02])
    # Off the map grid is a state, not an error: no action.
    assert planner.next_action([0.5, 0.02], [0.0, 0.025]) is None


def test_gamma_all_matches_gamma_including_uncaged_corners():
    """EnergyMapLibrary.gamma_all (one point, all maps), used by L*, equals gamma()."""
    act = np.zeros((6, 2))

    def field(idx, X, Y):  # different bowls, each caged on its own half-disk
        e = (idx + 1) * ((X - 0.001 * idx) ** 2 + (Y - 0.025) ** 2)
        return e, (X - 0.001 * idx) ** 2 + (Y - 0.026) ** 2 <= (0.006 + 0.0005 * idx) ** 2

    lib = EnergyMapLibrary.from_field(field, xs=XS, ys=YS, actuations=act)
    rng = np.random.default_rng(11)
    maps = np.arange(lib.n_maps)
    (x0, x1), (y0, y1) = lib.bounds
    pts = np.vstack([rng.uniform([x0, y0], [x1, y1], size=(300, 2)), [[x1, y1], [x0, y0]]])
    n_nan = 0
    for p in pts:
        ref = lib.gamma(maps, np.broadcast_to(p, (lib.n_maps, 2)))
        np.testing.assert_allclose(lib.gamma_all(p), ref, rtol=1e-12, atol=1e-15)
        n_nan += int(np.isnan(ref).any())
    assert n_nan > 0  # boundary cells with uncaged corners were exercised
    with pytest.raises(ValueError, match="position"):
        lib.gamma_all([x1 + 0.001, y0])
