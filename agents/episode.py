"""One episode of an agent on ``T42Caging-v0``: the loop every caller shares.

:func:`run_episode` resets the env to one task (start, goal, seed), lets the agent act until the
episode ends and returns an :class:`Episode` whose :class:`Status` is one vocabulary for every
caller — the evaluation harness (:mod:`agents.evaluation`), the trajectory figure and the
hardware-in-the-loop experiment (on an env whose backend is the emulated hand). As in SB3's
``evaluate_policy``, anything with ``predict`` is an agent; an agent that can *give up*
(Algorithm 1's Failure) says so through the :class:`Planner` protocol's ``decide``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, NamedTuple, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

GIVE_UP = -1
"""The action a :class:`Planner` returns from ``decide`` where it has no plan (never sent to
the env: ``predict`` replaces it by the agent's fallback action)."""


class Status(StrEnum):
    """How an episode ends (a ``str``: compares and serialises as its value)."""

    SUCCESS = "success"
    """Observed within η of the goal, still caged."""
    DROPPED = "dropped"
    """The object left the cage (seen leaving it, on hardware)."""
    LOST_TRACKING = "lost_tracking"
    """Hardware: the object was not seen for too many frames; whether it is held is unknown."""
    NO_PATH = "no_path"
    """The agent gave up (a planner found no path)."""
    TIMEOUT = "timeout"
    """Out of steps (the env truncated the episode)."""
    FAULT = "fault"
    """A backend fault ended the episode (hardware: a servo or bus error, the hand released)."""


class Agent(Protocol):
    """Anything with SB3's ``predict`` (our policies, SB3 models)."""

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[Any, Any]: ...


@runtime_checkable
class Planner(Protocol):
    """An agent that can give up: ``decide`` returns the actions ``predict`` would, with
    :data:`GIVE_UP` where it has no plan, and the give-up flags (bool, same shape)."""

    def decide(self, observation: Any, state: Any = None, episode_start: Any = None,
               deterministic: bool = True) -> tuple[NDArray[np.int64], NDArray[np.bool_]]: ...


class EpisodeTask(NamedTuple):
    """One episode to run: ``start`` and ``goal`` (2,) m and the env ``seed``."""

    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    seed: int | None
    """``None``: reset without reseeding (the env's generator goes on)."""


@dataclass(frozen=True)
class Episode:
    """One episode: ``status``, ``steps`` actions taken, true ``positions`` (k + 1, 2) m (the
    observed ones where the backend does not know the truth), ``observed`` positions
    (k + 1, 2) m (what the agent saw and success was judged on), ``actions`` (k,),
    ``decision_s`` (wall time of each decision, s), ``fault`` (the message of a FAULT)."""

    status: Status
    steps: int
    positions: NDArray[np.float64]
    actions: NDArray[np.int64]
    decision_s: NDArray[np.float64]
    observed: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    fault: str = ""

    @property
    def path_length(self) -> float:
        """Travelled distance of the (true) object centre, m."""
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())


OnStep = Callable[[Mapping[str, Any], Mapping[str, Any]], None]
"""``on_step(observation, info)``: called after the reset and after every step."""


def _decide(agent: Agent, obs: Any) -> tuple[int, bool]:
    if isinstance(agent, Planner):
        action, give_up = agent.decide(obs, deterministic=True)
        return int(np.asarray(action).reshape(-1)[0]), bool(np.asarray(give_up).reshape(-1)[0])
    action, _ = agent.predict(obs, deterministic=True)
    return int(np.asarray(action).reshape(-1)[0]), False


def _status(info: Mapping[str, Any]) -> Status | None:
    """How a step's ``info`` ends the episode, or ``None`` while it goes on."""
    if info["is_success"]:
        return Status.SUCCESS
    if info["dropped"]:
        # A backend that stopped seeing the object reports it dropped with an invalid view.
        return Status.DROPPED if info.get("valid", True) else Status.LOST_TRACKING
    return None


def run_episode(
    env: gym.Env,
    agent: Agent,
    task: EpisodeTask | tuple[ArrayLike, ArrayLike, int],
    *,
    on_step: OnStep | None = None,
    faults: tuple[type[BaseException], ...] = (),
) -> Episode:
    """Reset ``env`` to ``task`` (start, goal, seed) and let ``agent`` act until the episode
    ends: success or drop (the env terminates), truncation (``TIMEOUT``), the agent giving up
    (``NO_PATH``, a :class:`Planner`) or one of the exceptions ``faults`` raised by the
    backend (``FAULT``, the message kept). ``on_step(observation, info)`` sees every
    observation the agent sees."""
    start, goal, seed = task
    dyn = env.unwrapped.dynamics  # type: ignore[attr-defined]
    obs: Any = None
    positions: list[NDArray[np.float64]] = []
    observed: list[NDArray[np.float64]] = []
    actions: list[int] = []
    times: list[float] = []
    status, fault = Status.TIMEOUT, ""

    def record(o: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        seen = np.array(o["observation"][:2], dtype=float)
        true = dyn.true_position
        positions.append(seen if true is None else np.array(true, dtype=float))
        observed.append(seen)
        if on_step is not None:
            on_step(o, info)

    try:
        obs, info = env.reset(seed=None if seed is None else int(seed),
                              options={"start": np.asarray(start), "goal": np.asarray(goal)})
        record(obs, info)
        # A backend can lose the object at the reset already (hardware); the simulator cannot.
        ended = _status(info) if info["dropped"] else None
        while ended is None:
            t0 = time.perf_counter()
            action, give_up = _decide(agent, obs)
            times.append(time.perf_counter() - t0)
            if give_up:
                ended = Status.NO_PATH
                break
            obs, _, terminated, truncated, info = env.step(action)
            actions.append(action)
            record(obs, info)
            ended = _status(info)
            if ended is None and (terminated or truncated):
                ended = Status.TIMEOUT
        status = ended
    except faults as exc:
        status, fault = Status.FAULT, str(exc)
    return Episode(status=status, steps=len(actions),
                   positions=np.asarray(positions, dtype=float).reshape(-1, 2),
                   actions=np.asarray(actions, dtype=np.int64),
                   decision_s=np.asarray(times, dtype=float),
                   observed=np.asarray(observed, dtype=float).reshape(-1, 2), fault=fault)
