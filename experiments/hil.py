"""``t42 hil``: agents on the emulated hand, through the real SDK and the ArUco tracker.

:func:`run_hil` runs an agent of :mod:`agents.registry` (the graph planner, the greedy gradient
choice, …) or any callable ``(xy, goal) → action`` for a few episodes on
:class:`~hardware.emulated.EmulatedHand` and reports success, tracking error and bus counts;
the same tasks also run in the plain energy-flow simulator for comparison. Every episode is
:func:`agents.episode.run_episode` on an env whose backend is the hardware one. This is an
experiment — agents, hardware and tasks composed — so it lives above both ``agents`` and
``hardware``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium.wrappers import TimeLimit
from numpy.typing import ArrayLike, NDArray

from agents.episode import Agent, Episode, EpisodeTask, Planner, Status
from agents.episode import run_episode as run_agent_episode
from agents.policies import GraphPlannerPolicy, GreedyGradientPolicy
from agents.registry import BASELINES, make_agent
from hardware.backend import HardwareDynamics
from hardware.emulated import EmulatedHand
from hardware.servos import HardwareError
from t42_env.dynamics import Dynamics, EnergyFlowDynamics
from t42_env.env import T42CagingEnv
from t42_env.maps import EnergyMapLibrary
from t42_env.task import DEFAULT_GOAL_TOLERANCE, T42Task

Policy = Callable[[NDArray[np.float64], NDArray[np.float64]], int | None]
"""(observed object xy, goal xy) in m → action index, or None to give up."""


def hil_agent(library: EnergyMapLibrary, policy: str | Policy) -> tuple[Agent, str]:
    """The agent of ``t42 hil --policy`` and its name: a name of
    :data:`agents.registry.BASELINES` (built strict: an agent with no action gives up, as a
    real rig should stop rather than guess) or a callable ``(xy, goal) → action | None``."""
    if callable(policy):
        return _as_agent(policy), getattr(policy, "__name__", "custom")
    _check_policy(policy)
    agent = make_agent(policy, GraphPlannerPolicy.from_library(library), strict=True)
    return agent, policy


def _check_policy(policy: object) -> None:
    if not callable(policy) and policy not in BASELINES:
        raise ValueError(f"policy must be one of {list(BASELINES)} or a callable, got {policy!r}")


def greedy_policy(library: EnergyMapLibrary) -> Agent:
    """The greedy gradient choice as HIL runs it: gives up where no map qualifies."""
    return GreedyGradientPolicy(library, give_up=True)


# ---------------------------------------------------------------------------- episodes
STATUSES = tuple(Status)
"""How a HIL episode ends (:class:`agents.episode.Status`): reached the goal (on the tracked
position); the object seen leaving the workspace; the object not seen for ``max_lost_frames``
frames (the watchdog let go: whether it is still held is unknown); the planner found no path;
out of steps (``timeout``); a servo or bus fault (the hand released)."""


class PolicyAgent:
    """A policy ``(xy, goal) → action | None`` (m) as a :class:`~agents.episode.Planner`:
    ``None`` gives up."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def decide(self, observation: Mapping[str, Any], state: Any = None,
               episode_start: Any = None, deterministic: bool = True
               ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        a = self.policy(np.asarray(observation["observation"], dtype=float),
                        np.asarray(observation["desired_goal"], dtype=float))
        return np.array(0 if a is None else int(a)), np.array(a is None)

    def predict(self, observation: Mapping[str, Any], state: Any = None,
                episode_start: Any = None, deterministic: bool = True) -> tuple[Any, None]:
        return self.decide(observation)[0], None


def _as_agent(policy: Agent | Policy) -> Agent:
    """A callable ``(xy, goal) → action | None`` becomes a :class:`PolicyAgent`; an agent (an
    object with ``predict`` or ``decide``, not callable) is used as it is."""
    return PolicyAgent(policy) if callable(policy) else policy  # type: ignore[arg-type]


def hil_env(library: EnergyMapLibrary, dynamics: Dynamics, *, goal_tolerance: float,
            max_steps: int) -> TimeLimit:
    """``T42Caging-v0`` on ``dynamics`` (injected: the hardware backend, or a plain simulator),
    truncated after ``max_steps`` actions; it is not closed with the episode."""
    env = T42CagingEnv(library=library, dynamics=dynamics,
                       task=T42Task(goal_tolerance=goal_tolerance))
    return TimeLimit(env, max_episode_steps=max_steps)


