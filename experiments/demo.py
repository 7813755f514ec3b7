"""``t42 demo``: a first result in minutes, on the default simulation (no hardware).

One object and what the paper builds for it, in the order a reader meets it:

1. its library of 100 energy maps (built once, then loaded from the cache) and Fig. 1, one map
   with its gradient field and the hand at equilibrium;
2. the paper's energy-gradient graph and its strongly connected components (Fig. 4);
3. the deployable planner (``mdp-servo``, the best in ``t42 report``) and the paper's planner
   (``graph``, Algorithm 1) on the same handful of seeded tasks whose goals pass the paper's
   validity check, a small table and one figure of the executed trajectories.

The full comparison (every agent, three radii, the RL baselines, the twin and robustness
worlds, the sensitivity tables) is ``t42 report``; :data:`NEXT_STEPS` says so at the end.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.episode import Episode
from agents.evaluation import TaskSet, evaluate, format_table
from agents.registry import make_agent
from experiments.report import json_default, setup_radius
from experiments.status import Status
from t42_env.env import DEFAULT_GOAL_TOLERANCE
from t42_env.maps import DEFAULT_GRID_SPACING, EnergyMapLibrary


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs: one radius (mm) on one map grid (mm), ``tasks`` seeded tasks
    (seed ``task_seed``) and ``agents`` by their registry names (:mod:`agents.registry`)."""

    radius_mm: float = 18.0
    grid_mm: float = DEFAULT_GRID_SPACING * 1e3
    tasks: int = 10
    task_seed: int = 0
    agents: tuple[str, ...] = ("mdp-servo", "graph")
    trajectory_panels: int = 4
    """Tasks drawn in the trajectory figure (the first ones)."""


DEMO = DemoConfig()
"""The demo ``t42 demo`` runs."""

NEXT_STEPS = (
    ("t42 report", "the full comparison: every agent (RL included) on 18, 22 and 27 mm, the "
                   "MuJoCo twin, robustness and sensitivity tables (see README)"),
    ("t42 report --big", "the same at full size (hours; on local Ray)"),
    ("t42 compare --radius-mm 18 --episodes 100 --no-rl", "the planners alone on 100 tasks"),
    ("t42 -h", "every command"),
)
"""What to run after the demo: (command, what it gives)."""


def run_demo(out: str | Path, config: DemoConfig = DEMO, *, progress: bool = True
             ) -> dict[str, Any]:
    """Run the demo into ``out``: ``fig1_energy_map.png``, ``fig4_components.png``,
    ``trajectories.png``, ``demo.md`` (the table) and ``demo.json`` (configuration, graph
    statistics, one row per agent, the figures, wall time s). Status lines on stderr with
    ``progress``. Returns what ``demo.json`` holds."""
    from experiments.energy_figures import plot_energy_map
    from experiments.graph_figures import plot_components

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    status = Status(progress)
    setup = setup_radius(config.radius_mm, config.tasks, grid_mm=config.grid_mm,
                         task_seed=config.task_seed, progress=status)
    lib, graph = setup.library, setup.graph_policy.planner.graph
    figures = {"energy_map": plot_energy_map(lib, (0.4, 0.4), str(out / "fig1_energy_map.png"))}
    stats = graph.statistics()
    status(f"graph: {stats['n_nodes']} nodes, {stats['n_edges']} edges, {stats['n_scc']} "
           f"strongly connected components, the largest {stats['largest_scc_fraction']:.0%} "
           "of the nodes")
    figures["components"] = str(plot_components(graph, lib, out / "fig4_components.png"))
    rows, episodes = [], {}
    for name in config.agents:
        status(f"{name}: building the planner" + (" (its sampled MDP: about half a minute)"
                                                  if "mdp" in name else ""))
        agent = make_agent(name, setup.graph_policy, seed=config.task_seed)
        status(f"{name}: {len(setup.reachable)} tasks")
        metrics, eps = evaluate(agent, setup.reachable, lib, name=name, progress=progress)
        rows.append(metrics.row())
        episodes[name] = eps
    figures["trajectories"] = plot_episodes(lib, setup.reachable, episodes,
                                            out / "trajectories.png",
                                            panels=config.trajectory_panels)
    graph_summary = {k: stats[k] for k in ("n_nodes", "n_edges", "n_scc", "scc_sizes",
                                           "largest_scc_fraction")}
    result = {"config": asdict(config), "library": _library_summary(lib),
              "graph": graph_summary, "rows": rows, "figures": figures,
              "seconds": round(time.perf_counter() - t0, 1)}
    (out / "demo.md").write_text(demo_markdown(result) + "\n")
    (out / "demo.json").write_text(json.dumps(result, indent=1, default=json_default) + "\n")
    return result


