"""Energy-gradient graph (agents/graph.py) on small synthetic libraries with exact answers."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest

from agents.graph import (
    EnergyGradientGraph,
    angle_between,
    node_axes,
)
from t42_env import testing
from t42_env.actions import actuation_pairs, mirror_action
from t42_env.maps import EnergyMapLibrary

XS = np.arange(-10, 11) * 1e-3  # m, 1 mm map grid
YS = 0.018 + np.arange(16) * 1e-3


def uniform_library(angles_deg, *, force=0.5, caged=None, xs=XS, ys=YS) -> EnergyMapLibrary:
    """Maps with linear energy M_l = −F·(u_l · p): γ_l = F·u_l everywhere (exact under finite
    differences), u_l at ``angles_deg`` from +x."""
    u = np.array([[math.cos(math.radians(a)), math.sin(math.radians(a))] for a in angles_deg])

    def field(idx, X, Y):
        ul = u[idx[:, 0, 0]]
        energy = -force * (ul[:, 0, None, None] * X + ul[:, 1, None, None] * Y)
        mask = np.ones_like(energy, dtype=bool) if caged is None else caged(X, Y) & (idx >= 0)
        return energy, mask

    return EnergyMapLibrary.from_field(field, xs=xs, ys=ys, actuations=np.zeros((len(u), 2)))


def edge_set(g: EnergyGradientGraph) -> set[tuple[tuple[int, int], tuple[int, int]]]:
    """Edges as pairs of node-grid indices."""
    return {(tuple(g.grid_index[s]), tuple(g.grid_index[d])) for s, d in zip(g.src, g.dst,
                                                                              strict=True)}


def all_grid_edges(gx, gy, offsets):
    out = set()
    for i in range(gx.size):
        for j in range(gy.size):
            for di, dj in offsets:
                if 0 <= i + di < gx.size and 0 <= j + dj < gy.size:
                    out.add(((i, j), (i + di, j + dj)))
    return out


def test_uniform_gradient_gives_exact_edge_set():
    lib = uniform_library([0.0])  # γ = +x everywhere
    g = EnergyGradientGraph.from_library(lib, node_step=0.002)
    gx, gy = node_axes(lib, 0.002)
    assert edge_set(g) == all_grid_edges(gx, gy, [(1, 0)])
    assert g.n_nodes == gx.size * gy.size  # every node touches an edge
    assert np.all(g.best_action == 0)
    np.testing.assert_allclose(g.best_cost, 0.0, atol=1e-7)
    np.testing.assert_allclose(g.adjacency.data, 0.002)


def test_two_maps_union_and_actions():
    lib = uniform_library([90.0, 135.0])  # +y and up-left
    g = EnergyGradientGraph.from_library(lib, node_step=0.002)
    gx, gy = node_axes(lib, 0.002)
    assert edge_set(g) == all_grid_edges(gx, gy, [(0, 1), (-1, 1)])
    for e in range(g.n_edges):
        di, dj = g.grid_index[g.dst[e]] - g.grid_index[g.src[e]]
        expect = 0 if (di, dj) == (0, 1) else 1
        assert np.flatnonzero(g.edge_actions[e]).tolist() == [expect]
        assert g.best_action[e] == expect
    # edge_index and actions() agree with the edge arrays.
    e = 7
    assert g.edge_index(int(g.src[e]), int(g.dst[e])) == e
    with pytest.raises(ValueError, match="no edge"):
        g.edge_index(int(g.src[e]), int(g.src[e]))


@pytest.mark.parametrize(
    ("angle", "epsilon", "offsets"),
    [
        (30.0, 22.5, [(1, 1)]),  # 30° from +x, 15° from the diagonal
        (30.0, 29.9, [(1, 1)]),
        (30.0, 30.0, [(1, 0), (1, 1)]),  # the ε boundary is inclusive
        (22.5, 22.5, [(1, 0), (1, 1)]),  # a tie claims both neighbours
        (22.5, 22.4, []),  # inside the gap between neighbours: no edge at all
        (10.0, 60.0, [(1, 0), (1, 1), (1, -1)]),
    ],
)
def test_epsilon_limits(angle, epsilon, offsets):
    lib = uniform_library([angle])
    g = EnergyGradientGraph.from_library(lib, node_step=0.002, epsilon=math.radians(epsilon))
    gx, gy = node_axes(lib, 0.002)
    assert edge_set(g) == all_grid_edges(gx, gy, offsets)
    if offsets:
        d = g.positions[g.dst] - g.positions[g.src]
        best = angle_between(d, [math.cos(math.radians(angle)), math.sin(math.radians(angle))])
        np.testing.assert_allclose(g.best_cost, best, atol=1e-9)


def test_caged_mask_and_gradient_threshold():
    # Only x < 4.5 mm is caged: no edge enters or leaves the uncaged strip.
    lib = uniform_library([0.0], caged=lambda X, Y: X < 0.0045)
    g = EnergyGradientGraph.from_library(lib, node_step=0.002)
    assert np.all(g.positions[:, 0] < 0.0045)
    gx, gy = node_axes(lib, 0.002)
    inside = int(np.sum(gx < 0.0045))
    expect = {e for e in all_grid_edges(gx, gy, [(1, 0)]) if e[1][0] < inside}
    assert edge_set(g) == expect
    # |γ| = 0.5 N: a 0.6 N threshold removes every edge, 0.4 N none.
    assert EnergyGradientGraph.from_library(lib, min_gradient=0.6).n_edges == 0
    assert EnergyGradientGraph.from_library(lib, min_gradient=0.4).n_edges == len(expect)


def test_zero_gradient_makes_no_edges():
    lib = EnergyMapLibrary.from_field(
        lambda idx, X, Y: (0.0 * X + 0.0 * idx, np.ones_like(X * idx, dtype=bool)),
        xs=XS, ys=YS, actuations=np.zeros((3, 2)),
    )
    g = EnergyGradientGraph.from_library(lib)
    assert g.n_nodes == 0 and g.n_edges == 0
    stats = g.statistics()
    assert stats["scc_sizes"] == [] and stats["reachable_pair_fraction"] == 0.0


def bowl_library(values=(0.25, 0.5, 0.75, 1.0), k=10.0) -> EnergyMapLibrary:
    """Mirror-symmetric quadratic bowls: map (a, b) has its minimum at
    c = (20 mm·(b − a), 18 mm + 16 mm·(a + b) / 2), so M_(a,b)(x, y) = M_(b,a)(−x, y); caged
    inside a disk of radius 14 mm around (0, 27 mm)."""
    act = actuation_pairs(values)
    c = np.stack([0.02 * (act[:, 1] - act[:, 0]), 0.018 + 0.008 * (act[:, 0] + act[:, 1])], -1)
    return testing.bowl_library(c, xs=XS, ys=YS, actuations=act, stiffness=k,
                                cage=((0.0, 0.027), 0.014))


def test_mirror_symmetry():
    values = (0.25, 0.5, 0.75, 1.0)
    lib = bowl_library(values)
    g = EnergyGradientGraph.from_library(lib, node_step=0.001)
    assert g.n_edges > 0
    gx, _ = node_axes(lib, 0.001)
    mirror = {tuple(ij): n for n, ij in enumerate(g.grid_index)}
    nx_ = gx.size
    for e in range(g.n_edges):
        (i, j), (k, m) = g.grid_index[g.src[e]], g.grid_index[g.dst[e]]
        ms, md = mirror[(nx_ - 1 - i, j)], mirror[(nx_ - 1 - k, m)]
        em = g.edge_index(ms, md)
        mirrored = np.sort(mirror_action(np.flatnonzero(g.edge_actions[e]), values))
        np.testing.assert_array_equal(np.flatnonzero(g.edge_actions[em]), mirrored)
        np.testing.assert_allclose(g.best_cost[em], g.best_cost[e], atol=1e-7)  # arccos near 1


def test_analysis_matches_networkx():
    lib = bowl_library()
    g = EnergyGradientGraph.from_library(lib, node_step=0.002, epsilon=math.radians(15))
    ref = g.to_networkx()
    assert ref.number_of_nodes() == g.n_nodes and ref.number_of_edges() == g.n_edges
    for u, v, data in list(ref.edges(data=True))[:50]:
        assert data["actions"] == g.actions(u, v).tolist()
        assert data["length"] == pytest.approx(np.linalg.norm(g.positions[u] - g.positions[v]))
    # SCCs: same partition, ours sorted by size.
    ours = g.strongly_connected_components()
    assert sorted(map(frozenset, (c.tolist() for c in ours)), key=sorted) == sorted(
        map(frozenset, nx.strongly_connected_components(ref)), key=sorted
    )
    assert [c.size for c in ours] == sorted((c.size for c in ours), reverse=True)
    assert len(ours) > 1  # the test graph is not trivially one component
    # Shortest-path-tree sums (Dijkstra on edge length, and BFS hops) and reach counts.
    sums, reach = g.shortest_path_tree_sums()
    hops, reach_h = g.shortest_path_tree_sums(weight="hops")
    for u in range(0, g.n_nodes, 7):
        d = nx.single_source_dijkstra_path_length(ref, u, weight="length")
        assert sums[u] == pytest.approx(sum(d.values()), rel=1e-12)
        assert reach[u] == reach_h[u] == len(d) - 1
        assert hops[u] == sum(nx.single_source_shortest_path_length(ref, u).values())
    stats = g.statistics()
    n = g.n_nodes
    pairs = sum(len(nx.descendants(ref, u)) for u in ref)
    assert stats["reachable_pair_fraction"] == pytest.approx(pairs / (n * (n - 1)))
    assert stats["largest_scc_fraction"] == pytest.approx(ours[0].size / n)
    deg = g.degree()
    assert all(deg[u] == ref.in_degree(u) + ref.out_degree(u) for u in ref)


def test_bowl_graph_flows_downhill_per_map():
    """Along an edge made by map l the object gets closer to l's minimum (γ points at it)."""
    lib = bowl_library()
    g = EnergyGradientGraph.from_library(lib, node_step=0.002)
    c = np.stack([0.02 * (lib.actuations[:, 1] - lib.actuations[:, 0]),
                  0.018 + 0.008 * lib.actuations.sum(axis=1)], -1)
    e, m = np.nonzero(g.edge_actions)
    before = np.linalg.norm(g.positions[g.src[e]] - c[m], axis=1)
    after = np.linalg.norm(g.positions[g.dst[e]] - c[m], axis=1)
    # Moving one step within 22.5° of the direction to the minimum: closer, unless the minimum
    # is within one step.
    assert np.all((after < before) | (before < 0.003))


