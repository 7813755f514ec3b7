"""Figures of the energy-gradient graph: SCCs (paper Fig. 4), shortest-path-tree sums (Fig. 6) and
a planned path (Fig. 7 style). Matplotlib, Agg backend, positions in mm."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import ArrayLike

from agents.graph import EnergyGradientGraph
from agents.planner import GraphPlanner
from experiments.drawing import save_laid_out
from t42_env.maps import EnergyMapLibrary

_CMAPS = ("Blues", "Oranges", "Greens")


def _axes(library: EnergyMapLibrary, title: str):  # -> (fig, ax)
    fig, ax = plt.subplots(figsize=(5.2, 6.0), dpi=120)
    caged = library.caged_any
    X, Y = np.meshgrid(library.xs * 1e3, library.ys * 1e3, indexing="ij")
    ax.contourf(X, Y, caged.astype(float), levels=[0.5, 1.5], colors=["#f1f1f1"])
    b = library.hand.base_half_separation * 1e3
    ax.plot([-b, b], [0, 0], color="k", lw=2)
    ax.plot([-b, b], [0, 0], "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title, fontsize=9)
    (x0, x1), (_, y1) = library.bounds
    ax.set_xlim(min(x0 * 1e3, -b) - 3, max(x1 * 1e3, b) + 3)
    ax.set_ylim(-3, y1 * 1e3 + 3)
    return fig, ax


def plot_components(
    graph: EnergyGradientGraph, library: EnergyMapLibrary, out: str | Path, *, n: int = 3
) -> Path:
    """The ``n`` largest SCCs, nodes shaded by their edge count (in + out); other nodes grey."""
    comps = graph.strongly_connected_components()
    deg = graph.degree()
    r_mm = library.object_radius * 1e3
    fig, ax = _axes(library, f"{n} largest SCCs, R = {r_mm:g} mm, {graph.kind} graph "
                             f"({graph.n_nodes} nodes, {len(comps)} SCCs)")
    p = graph.positions * 1e3
    ax.scatter(p[:, 0], p[:, 1], s=4, c="#bbbbbb", lw=0, label="other nodes of V")
    vmax = max(int(deg.max()) if deg.size else 1, 1)
    for k, comp in enumerate(comps[:n]):
        ax.scatter(p[comp, 0], p[comp, 1], s=12, c=deg[comp], cmap=_CMAPS[k % 3], vmin=0,
                   vmax=vmax, edgecolors="k", linewidths=0.2,
                   label=f"SCC {k + 1}: {comp.size} nodes")
    ax.legend(fontsize=7, loc="upper right")
    return save_laid_out(fig, out)


def plot_path_lengths(
    graph: EnergyGradientGraph, library: EnergyMapLibrary, out: str | Path
) -> Path:
    """Each start node's summed shortest-path edge length to every node it reaches, divided by
    the largest sum (Fig. 6)."""
    sums, _ = graph.shortest_path_tree_sums()
    norm = sums / sums.max() if sums.size and sums.max() > 0 else sums
    r_mm = library.object_radius * 1e3
    fig, ax = _axes(library, f"normalized summed shortest-path length, R = {r_mm:g} mm")
    p = graph.positions * 1e3
    sc = ax.scatter(p[:, 0], p[:, 1], s=10, c=norm, cmap="viridis", vmin=0, vmax=1, lw=0)
    fig.colorbar(sc, ax=ax, shrink=0.7, label="normalized sum")
    return save_laid_out(fig, out)


def plot_path(
    graph: EnergyGradientGraph, library: EnergyMapLibrary, start_xy: ArrayLike,
    goal_xy: ArrayLike, out: str | Path, *, planner: GraphPlanner | None = None,
) -> Path:
    """The planned node path from ``start_xy`` to ``goal_xy`` (m) over the graph's nodes, with the
    first action's gradient at the continuous start. ``ValueError`` if there is no path."""
    planner = planner or GraphPlanner(graph, library)
    plan = planner.plan(start_xy, goal_xy)
    s = np.asarray(start_xy, dtype=float) * 1e3
    g = np.asarray(goal_xy, dtype=float) * 1e3
    if plan is None:
        raise ValueError(f"no path from ({s[0]:.1f}, {s[1]:.1f}) mm to ({g[0]:.1f}, {g[1]:.1f}) mm "
                         f"on the R = {library.object_radius * 1e3:g} mm graph")
    a = library.actuations[plan.first_action]
    fig, ax = _axes(library, f"planned path, {plan.n_edges} edges, first action "
                             f"{plan.first_action} = a({a[0]:.1f}, {a[1]:.1f})")
    p = graph.positions * 1e3
    ax.scatter(p[:, 0], p[:, 1], s=3, c="#bbbbbb", lw=0)
    q = plan.positions * 1e3
    ax.plot(q[:, 0], q[:, 1], "-", color="teal", lw=1.8, label="path")
    ax.plot(q[1:-1, 0], q[1:-1, 1], "o", color="hotpink", ms=3, label="waypoints")
    ax.plot(*s, "o", color="tab:blue", ms=8, label="start")
    ax.plot(*g, "*", color="green", ms=12, label="goal")
    gam = library.gamma(plan.first_action, np.asarray(start_xy, dtype=float))
    gam = 6.0 * gam / max(np.linalg.norm(gam), 1e-12)
    ax.annotate("", xy=(s[0] + gam[0], s[1] + gam[1]), xytext=(s[0], s[1]),
                arrowprops={"arrowstyle": "->", "color": "tab:blue", "lw": 1.5})
    ax.legend(fontsize=7, loc="upper right")
    return save_laid_out(fig, out)
