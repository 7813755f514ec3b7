"""Fig. 5: an executed trajectory with re-planning, and the gradients the planner chose from.

Top row: at selected steps, the path planned from the current observation (teal) with its
waypoints (pink), the goal (green) with its success radius η (dashed), the true trajectory
through the step's action (black) and the object. Success is judged, as in the env, on the
*observed* (noisy) position: the last panel marks the final observation, which can lie within
η of the goal while the true centre lies a little outside. Bottom row: at the same steps, the
gradient directions of every map that cages the object there (red), the desired direction
toward the first waypoint (green) and the chosen map's gradient (blue). Positions in mm on the
axes, SI inside.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle
from numpy.typing import ArrayLike, NDArray

from agents.episode import EpisodeTask, Status, run_episode
from agents.evaluation import TaskSet, make_eval_env
from agents.planner import Plan
from agents.policies import GraphPlannerPolicy
from experiments.drawing import MM, draw_object, save, workspace_axes_mm
from t42_env.env import DEFAULT_GOAL_TOLERANCE
from t42_env.maps import EnergyMapLibrary


@dataclass(frozen=True)
class Step:
    """One decision: observed ``position`` (2,) m, the ``plan`` from it, the chosen ``action``,
    ``gradients`` (L, 2) N of every map there, ``caged`` (L,) and whether it ``replanned``
    (the plan is not the rest of the previous one)."""

    position: NDArray[np.float64]
    plan: Plan
    action: int
    gradients: NDArray[np.float64]
    caged: NDArray[np.bool_]
    replanned: bool


@dataclass(frozen=True)
class Trajectory:
    """An executed episode: ``steps``, the true ``positions`` (k + 1, 2) m, ``goal`` (2,) m,
    ``status`` (:class:`~agents.episode.Status`), the ``observed`` positions
    (k + 1, 2) m the policy saw and success was judged on, and the env's ``goal_tolerance``
    η, m."""

    steps: list[Step]
    positions: NDArray[np.float64]
    goal: NDArray[np.float64]
    status: Status
    observed: NDArray[np.float64] | None = None
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE

    @property
    def n_replans(self) -> int:
        """Decisions whose plan left the previous plan's path."""
        return sum(s.replanned for s in self.steps)


class _PlanRecorder:
    """The policy as a :class:`~agents.episode.Planner` that records each decision: the plan
    from the observation, the gradients there and the action (none once it gives up)."""

    def __init__(self, policy: GraphPlannerPolicy, goal: NDArray[np.float64]) -> None:
        self.policy = policy
        self.goal = goal  # the float64 goal (the observation holds it in float32)
        self.steps: list[Step] = []
        self._previous: NDArray[np.int64] | None = None

    def decide(self, observation: dict[str, Any], state: Any = None, episode_start: Any = None,
               deterministic: bool = True) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        lib = self.policy.library
        p = np.asarray(observation["observation"], dtype=float)
        plan = self.policy.planner.plan(p, self.goal)
        action, give_up = self.policy.decide(observation, deterministic=deterministic)
        if plan is None or bool(give_up):
            return action, np.array(True)
        maps = np.arange(lib.n_maps)
        xy = np.broadcast_to(p, (lib.n_maps, 2))
        # Re-planned: the new path is not what remained of the previous one.
        replanned = self._previous is not None and not _is_suffix(plan.nodes, self._previous)
        self.steps.append(Step(p, plan, int(action), lib.gamma(maps, xy), lib.is_caged(maps, xy),
                               bool(replanned)))
        self._previous = plan.nodes
        return action, np.array(False)


def record_trajectory(
    policy: GraphPlannerPolicy,
    start: ArrayLike,
    goal: ArrayLike,
    *,
    seed: int = 0,
    max_steps: int = 100,
    env_kwargs: dict[str, Any] | None = None,
) -> Trajectory:
    """Run ``policy`` from ``start`` to ``goal`` (m) in the simulated env (seeded ``seed``),
    recording every plan and the gradients the action was chosen from."""
    env = make_eval_env(policy.library, max_episode_steps=max_steps, **dict(env_kwargs or {}))
    g = np.asarray(goal, dtype=float)
    recorder = _PlanRecorder(policy, g)
    try:
        episode = run_episode(env, recorder, EpisodeTask(np.asarray(start, float), g, int(seed)))
        tolerance = float(env.unwrapped.task.goal_tolerance)
    finally:
        env.close()
    return Trajectory(recorder.steps, episode.positions, g, episode.status, episode.observed,
                      tolerance)


