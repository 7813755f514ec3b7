"""Benchmark of the energy-gradient graph, its planner and the sampled MDPs, printed as JSON.

Side by side in one run on the same graph: build time; the full analysis (every shortest-path
tree + SCC) with scipy.sparse.csgraph vs networkx, and their ratio; median ``next_action``
latency after the first call for a goal; the node MDP's and the (node, servo pair) MDP's build,
solve per goal and decision (the servo MDP also with ``--servo-samples`` per row, default 4,
beside the planner's 8); the noise-free flow search (``agents.flow_search``) per query.
Targets (issues 3, 13): build ≤ 1 s, analysis ≥ 20× faster than networkx and ≤ 3 s,
next_action ≤ 200 µs; an MDP build ≤ 30 s, a decision ≤ 1 ms.

    T42_CACHE_DIR=/tmp/t42 .venv/bin/python benchmarks/bench_graph.py [--radius-mm 18]
        [--node-mm 2] [--servo-node-mm 2] [--servo-samples 4 16] [--queries 200] [--seed 0]
        [--library physical|synthetic]

``--library synthetic`` keeps the physical library's grid and caged workspace but replaces the
energies by 100 quadratic bowls whose minima tile the workspace: a graph of the same size that is
strongly connected, where every source reaches every node (the physical graph is nearly acyclic
and each source reaches ≈25 % of it, which flatters networkx).
"""

from __future__ import annotations

import argparse
import json
import time

import networkx as nx
import numpy as np

from agents.graph import EnergyGradientGraph
from agents.planner import GraphPlanner
from experiments.inputs import load_library
from t42_env.maps import EnergyMapLibrary


def bowl_twin(lib: EnergyMapLibrary, stiffness: float = 100.0) -> EnergyMapLibrary:
    """Same grid and caged set as ``lib``; map l is ½k|p − c_l|² (k in N/m) with the minima
    c_l on a 10 × 10 grid over the caged workspace's bounding box."""
    caged = lib.caged_any
    X, Y = np.meshgrid(lib.xs, lib.ys, indexing="ij")
    cx = np.linspace(X[caged].min(), X[caged].max(), 10)
    cy = np.linspace(Y[caged].min(), Y[caged].max(), 10)
    c = np.stack(np.meshgrid(cx, cy, indexing="ij"), -1).reshape(-1, 2)[: lib.n_maps]

    def field(idx, Xg, Yg):
        ci = c[idx[:, 0, 0]]
        e = 0.5 * stiffness * ((Xg - ci[:, 0, None, None]) ** 2 + (Yg - ci[:, 1, None, None]) ** 2)
        return e, np.broadcast_to(caged, e.shape)

    return EnergyMapLibrary.from_field(field, xs=lib.xs, ys=lib.ys, actuations=lib.actuations,
                                       hand=lib.hand, object_radius=lib.object_radius)


def _best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _time_mdp(build, policy_cls, queries, decision) -> dict:
    """Build an MDP, then per (start, goal) query its solve time and one decision's time (the
    goal's solution cached first, as within an episode). ``decision(mdp, policy, start, goal)``
    returns the decision to time as a no-argument call, or ``None`` to skip the query."""
    t0 = time.perf_counter()
    mdp = build()
    build_seconds = time.perf_counter() - t0
    policy = policy_cls(mdp)
    solves, decisions = [], []
    for start, goal in queries:
        solves.append(mdp.solve(goal).solve_seconds)
        policy.values(goal)  # cached from here on
        call = decision(mdp, policy, start, goal)
        if call is None:
            continue
        t0 = time.perf_counter()
        call()
        decisions.append(time.perf_counter() - t0)
    out = {"rows": mdp.n_rows, "samples": mdp.samples, "build_seconds": build_seconds,
           "solve_per_goal_median_seconds": float(np.median(solves)),
           "decision_median_ms": float(np.median(decisions) * 1e3)}
    if hasattr(mdp, "n_states"):
        out["states"] = mdp.n_states
    return out