def test_bad_parameters():
    lib = uniform_library([0.0])
    with pytest.raises(ValueError, match="node_step"):
        EnergyGradientGraph.from_library(lib, node_step=0.0005)
    with pytest.raises(ValueError, match="epsilon"):
        EnergyGradientGraph.from_library(lib, epsilon=0.0)
    with pytest.raises(ValueError, match="min_gradient"):
        EnergyGradientGraph.from_library(lib, min_gradient=-1.0)
    g = EnergyGradientGraph.from_library(lib)
    with pytest.raises(ValueError, match="degree kind"):
        g.degree("both")
    with pytest.raises(ValueError, match="weight"):
        g.shortest_path_tree_sums(weight="time")


# ---------------------------------------------------------------------------- flow graph
def test_flow_graph_edges_go_where_the_flow_lands():
    lib = uniform_library([0.0], caged=lambda X, Y: X < 0.0045)

    def jump(maps, xy):  # +5.2 mm in x: lands 0.8 mm short of the third node, 2.6 node steps
        out = xy + np.array([0.0052, 0.0])
        return out, out[:, 0] < 0.0045

    g = EnergyGradientGraph.from_flow(lib, jump, node_step=0.002)
    gx, gy = node_axes(lib, 0.002)
    inside = int(np.sum(gx < 0.0045))
    expect = {e for e in all_grid_edges(gx, gy, [(3, 0)]) if e[1][0] < inside}
    assert edge_set(g) == expect
    np.testing.assert_allclose(g.best_cost, 0.0008, atol=1e-12)
    assert g.kind == "flow" and g.statistics()["epsilon_deg"] is None