def _is_suffix(nodes: NDArray[np.int64], previous: NDArray[np.int64]) -> bool:
    """Whether ``nodes`` is ``previous`` from some node on (the object followed the plan)."""
    hit = np.flatnonzero(previous == nodes[0])
    return bool(hit.size) and np.array_equal(previous[hit[0]:], nodes)


def find_example(
    policy: GraphPlannerPolicy, tasks: TaskSet, *, limit: int = 60,
    env_kwargs: dict[str, Any] | None = None,
) -> Trajectory | None:
    """Among the first ``limit`` tasks, the successful trajectory with the most re-plans (then
    the most steps, then the widest sideways travel, as the paper's left-to-right example);
    ``None`` if none succeeds."""
    best, key = None, None
    for k in range(min(limit, len(tasks))):
        t = record_trajectory(policy, tasks.starts[k], tasks.goals[k], seed=int(tasks.seeds[k]),
                              env_kwargs=env_kwargs)
        if t.status != "success":
            continue
        k_t = (t.n_replans, len(t.steps), abs(tasks.goals[k, 0] - tasks.starts[k, 0]))
        if key is None or k_t > key:
            best, key = t, k_t
    return best


def _panel_steps(t: Trajectory, n: int = 4) -> list[int]:
    """Up to ``n`` step indices: the first, the first re-plan and the step after it, the last."""
    k = len(t.steps)
    chosen = [0]
    rep = [i for i, s in enumerate(t.steps) if s.replanned]
    if rep:
        chosen += [rep[0] - 1, rep[0]] if rep[0] - 1 > 0 else [rep[0]]
    chosen.append(k - 1)
    out: list[int] = []
    for i in chosen + list(range(k)):  # fill up with the remaining steps in order
        if 0 <= i < k and i not in out:
            out.append(i)
        if len(out) == n:
            break
    return sorted(out)


def executed(t: Trajectory, i: int) -> NDArray[np.float64]:
    """The true positions (m) up to where decision ``i``'s action left the object
    (``positions[i + 1]``): the panel of the last decision ends where the episode ended."""
    return t.positions[: i + 2]


def plot_trajectory(t: Trajectory, library: EnergyMapLibrary, out: str | Path) -> str:
    """Draw Fig. 5 for ``t`` to ``out`` (PNG); returns the path."""
    if not t.steps:
        raise ValueError("the trajectory has no decisions to draw")
    idx = _panel_steps(t)
    fig, axes = plt.subplots(2, len(idx), figsize=(3.3 * len(idx), 7.0), squeeze=False)
    X, Y = np.meshgrid(library.xs * MM, library.ys * MM, indexing="ij")
    letters = "abcdefgh"
    for col, i in enumerate(idx):
        s = t.steps[i]
        ax = axes[0, col]
        ax.contourf(X, Y, library.caged_any.astype(float), levels=[0.5, 1.5], colors=["#eeeeee"])
        path = s.plan.positions * MM
        ax.plot(path[:, 0], path[:, 1], "-", color="teal", lw=2, label="planned path")
        ax.plot(path[1:-1, 0], path[1:-1, 1], "o", color="hotpink", ms=3, label="waypoints")
        done = executed(t, i) * MM
        ax.plot(done[:, 0], done[:, 1], "k.-", lw=1, ms=3, label="executed (true)")
        # The object as an outline: a filled disk would hide the path it sits on.
        draw_object(ax, s.position, library.object_radius, fc="none", ec="tab:orange", lw=1.2,
                    alpha=0.9, zorder=1)
        ax.plot(*(t.goal * MM), "*", color="green", ms=13, label="goal", zorder=6)
        ax.add_patch(Circle(tuple(t.goal * MM), t.goal_tolerance * MM, fill=False, ec="green",
                            ls="--", lw=0.8, zorder=6))
        if i == len(t.steps) - 1 and t.observed is not None:
            ax.plot(*(t.observed[-1] * MM), "x", color="purple", ms=7, mew=1.5, zorder=7,
                    label="final observation (judged)")
        title = f"({letters[col]}) step {i + 1}" + (", re-planned" if s.replanned else "")
        workspace_axes_mm(ax, title)
        pad = 6.0  # mm around the executed and planned paths
        pts = np.vstack([t.positions * MM] + [q.plan.positions * MM for q in t.steps])
        lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
        half = 0.5 * max(hi - lo)  # square view, same scale in every panel
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        if col in (0, len(idx) - 1):
            ax.legend(fontsize=6, loc="upper left")
        _draw_gradients(axes[1, col], s)
    fig.suptitle(f"Executed trajectory with re-planning, R = {library.object_radius * MM:g} mm "
                 f"({len(t.steps)} actions, {t.n_replans} re-plans, {t.status})\n"
                 f"success = the observed (noisy) position within η = {t.goal_tolerance * MM:g} "
                 "mm of the goal (dashed); the black line is the true centre", fontsize=9)
    fig.tight_layout()
    return save(fig, str(out))