def main() -> None:
    """Run the benchmark and print one JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius-mm", type=float, default=18.0)
    ap.add_argument("--node-mm", type=float, default=2.0)
    ap.add_argument("--servo-node-mm", type=float, default=None,
                    help="the servo MDP's node spacing (default: its own, servo_node_step)")
    ap.add_argument("--servo-samples", type=int, nargs="*", default=[4],
                    help="other samples per row to time the servo MDP with, side by side with "
                         "the planner's default (default: 4, the count before it was 8)")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--library", choices=("physical", "synthetic"), default="physical")
    args = ap.parse_args()
    lib = load_library(args.radius_mm)
    if args.library == "synthetic":
        lib = bowl_twin(lib)
    build = _best_of(lambda: EnergyGradientGraph.from_library(lib, node_step=args.node_mm * 1e-3),
                     3)
    g = EnergyGradientGraph.from_library(lib, node_step=args.node_mm * 1e-3)

    def ours() -> tuple:
        return g.strongly_connected_components(), g.shortest_path_tree_sums()

    ref = g.to_networkx()

    def theirs() -> tuple:
        comps = list(nx.strongly_connected_components(ref))
        sums = {u: sum(d.values()) for u, d in
                nx.all_pairs_dijkstra_path_length(ref, weight="length")}
        return comps, sums

    t_ours = _best_of(ours, 3)
    t_nx = _best_of(theirs, 1)
    # Same answers, so the comparison is fair.
    (comps, (sums, _)), (nx_comps, nx_sums) = ours(), theirs()
    agree = (len(comps) == len(nx_comps)
             and np.allclose(sums, [nx_sums[u] for u in range(g.n_nodes)]))

    planner = GraphPlanner(g, lib)
    rng = np.random.default_rng(args.seed)
    pts = g.positions[rng.integers(0, g.n_nodes, (args.queries, 2))]
    pts = pts + rng.uniform(-0.0005, 0.0005, pts.shape)  # continuous, off the nodes
    (x0, x1), (y0, y1) = lib.bounds
    pts = np.clip(pts, [x0, y0], [x1, y1])
    lat, first = [], []
    for start, goal in pts:
        t0 = time.perf_counter()
        planner.next_action(start, goal)  # first call for this goal: builds the reverse BFS
        first.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        planner.next_action(start + 1e-4, goal)
        lat.append(time.perf_counter() - t0)
    # The sampled MDPs (issue 13) side by side: build, one goal's solve, a decision.
    from agents.mdp import MDPPolicy, SampledMDP
    from agents.servo_mdp import (
        DEFAULT_NOISE_MARGIN,
        DEFAULT_SERVO_SAMPLES,
        ServoMDP,
        ServoMDPPolicy,
        planning_params,
        servo_node_step,
    )
    from t42_env.dynamics import FlowParams

    queries = pts[: max(1, args.queries // 10)]
    node_mdp = _time_mdp(lambda: SampledMDP.build(lib, node_step=args.node_mm * 1e-3), MDPPolicy,
                         queries, lambda mdp, policy, s, g: lambda: policy.action(s, g))

    def servo_decision(mdp, policy, start, goal):  # from the state the env resets to
        state = mdp.start_state(start)
        return None if state < 0 else (
            lambda: policy.action(start, goal, lib.actuations[mdp.state_pair[state]]))

    # The planner's MDP as the registry builds it: its own node spacing (finer than the graph's),
    # for the noise margin × the env's noise.
    servo_node_mm = (servo_node_step(lib) * 1e3 if args.servo_node_mm is None
                     else args.servo_node_mm)
    def servo_timing(samples: int) -> dict:
        return _time_mdp(
            lambda: ServoMDP.build(lib, node_step=servo_node_mm * 1e-3, samples=samples,
                                   params=planning_params(FlowParams(), DEFAULT_NOISE_MARGIN)),
            ServoMDPPolicy, queries, servo_decision)

    servo_mdp = servo_timing(DEFAULT_SERVO_SAMPLES)
    servo_others = {str(k): servo_timing(k) for k in args.servo_samples
                    if k != DEFAULT_SERVO_SAMPLES}
    # The noise-free flow search that confirms world-reachable goals, on the same queries.
    from agents.flow_search import FlowSearch

    search = FlowSearch(lib)
    found = [search.search(s, g) for s, g in queries]
    hit = [r.seconds for r in found if r.reached]
    miss = [r.seconds for r in found if not r.reached]
    flow_search = {
        "queries": len(found), "reached": len(hit),
        "reached_median_s": float(np.median(hit)) if hit else None,
        "unreached_median_s": float(np.median(miss)) if miss else None,
        "max_s": float(max(r.seconds for r in found)),
        "max_states": int(max(r.states for r in found)),
    }
    print(json.dumps({
        "library": args.library, "radius_mm": args.radius_mm, "node_mm": args.node_mm,
        "largest_scc_fraction": g.strongly_connected_components()[0].size / g.n_nodes,
        "n_nodes": g.n_nodes, "n_edges": g.n_edges,
        "build_seconds": build,
        "analysis_seconds_csgraph": t_ours,
        "analysis_seconds_networkx": t_nx,
        "analysis_speedup": t_nx / t_ours,
        "analysis_results_agree": bool(agree),
        "next_action_first_call_median_us": float(np.median(first) * 1e6),
        "next_action_median_us": float(np.median(lat) * 1e6),
        "next_action_p90_us": float(np.percentile(lat, 90) * 1e6),
        "mdp": node_mdp,
        "servo_mdp": {"node_mm": servo_node_mm, **servo_mdp},
        "servo_mdp_other_samples": servo_others,
        "flow_search": flow_search,
        "targets": {"build_seconds": 1.0, "analysis_seconds": 3.0, "analysis_speedup": 20.0,
                    "next_action_median_us": 200.0, "mdp_build_seconds": 30.0,
                    "mdp_decision_median_ms": 1.0},
    }))


if __name__ == "__main__":
    main()