def test_default_flow_graph_uses_the_env_dynamics():
    """With |γ| = 50 N the env's flow runs at v_max (0.05 m/s) for 0.2 s: 10 mm = 5 node steps;
    with 0.5 N it crawls μ·|γ|·T = 0.5 mm and lands back on its own node: no edge."""
    from t42_env.dynamics import FlowParams

    p = FlowParams()
    travel = min(p.mobility * 50.0, p.max_speed) * p.control_period
    assert travel == pytest.approx(0.010)
    lib = uniform_library([0.0], force=50.0, xs=np.arange(-20, 21) * 1e-3)
    g = EnergyGradientGraph.from_flow(lib, node_step=0.002)
    gx, gy = node_axes(lib, 0.002)
    # Landing exactly on the map grid's edge counts as leaving it (dropped): no edge there.
    expect = {e for e in all_grid_edges(gx, gy, [(5, 0)]) if e[1][0] < gx.size - 1}
    assert edge_set(g) == expect
    np.testing.assert_allclose(g.best_cost, 0.0, atol=1e-6)
    assert EnergyGradientGraph.from_flow(uniform_library([0.0], force=0.5)).n_edges == 0


def test_flow_edges_follow_the_servo_ramp_from_the_assumed_actuation():
    """A bowl whose minimum moves with the left command (x = 20 mm × (a_left − 0.55)): with the
    servos already at l's pair ("commanded") the object slides toward l's minimum; starting from
    the loosest caging pair (0.1, 0.1: minimum far left) and ramping, it travels less far right.
    Each edge lands where the env's own flow (flow_step from that actuation) puts the object."""
    from t42_env.dynamics import flow_step

    pairs = actuation_pairs()

    def field(idx, X, Y):
        cx = 0.02 * (pairs[idx[:, 0, 0], 0] - 0.55)[:, None, None]
        return 500.0 * (X - cx) ** 2 + 0.0 * Y, np.ones(np.broadcast_shapes(idx.shape, X.shape),
                                                       dtype=bool)

    lib = EnergyMapLibrary.from_field(field, xs=XS, ys=YS, actuations=pairs)
    far_right = 90  # (1.0, 0.1): minimum at x = +9 mm
    landing = {}
    for held in ("commanded", "loosest"):
        g = EnergyGradientGraph.from_flow(lib, node_step=0.002, held_actuation=held)
        src = int(np.argmin(np.linalg.norm(g.positions - [-0.008, 0.024], axis=1)))
        start = None if held == "commanded" else [[0.1, 0.1]]
        out, _ = flow_step(lib, g.positions[src][None], np.array([far_right]), actuations=start)
        landing[held] = out[0, 0]
        on_edge = (g.src == src) & g.edge_actions[:, far_right]
        assert on_edge.sum() == 1
        dst = g.dst[on_edge][0]
        assert np.linalg.norm(g.positions[dst] - out[0]) <= 0.001 + 1e-12  # its nearest node
    assert landing["loosest"] < landing["commanded"] - 0.001
    with pytest.raises(ValueError, match="held_actuation"):
        EnergyGradientGraph.from_flow(lib, held_actuation="previous")


def test_physical_graph_is_mirror_symmetric(lib18_coarse):
    """M_(a,b)(x, y) = M_(b,a)(−x, y) makes the graph of the physical 18 mm maps its own mirror
    image with mirrored actions (2 mm map grid, so every node is a map node)."""
    lib = lib18_coarse
    g = EnergyGradientGraph.from_library(lib, node_step=lib.grid_spacing)
    assert g.n_edges > 0
    gx, _ = node_axes(lib, lib.grid_spacing)
    node = {tuple(ij): n for n, ij in enumerate(g.grid_index)}
    values = lib.actuation_values
    for e in range(g.n_edges):
        (i, j), (k, m) = g.grid_index[g.src[e]], g.grid_index[g.dst[e]]
        em = g.edge_index(node[(gx.size - 1 - i, j)], node[(gx.size - 1 - k, m)])
        mirrored = np.sort(mirror_action(np.flatnonzero(g.edge_actions[e]), values))
        np.testing.assert_array_equal(np.flatnonzero(g.edge_actions[em]), mirrored)
