"""One evaluation harness for every agent on ``T42Caging-v0``.

A :class:`TaskSet` is a fixed, seeded list of (start, goal, episode seed) for one object radius,
drawn once and handed unchanged to every agent: ``reachable=True`` keeps only goals the paper's
validity check accepts (a path exists in the energy-gradient graph), ``reachable=False`` keeps
any caged goal. Each episode resets the env with the task's seed and its start/goal, so process
and observation noise are the same numbers for every agent on the same task.

Metrics per agent (:class:`AgentMetrics`): success rate with a Wilson 95 % interval, steps to
success, path length over straight-line distance, drop, no-path and timeout rates, and the
median decision latency (wall time of one ``predict`` call, ms — reported, never asserted).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

import t42_env  # noqa: F401  (registers T42Caging-v0)
from agents.episode import Agent, Episode, EpisodeTask, Status, run_episode
from agents.planner import GraphPlanner
from t42_env.maps import EnergyMapLibrary
from t42_env.memory import check_memory
from t42_env.registration import DEFAULT_MAX_EPISODE_STEPS, ENV_ID
from t42_env.task import DEFAULT_GOAL_TOLERANCE, T42Task, sample_caged_position

WILSON_Z = 1.959963984540054
"""z of a two-sided 95 % interval."""
MAX_START_DRAWS = 100
"""Starts drawn for one task before giving up on finding one with a reachable goal."""
TASK_BYTES = 1000
"""Memory of one task, bytes, for the memory guard: its entry in the set (start, goal, seed:
40 B) and an agent's episode of it (positions, observations, actions and decision times per
step, ≈ 0.2 kB for the few steps most episodes take, ≈ 5 kB at 100 steps)."""


# ---------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class TaskSet:
    """Fixed episodes: ``starts``, ``goals`` (N, 2) m, per-episode env ``seeds`` (N,); drawn
    from ``seed`` for ``object_radius`` (m); ``reachable`` says goals passed the graph check."""

    object_radius: float
    starts: NDArray[np.float64]
    goals: NDArray[np.float64]
    seeds: NDArray[np.int64]
    reachable: bool
    seed: int

    def __len__(self) -> int:
        return int(self.seeds.size)

    def __getitem__(self, k: int) -> EpisodeTask:
        """Task ``k``: its start, goal (m) and episode seed."""
        return EpisodeTask(self.starts[k], self.goals[k], int(self.seeds[k]))

    def head(self, n: int) -> TaskSet:
        """The first ``n`` tasks (same starts, goals and episode seeds)."""
        return self._take(slice(None, n))

    def farther_than(self, distance: float) -> TaskSet:
        """The tasks whose goal lies more than ``distance`` (m) from their start, in order: the
        episodes that exist at a goal tolerance η = ``distance`` (one within η is won before
        its first step, and the env refuses it)."""
        return self._take(self.straight_line() > distance)

    def _take(self, index: slice | NDArray[np.bool_]) -> TaskSet:
        return TaskSet(object_radius=self.object_radius, starts=self.starts[index],
                       goals=self.goals[index], seeds=self.seeds[index],
                       reachable=self.reachable, seed=self.seed)

    def straight_line(self) -> NDArray[np.float64]:
        """Start-to-goal distance per task, m."""
        return np.linalg.norm(self.goals - self.starts, axis=1)

    def to_json(self) -> dict[str, Any]:
        """The task set as JSON-ready values (floats exact: JSON keeps a float's repr)."""
        return {"object_radius": self.object_radius, "starts": self.starts.tolist(),
                "goals": self.goals.tolist(), "seeds": self.seeds.tolist(),
                "reachable": self.reachable, "seed": self.seed}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> TaskSet:
        """The task set :meth:`to_json` wrote; ``ValueError`` naming what is missing or
        malformed."""
        try:
            starts = np.asarray(data["starts"], dtype=float).reshape(-1, 2)
            goals = np.asarray(data["goals"], dtype=float).reshape(-1, 2)
            seeds = np.asarray(data["seeds"], dtype=np.int64).reshape(-1)
            radius, reachable, seed = (float(data["object_radius"]), bool(data["reachable"]),
                                       int(data["seed"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a task set: {exc!r}") from None
        if not starts.shape[0] == goals.shape[0] == seeds.size:
            raise ValueError(f"task set arrays differ in length: {starts.shape[0]} starts, "
                             f"{goals.shape[0]} goals, {seeds.size} seeds")
        return cls(object_radius=radius, starts=starts, goals=goals, seeds=seeds,
                   reachable=reachable, seed=seed)


def reachable_goal_fn(planner: GraphPlanner) -> Callable[[NDArray, NDArray], bool]:
    """The paper's validity check: ``fn(start, goal)`` is True when the planner finds a path
    between the KNN candidates of start and goal (positions in m)."""

    def fn(start: NDArray, goal: NDArray) -> bool:
        return planner.plan(start, goal) is not None

    return fn


class ReachableGoalSampler:
    """``goal_sampler(rng, start) -> goal`` (m) for the env: a graph node reachable from one of
    the start's KNN candidates (the paper draws goals "corresponding to random nodes in the
    graph"), uniformly, farther than η from the start, jittered by up to a quarter node step,
    and confirmed by the planner's validity check.

    Drawing among reachable nodes instead of rejecting uniform caged goals matters: from starts
    near the palm only a few per cent of the workspace is reachable and rejection sampling runs
    out of draws. When no reachable goal exists at all (the env cannot redraw its start), the
    sampler returns a uniformly drawn caged goal and counts it in ``fallbacks``.
    """

    def __init__(self, planner: GraphPlanner, *, goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
                 max_tries: int = 20) -> None:
        self.planner = planner
        self.goal_tolerance = float(goal_tolerance)
        self.max_tries = int(max_tries)
        self.fallbacks = 0

    def reachable_nodes(self, start: ArrayLike) -> NDArray[np.int64]:
        """Graph nodes reachable from any KNN candidate of ``start`` (m), farther than η."""
        from scipy.sparse import csgraph

        graph = self.planner.graph
        cands, _ = self.planner.candidates(start)
        seen = np.zeros(graph.n_nodes, dtype=bool)
        for c in cands:
            seen[csgraph.breadth_first_order(graph.adjacency, int(c), directed=True,
                                             return_predecessors=False)] = True
        far = np.linalg.norm(graph.positions - np.asarray(start, float), axis=1)
        return np.flatnonzero(seen & (far > self.goal_tolerance))

    def sample(self, rng: np.random.Generator, start: ArrayLike) -> NDArray[np.float64] | None:
        """A reachable goal for ``start``, or ``None`` when there is none."""
        nodes = self.reachable_nodes(start)
        graph, lib = self.planner.graph, self.planner.library
        for _ in range(self.max_tries if nodes.size else 0):
            p = graph.positions[nodes[rng.integers(nodes.size)]]
            g = p + rng.uniform(-0.25, 0.25, size=2) * graph.node_step
            g = g if bool(lib.contains(g)) else p
            if (np.linalg.norm(g - np.asarray(start, float)) > self.goal_tolerance
                    and self.planner.plan(start, g) is not None):
                return g
        return None

    def __call__(self, rng: np.random.Generator, start: NDArray[np.float64]) -> NDArray:
        goal = self.sample(rng, start)
        if goal is None:
            self.fallbacks += 1
            return sample_caged_position(self.planner.library, rng)
        return goal


def make_task_set(
    library: EnergyMapLibrary,
    n_tasks: int,
    *,
    seed: int = 0,
    reachable: bool = True,
    planner: GraphPlanner | None = None,
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    goal_sampler: Callable[[np.random.Generator, NDArray], NDArray | None] | None = None,
) -> TaskSet:
    """Draw ``n_tasks`` (start, goal) pairs from one generator seeded ``seed``: starts uniform
    over the caged workspace (the env's sampler), goals uniform caged farther than η
    (``reachable=False``), from :class:`ReachableGoalSampler` (``reachable=True`` with
    ``planner``: the paper's graph) or from ``goal_sampler(rng, start)`` (``reachable=True``,
    e.g. :class:`agents.mdp.WorldGoalSampler`: reachable in the env's own dynamics); a start
    with no reachable goal is redrawn."""
    if not (isinstance(n_tasks, int | np.integer) and n_tasks >= 1):
        raise ValueError(f"n_tasks must be a positive integer, got {n_tasks!r}")
    if reachable and planner is None and goal_sampler is None:
        raise ValueError("a reachable task set needs the planner whose graph defines "
                         "reachability, or a goal_sampler")
    check_memory(int(n_tasks) * TASK_BYTES, f"a set of {int(n_tasks)} tasks",
                 advice="draw fewer tasks")
    rng = np.random.default_rng(seed)
    sampler = None  # (rng, start) -> goal | None
    if reachable and goal_sampler is not None:
        sampler = goal_sampler
    elif reachable and planner is not None:
        sampler = ReachableGoalSampler(planner, goal_tolerance=goal_tolerance).sample
    task = T42Task(goal_tolerance=goal_tolerance)
    starts, goals = np.zeros((n_tasks, 2)), np.zeros((n_tasks, 2))
    for k in range(n_tasks):
        for _ in range(MAX_START_DRAWS):
            s = task.start_sampler(library, rng)
            g = (task.sample(library, rng, start=s)[1] if sampler is None else sampler(rng, s))
            if g is not None:
                break
        else:
            raise ValueError(f"no start with a reachable goal in {MAX_START_DRAWS} draws")
        starts[k], goals[k] = s, g
    # Episode seeds come from the same generator after the draws: a task set is one seed.
    seeds = rng.integers(0, 2**31 - 1, size=n_tasks, dtype=np.int64)
    return TaskSet(object_radius=library.object_radius, starts=starts, goals=goals, seeds=seeds,
                   reachable=bool(reachable), seed=int(seed))


# ---------------------------------------------------------------------------- metrics
def wilson_interval(successes: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (defaults to 95 %)."""
    if not (isinstance(n, int | np.integer) and n >= 0 and 0 <= successes <= n):
        raise ValueError(f"need 0 ≤ successes ≤ n with n ≥ 0, got {successes}/{n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class AgentMetrics:
    """Aggregate metrics of one agent on one task set (rates in [0, 1], ms, m)."""

    agent: str
    episodes: int
    success_rate: float
    success_ci95: tuple[float, float]
    mean_steps: float | None
    median_steps: float | None
    path_ratio_median: float | None
    drop_rate: float
    no_path_rate: float
    timeout_rate: float
    decision_ms: float
    extra: dict[str, Any] = field(default_factory=dict)

    def row(self) -> dict[str, Any]:
        """The JSON row (``agent``, ``success_rate``, ``mean_steps``, ``drop_rate``,
        ``decision_ms`` first, then the rest)."""
        d = asdict(self)
        d["success_ci95"] = list(self.success_ci95)
        extra = d.pop("extra")
        keys = ("agent", "success_rate", "mean_steps", "drop_rate", "decision_ms")
        return {**{k: d.pop(k) for k in keys}, **d, **extra}


def summarize(agent: str, episodes: Sequence[Episode], tasks: TaskSet) -> AgentMetrics:
    """Aggregate ``episodes`` (in task order) into :class:`AgentMetrics`."""
    n = len(episodes)
    status = np.array([str(e.status) for e in episodes])
    ok = status == Status.SUCCESS
    k = int(ok.sum())
    steps = np.array([e.steps for e in episodes], dtype=float)
    straight = tasks.straight_line()[:n]
    ratio = np.array([e.path_length for e in episodes]) / np.maximum(straight, 1e-12)
    decisions = np.concatenate([e.decision_s for e in episodes]) if n else np.zeros(0)
    return AgentMetrics(
        agent=agent,
        episodes=n,
        success_rate=k / n if n else 0.0,
        success_ci95=wilson_interval(k, n),
        mean_steps=float(steps[ok].mean()) if k else None,
        median_steps=float(np.median(steps[ok])) if k else None,
        path_ratio_median=float(np.median(ratio[ok])) if k else None,
        drop_rate=float(np.mean(status == Status.DROPPED)) if n else 0.0,
        no_path_rate=float(np.mean(status == Status.NO_PATH)) if n else 0.0,
        timeout_rate=float(np.mean(status == Status.TIMEOUT)) if n else 0.0,
        decision_ms=float(np.median(decisions) * 1e3) if decisions.size else 0.0,
    )


# ---------------------------------------------------------------------------- running
def make_eval_env(
    library: EnergyMapLibrary, *, max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
    **env_kwargs: Any,
) -> gym.Env:
    """``T42Caging-v0`` on ``library`` (simulation) for evaluation."""
    return gym.make(ENV_ID, library=library, max_episode_steps=max_episode_steps, **env_kwargs)


def evaluate(
    agent: Agent,
    tasks: TaskSet,
    library: EnergyMapLibrary,
    *,
    name: str = "agent",
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
    env_kwargs: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> tuple[AgentMetrics, list[Episode]]:
    """Run ``agent`` on every task of ``tasks`` (in order) on a fresh simulated env built with
    ``env_kwargs`` (noise, η, …); returns the metrics and the episodes. ``progress``: a bar
    over the tasks on stderr, labelled ``name``."""
    from tqdm.auto import tqdm

    if abs(tasks.object_radius - library.object_radius) > 1e-9:
        raise ValueError(f"task set is for R = {tasks.object_radius * 1e3:g} mm, library for "
                         f"{library.object_radius * 1e3:g} mm")
    env = make_eval_env(library, max_episode_steps=max_episode_steps, **dict(env_kwargs or {}))
    try:
        episodes = [run_episode(env, agent, tasks[k])
                    for k in tqdm(range(len(tasks)), desc=name, unit="task", leave=False,
                                  disable=not progress)]
    finally:
        env.close()
    return summarize(name, episodes, tasks), episodes


def compare(
    agents: Mapping[str, Agent],
    tasks: TaskSet,
    library: EnergyMapLibrary,
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """:func:`evaluate` every agent on the same ``tasks``; one JSON-ready row per agent."""
    return [evaluate(agent, tasks, library, name=name, **kwargs)[0].row()
            for name, agent in agents.items()]


def format_table(rows: Sequence[Mapping[str, Any]], *, markdown: bool = False) -> str:
    """The comparison rows as a fixed-width (or Markdown) table (a row over several ``seeds``
    is named so; its interval is across seeds)."""
    cols = [("agent", "agent", "{}"), ("success_rate", "success", "{:.3f}"),
            ("success_ci95", "95% CI", "[{:.2f}, {:.2f}]"), ("mean_steps", "steps", "{:.1f}"),
            ("path_ratio_median", "path/straight", "{:.2f}"), ("drop_rate", "drop", "{:.3f}"),
            ("no_path_rate", "no path", "{:.3f}"), ("timeout_rate", "timeout", "{:.3f}"),
            ("decision_ms", "ms/decision", "{:.3f}")]

    def cell(row: Mapping[str, Any], key: str, fmt: str) -> str:
        v = row.get(key)
        if key == "agent" and len(row.get("seeds", ())) > 1:  # a mean over seeds
            return f"{v} ({len(row['seeds'])} seeds)"
        if v is None:
            return "–"
        return fmt.format(*v) if isinstance(v, list | tuple) else fmt.format(v)

    table = [[h for _, h, _ in cols]] + [[cell(r, k, f) for k, _, f in cols] for r in rows]
    if markdown:
        lines = ["| " + " | ".join(table[0]) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(r) + " |" for r in table[1:]]
        return "\n".join(lines)
    widths = [max(len(r[i]) for r in table) for i in range(len(cols))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True))
                     for r in table)