@dataclass(frozen=True)
class HilEpisode(Episode):
    """An :class:`~agents.episode.Episode` on the emulated hand, with what only the emulated
    world knows: ``tracking_errors`` |tracked − true| per valid observation (m) and
    ``final_error`` |true final position − goal| (m)."""

    start: NDArray[np.float64] = dataclasses.field(default_factory=lambda: np.zeros(2))
    goal: NDArray[np.float64] = dataclasses.field(default_factory=lambda: np.zeros(2))
    tracking_errors: NDArray[np.float64] = dataclasses.field(default_factory=lambda: np.zeros(0))
    final_error: float = math.nan


def run_episode(
    dynamics: HardwareDynamics,
    hand: EmulatedHand,
    policy: Agent | Policy,
    start: ArrayLike,
    goal: ArrayLike,
    *,
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    max_steps: int = 80,
) -> HilEpisode:
    """Run ``policy`` (an agent, or a callable ``(xy, goal) → action | None``) from ``start``
    toward ``goal`` (m) through the hardware backend with
    :func:`agents.episode.run_episode`; success is judged on the *tracked* position, as on the
    real rig; a hardware fault ends the episode as ``fault``."""
    s = np.asarray(start, dtype=float)
    g = np.asarray(goal, dtype=float)
    errors: list[float] = []

    def track(obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        if info["valid"]:
            errors.append(float(np.linalg.norm(np.asarray(obs["observation"], float)
                                               - hand.true_position)))

    env = hil_env(hand.library, dynamics, goal_tolerance=goal_tolerance, max_steps=max_steps)
    ep = run_agent_episode(env, _as_agent(policy), EpisodeTask(s, g, 0), on_step=track,
                           faults=(HardwareError,))
    return HilEpisode(**{f.name: getattr(ep, f.name) for f in dataclasses.fields(Episode)},
                      start=s, goal=g, tracking_errors=np.array(errors),
                      final_error=float(np.linalg.norm(hand.true_position - g)))


def hil_tasks(library: EnergyMapLibrary, episodes: int, *, seed: int = 0,
              unrestricted: bool = False) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """``episodes`` (start, goal) pairs, m, the same for every agent, drawn as ``t42 compare``
    draws: the seeded world-reachable task set (goals the energy world itself reaches from the
    start: :func:`experiments.report.world_reachable_task_set`, cached), or with
    ``unrestricted`` any caged goal farther than η (:func:`agents.evaluation.make_task_set`)."""
    from agents.evaluation import TASK_BYTES, make_task_set
    from experiments.report import world_reachable_task_set
    from t42_env.memory import check_memory

    check_memory(episodes * TASK_BYTES, f"a run of {episodes} episodes",
                 advice="run fewer episodes")
    task_set = (make_task_set(library, episodes, seed=seed, reachable=False) if unrestricted
                else world_reachable_task_set(library, episodes, seed=seed))
    return list(zip(task_set.starts, task_set.goals, strict=True))


def run_hil(
    library: EnergyMapLibrary,
    *,
    episodes: int = 3,
    seed: int = 0,
    policy: str | Policy = "mdp-servo",
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    max_steps: int = 80,
    drop_rate: float = 0.0,
    corrupt_rate: float = 0.0,
    noise_sigma: float = 2.0,
    blur_sigma: float = 0.6,
    jitter_px: float = 0.5,
    fault_at: tuple[int, int] | None = None,
    tasks: list[tuple[ArrayLike, ArrayLike]] | None = None,
    object_mode: str = "marker",
    plant: str = "flow",
    unrestricted: bool = False,
) -> dict[str, object]:
    """Episodes on the emulated hand; returns the report (JSON-ready).

    ``policy``: a name of :data:`agents.registry.BASELINES` (default the servo MDP, the best
    planner of the report; ``"graph"`` is the paper's) or a callable. Drawn tasks are
    :func:`hil_tasks` (reachable in the energy world; with the twin plant, not confirmed in
    it; ``unrestricted``: any caged goals). The same tasks are also run in pure simulation
    (same physics, no bus, no camera) for comparison.
    ``fault_at=(episode, step)`` raises a servo hardware error (overload) at that step (both
    counted from 0). The report's ``statuses`` are :data:`STATUSES` (``status_counts``: how
    many of each); ``faults`` lists the hardware-fault messages.
    ``tasks``: explicit (start, goal) pairs (m) instead of ``episodes`` drawn ones.
    ``object_mode``: track the object by its marker or (``"circle"``) as a bare disk.
    ``plant``: the emulated hand's object physics, ``"flow"`` or ``"mujoco"`` (the twin); the
    report's ``sim_success_rate`` is always the plain energy-flow simulator's.
    """
    if tasks is not None:
        episodes = len(tasks)
    if episodes < 1:
        raise ValueError(f"episodes must be ≥ 1, got {episodes}")
    if not (isinstance(max_steps, int | np.integer) and max_steps >= 1):
        raise ValueError(f"max_steps must be an integer ≥ 1, got {max_steps!r}")
    if not (math.isfinite(goal_tolerance) and goal_tolerance > 0):
        raise ValueError(f"goal_tolerance must be > 0 m, got {goal_tolerance!r}")
    if fault_at is not None and not (0 <= fault_at[0] < episodes and 0 <= fault_at[1] < max_steps):
        raise ValueError(f"fault_at (episode, step) must lie in [0, {episodes}) × "
                         f"[0, {max_steps}), got {tuple(fault_at)}")
    _check_policy(policy)  # before the tasks, which take minutes to draw the first time
    if tasks is None:
        tasks = hil_tasks(library, episodes, seed=seed, unrestricted=unrestricted)
    agent, name = hil_agent(library, policy)
    tasks = [(np.asarray(s, dtype=float), np.asarray(g, dtype=float)) for s, g in tasks]
    sim_success = _simulate(library, agent, tasks, goal_tolerance, max_steps, seed)
    results: list[Episode] = []
    hand = EmulatedHand(library, noise_sigma=noise_sigma, blur_sigma=blur_sigma,
                        jitter_px=jitter_px, drop_rate=drop_rate, corrupt_rate=corrupt_rate,
                        object_marker=object_mode == "marker", seed=seed, plant=plant)
    dyn = hand.dynamics(object_mode=object_mode)
    try:
        for k, (s, g) in enumerate(tasks):
            step_policy: Agent = agent
            if fault_at is not None and fault_at[0] == k:
                step_policy = _Faulting(agent, hand, fault_at[1])
            results.append(run_episode(dyn, hand, step_policy, s, g,
                                       goal_tolerance=goal_tolerance, max_steps=max_steps))
        bus = dyn.servos.stats.as_dict()
    finally:
        dyn.close()
    emu = hand.emulator.stats
    errs = np.concatenate([e.tracking_errors for e in results]) if results else np.zeros(0)
    return {
        "policy": name,
        "plant": plant,
        "object_mode": object_mode,
        "episodes": episodes,
        "seed": seed,
        "success_rate": float(np.mean([e.status == "success" for e in results])),
        "sim_success_rate": sim_success,
        "statuses": [e.status for e in results],
        "steps": [e.steps for e in results],
        "final_error_mm": [round(1000 * e.final_error, 3) for e in results],
        "tracking_error_mm": float(1000 * np.median(errs)) if errs.size else float("nan"),
        "tracking_error_p95_mm": float(1000 * np.percentile(errs, 95)) if errs.size else
        float("nan"),
        "frames": dyn.stats.frames,
        "frames_lost": dyn.stats.lost,
        "releases": dyn.stats.releases,
        "bus": {
            **bus,
            "emulator_dropped": emu.dropped,
            "emulator_corrupted": emu.corrupted,
            "emulator_packets": emu.packets,
        },
        "faults": [e.fault for e in results if e.fault],
        "status_counts": {k: sum(e.status == k for e in results) for k in STATUSES},
    }


class _Faulting:
    """``agent``, but the emulated left servo reports an overload at decision ``at_step``."""

    def __init__(self, agent: Agent, hand: EmulatedHand, at_step: int) -> None:
        self.agent, self.hand, self.at_step, self.count = agent, hand, at_step, 0

    def decide(self, observation: Mapping[str, Any], state: Any = None,
               episode_start: Any = None, deterministic: bool = True) -> tuple[Any, Any]:
        if self.count == self.at_step:
            from hardware import control_table as ct

            self.hand.emulator.set_hardware_error(self.hand.calibration.ids[0], ct.HW_OVERLOAD)
        self.count += 1
        if isinstance(self.agent, Planner):
            return self.agent.decide(observation, deterministic=deterministic)
        return self.agent.predict(observation, deterministic=deterministic)[0], np.array(False)


def _simulate(library: EnergyMapLibrary, agent: Agent, tasks: list, tol: float,
              max_steps: int, seed: int) -> float:
    """Success rate of ``agent`` on ``tasks`` in the plain energy-flow simulator (task k's
    noise from the generator seeded ``[seed, k]``)."""
    wins = 0
    for k, (s, g) in enumerate(tasks):
        env = hil_env(library, EnergyFlowDynamics(library), goal_tolerance=tol,
                      max_steps=max_steps)
        env.unwrapped.np_random = np.random.default_rng([seed, k])  # reset(seed=None) keeps it
        ep = run_agent_episode(env, agent, EpisodeTask(s, g, None))
        wins += ep.status == Status.SUCCESS
        env.close()
    return wins / len(tasks)