def _draw_gradients(ax: plt.Axes, s: Step) -> None:
    """Unit gradient directions of the caging maps, the desired and the chosen direction."""
    g = s.gradients[s.caged]
    mag = np.linalg.norm(g, axis=1)
    g = g[mag > 0] / mag[mag > 0, None]
    for v in g:
        ax.annotate("", xy=tuple(v), xytext=(0, 0),
                    arrowprops={"arrowstyle": "-", "color": "tab:red", "lw": 0.6, "alpha": 0.6})
    nodes = s.plan.positions
    target = nodes[1] if nodes.shape[0] > 1 else nodes[0]
    want = target - s.position
    want = want / max(np.linalg.norm(want), 1e-12)
    chosen = s.gradients[s.action]
    chosen = chosen / max(np.linalg.norm(chosen), 1e-12)
    for v, c, lab in ((want, "green", "desired"), (chosen, "tab:blue", f"chosen ({s.action})")):
        ax.annotate("", xy=tuple(1.15 * v), xytext=(0, 0),
                    arrowprops={"arrowstyle": "->", "color": c, "lw": 2})
        ax.plot([], [], color=c, lw=2, label=lab)
    ax.plot([], [], color="tab:red", lw=0.8, label=f"{len(g)} caging maps")
    ax.set_xlim(-1.3, 1.3)
    ax.set_ylim(-1.3, 1.3)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title("gradient directions at the object", fontsize=8)
    ax.legend(fontsize=6, loc="lower left")


def plan_following(
    policy: GraphPlannerPolicy, tasks: TaskSet, *, limit: int = 100,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, float]:
    """How well one executed action follows the graph's plan, over the first ``limit`` tasks.

    Per action: whether the object lands on a node of the path planned before it (nearest node
    of V), the distance travelled (mm) and the landing's distance to the nearest path node (mm).
    ``env_kwargs`` defaults to noise-free dynamics, so deviations are the model's, not noise.
    """
    kwargs = {"observation_noise": 0.0, "process_noise": 0.0} if env_kwargs is None \
        else env_kwargs
    graph = policy.planner.graph
    on_path, travel, deviation = [], [], []
    for k in range(min(limit, len(tasks))):
        t = record_trajectory(policy, tasks.starts[k], tasks.goals[k], seed=int(tasks.seeds[k]),
                              env_kwargs=kwargs)
        for i, s in enumerate(t.steps):
            landing = t.positions[i + 1]
            on_path.append(int(graph.nearest_nodes(landing)) in set(s.plan.nodes.tolist()))
            travel.append(float(np.linalg.norm(landing - t.positions[i])))
            deviation.append(float(np.min(np.linalg.norm(s.plan.positions - landing, axis=1))))
    if not on_path:
        return {"actions": 0}
    return {
        "actions": len(on_path),
        "landing_on_planned_path": float(np.mean(on_path)),
        "travel_per_action_mm_mean": float(np.mean(travel) * MM),
        "travel_per_action_mm_median": float(np.median(travel) * MM),
        "edge_length_mm": float(graph.node_step * MM),
        "deviation_from_path_mm_median": float(np.median(deviation) * MM),
        "deviation_from_path_mm_p90": float(np.percentile(deviation, 90) * MM),
    }