def _library_summary(lib: EnergyMapLibrary) -> dict[str, Any]:
    return {"n_maps": lib.n_maps, "radius_mm": lib.object_radius * 1e3,
            "grid_mm": lib.grid_spacing * 1e3, "grid_shape": [int(lib.xs.size),
                                                              int(lib.ys.size)],
            "build_seconds": round(lib.build_seconds, 1)}


def demo_markdown(result: Mapping[str, Any]) -> str:
    """The demo's table with one sentence of context (what ``demo.md`` holds)."""
    c, g = result["config"], result["graph"]
    return (f"# t42 demo: R = {c['radius_mm']:g} mm, {c['tasks']} reachable tasks "
            f"(seed {c['task_seed']})\n\n"
            f"Graph: {g['n_nodes']} nodes, {g['n_scc']} strongly connected components, the "
            f"largest {g['largest_scc_fraction']:.1%} of the nodes.\n\n"
            f"{format_table(result['rows'], markdown=True)}\n\n"
            f"{result['seconds']:.0f} s. The full comparison: `t42 report`.")


def plot_episodes(library: EnergyMapLibrary, tasks: TaskSet,
                  episodes: Mapping[str, Sequence[Episode]], out: str | Path, *,
                  panels: int = 4) -> str:
    """The first ``panels`` tasks, one panel each: every agent's true object path from the
    start (square) toward the goal (star, η dashed) over the caged workspace (grey), its
    status in the legend. Returns the PNG path."""
    from matplotlib.patches import Circle

    from experiments.drawing import MM, plt, save, workspace_axes_mm

    n = min(panels, len(tasks))
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.6), squeeze=False)
    X, Y = np.meshgrid(library.xs * MM, library.ys * MM, indexing="ij")
    for k, ax in enumerate(axes[0]):
        ax.contourf(X, Y, library.caged_any.astype(float), levels=[0.5, 1.5],
                    colors=["#eeeeee"])
        start, goal = tasks.starts[k] * MM, tasks.goals[k] * MM
        for j, (name, eps) in enumerate(episodes.items()):
            p = eps[k].positions * MM
            ax.plot(p[:, 0], p[:, 1], ".-", color=f"C{j}", lw=1.2, ms=3,
                    label=f"{name}: {eps[k].status} ({eps[k].steps})")
        ax.plot(*start, "ks", ms=6)
        ax.plot(*goal, "*", color="green", ms=12)
        ax.add_patch(Circle(tuple(goal), DEFAULT_GOAL_TOLERANCE * MM, fill=False, ec="green",
                            ls="--", lw=0.8))
        workspace_axes_mm(ax, f"task {k}")
        pts = np.vstack([start, goal, *(eps[k].positions * MM for eps in episodes.values())])
        lo, hi = pts.min(axis=0) - 8.0, pts.max(axis=0) + 8.0
        half, mid = 0.5 * max(hi - lo), 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.legend(fontsize=6, loc="upper left")
    fig.suptitle(f"Executed trajectories (true centre), R = {library.object_radius * MM:g} mm: "
                 "start ■, goal ★ with η dashed; legend: how each episode ended (steps)",
                 fontsize=9)
    fig.tight_layout()
    return save(fig, str(out))

