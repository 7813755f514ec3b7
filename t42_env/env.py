"""``T42Caging-v0``: move a caged cylinder to a goal inside a Yale OpenHand Model T42.

The env is physics (a :class:`~t42_env.dynamics.Dynamics` backend with its
:class:`~t42_env.dynamics.FlowParams`) plus a task (:class:`~t42_env.task.T42Task`: η, reward,
samplers). :class:`T42CagingEnv` and the vector twin
(:class:`t42_env.vector_env.T42CagingVectorEnv`) share both through :class:`EnvSetup`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from t42_env.dynamics import Dynamics, FlowParams, _is_real, make_dynamics
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary
from t42_env.task import (
    DEFAULT_DROP_PENALTY,
    DEFAULT_GOAL_TOLERANCE,
    T42Task,
    point_distance,
)

__all__ = ["DEFAULT_DROP_PENALTY", "DEFAULT_GOAL_TOLERANCE", "DEFAULT_OBJECT_RADIUS",
           "EnvSetup", "T42CagingEnv", "as_positions", "default_library",
           "goal_observation_space", "resolve_library"]

DEFAULT_OBJECT_RADIUS = 0.018
"""m: the paper's smallest object (18 mm)."""
RESET_OPTIONS = ("start", "goal", "require_reachable_goal")
"""The keys ``reset(options=...)`` accepts."""
# Peak RSS per Monitor-wrapped env after a reset and a step: ≈ 36 kB over 3000 envs.
BYTES_PER_ENV = 40_000
"""Memory of one ``T42Caging-v0`` env, bytes, for the memory guard (its library is shared)."""
RADIUS_TOLERANCE = 1e-9
"""m: a passed library's object radius must match ``object_radius`` within this."""


# ---------------------------------------------------------------------------- setup
@functools.lru_cache(maxsize=8)
def default_library(hand: HandParams, object_radius: float) -> EnergyMapLibrary:
    """The physical library for ``hand`` and radius (m), from the disk cache; memoised in the
    process so N envs share one copy."""
    library, _ = EnergyMapLibrary.cached(hand, object_radius)
    return library


def goal_observation_space(library: EnergyMapLibrary, observe_actuation: bool = False
                           ) -> spaces.Dict:
    """Dict(observation, achieved_goal, desired_goal): float32 Box(2) over the grid, m; with
    ``observe_actuation`` the observation is Box(4), (x, y, a_left, a_right)."""
    (x0, x1), (y0, y1) = library.bounds
    low = np.array([x0, y0], dtype=np.float32)
    high = np.array([x1, y1], dtype=np.float32)

    def box() -> spaces.Box:
        return spaces.Box(low, high, shape=(2,), dtype=np.float32)

    observation = box()
    if observe_actuation:
        a_lo, a_hi = float(library.actuations.min()), float(library.actuations.max())
        observation = spaces.Box(np.concatenate([low, np.float32([a_lo, a_lo])]),
                                 np.concatenate([high, np.float32([a_hi, a_hi])]),
                                 shape=(4,), dtype=np.float32)
    return spaces.Dict({"observation": observation, "achieved_goal": box(),
                        "desired_goal": box()})


def resolve_library(
    library: EnergyMapLibrary | None, hand: HandParams | None, object_radius: float | None
) -> EnergyMapLibrary:
    """``library`` if given — its radius and hand must then agree with ``object_radius`` and
    ``hand`` where those are given (``ValueError`` otherwise: a library silently overriding
    them would run another task than asked) — else the cached physical one for ``hand``
    (default T42) and ``object_radius`` (m, default 18 mm)."""
    if hand is not None and not isinstance(hand, HandParams):
        raise ValueError(f"hand must be a HandParams (e.g. HandParams.t42()), got "
                         f"{type(hand).__name__} {hand!r}")
    if object_radius is not None and not _is_real(object_radius):
        raise ValueError(f"object_radius must be a number in m (e.g. 0.018), got "
                         f"{type(object_radius).__name__} {object_radius!r}")
    if library is None:
        return default_library(hand if hand is not None else HandParams.t42(),
                               float(DEFAULT_OBJECT_RADIUS if object_radius is None
                                     else object_radius))
    if not isinstance(library, EnergyMapLibrary):
        raise ValueError(f"library must be an EnergyMapLibrary, got {type(library).__name__}")
    if object_radius is not None and abs(object_radius - library.object_radius) > RADIUS_TOLERANCE:
        raise ValueError(f"object_radius {object_radius!r} m does not match the library's "
                         f"{library.object_radius!r} m: pass one or the other")
    if hand is not None and hand != library.hand:
        raise ValueError("hand does not match the library's hand: pass one or the other")
    if library.n_maps < 1:
        raise ValueError("the library has no maps")
    return library


def _split_fields(cls: type, value: Any, fields: dict[str, Any], name: str) -> Any:
    """``value`` (an instance of dataclass ``cls``) or ``cls(**fields)``, taking its fields out
    of ``fields``; passing both is an error (which one would win?)."""
    own = {f.name for f in dataclasses.fields(cls)}
    mine = {k: fields.pop(k) for k in list(fields) if k in own}
    if value is None:
        return cls(**mine)
    if not isinstance(value, cls):
        raise ValueError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")
    if mine:
        raise ValueError(f"pass either {name}= or its fields {sorted(mine)}, not both")
    return value


@dataclasses.dataclass(frozen=True)
class EnvSetup:
    """What both env classes are built from, checked once: the library, the flow parameters
    (:class:`FlowParams`), the task (:class:`T42Task`) and the observation and rendering
    settings. :meth:`build` takes the envs' keyword arguments."""

    library: EnergyMapLibrary
    params: FlowParams
    task: T42Task
    observe_actuation: bool = False
    render_mode: str | None = None
    render_size: int = 320

    @classmethod
    def build(
        cls,
        render_modes: Sequence[str],
        *,
        object_radius: float | None = None,
        library: EnergyMapLibrary | None = None,
        hand: HandParams | None = None,
        task: T42Task | None = None,
        params: FlowParams | None = None,
        observe_actuation: bool = False,
        render_mode: str | None = None,
        render_size: int = 320,
        fields: dict[str, Any],
    ) -> EnvSetup:
        """Check everything; ``fields`` are the remaining keyword arguments: the
        :class:`T42Task` and :class:`FlowParams` fields are taken out of it (the rest are
        left for the caller: backend arguments)."""
        lib = resolve_library(library, hand, object_radius)
        t = _split_fields(T42Task, task, fields, "task")
        p = _split_fields(FlowParams, params, fields, "params")
        if render_mode is not None and render_mode not in render_modes:
            raise ValueError(f"render_mode must be None or one of {list(render_modes)}, "
                             f"got {render_mode!r}")
        if not (isinstance(render_size, int) and 32 <= render_size <= 4096):
            raise ValueError(f"render_size must be an int in [32, 4096] pixels, "
                             f"got {render_size!r}")
        if not isinstance(observe_actuation, bool):
            raise ValueError(f"observe_actuation must be a bool, got {observe_actuation!r}")
        return cls(lib, p, t, observe_actuation, render_mode, render_size)

    @property
    def render_fps(self) -> int:
        """Frames per second of a rendered episode: one frame per control period."""
        return max(1, round(1.0 / self.params.control_period))

    def reset_options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        """``reset(options=...)`` checked: only :data:`RESET_OPTIONS`."""
        if not options:  # the common case: nothing to check
            return {}
        opts = dict(options)
        unknown = set(opts) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: 'start', "
                             "'goal', 'require_reachable_goal'")
        return opts


class _SetupAttributes:
    """The envs' view of their :class:`EnvSetup` (``library``, ``params``, ``task``, …)."""

    setup: EnvSetup

    def _adopt(self, setup: EnvSetup) -> None:
        self.setup = setup
        self.library = setup.library
        self.params = setup.params
        self.task = setup.task
        self.observe_actuation = setup.observe_actuation
        self.render_mode = setup.render_mode
        self.render_size = setup.render_size
        self.metadata = {**self.metadata, "render_fps": setup.render_fps}  # type: ignore

    metadata: ClassVar[dict[str, Any]]

    @property
    def goal_tolerance(self) -> float:
        """η, m (the task's; SB3's ``get_attr("goal_tolerance")`` reads it)."""
        return self.task.goal_tolerance

    def compute_reward(
        self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any
    ) -> NDArray[np.float64]:
        """Vectorised reward for goals of shape (..., 2), m (see Rewards; usable by HER)."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)


# ---------------------------------------------------------------------------- the env
class T42CagingEnv(_SetupAttributes, gym.Env[dict[str, NDArray[np.float32]], np.int64]):
    """Within-hand caging manipulation on a Yale OpenHand Model T42.

    ## Description
    A cylinder of radius R lies on a support plane, caged between the two underactuated
    fingers of a T42 (Bircher, Morgan, Hang & Dollar, ICRA 2019). Each action commands one of
    100 actuation pairs; the servos ramp toward it at their speed and the fingers push the
    object down the gradient of the changing energy landscape (``backend="sim"``:
    :class:`~t42_env.dynamics.EnergyFlowDynamics`) or
    the real hand moves it (``backend="hardware"``). The task is to bring the object within
    η of a goal without letting it escape the cage.

    ## Action Space
    ``Discrete(100)``: action l commands a = (v[l // 10], v[l % 10]), v = (0.1, …, 1.0)
    (normalized actuator positions, 0 = open); see :func:`t42_env.action_to_actuation`.

    ## Observation Space
    ``Dict(observation=Box(2), achieved_goal=Box(2), desired_goal=Box(2))``, float32, metres,
    hand frame (origin midway between the finger bases, +y out of the palm), bounded by the
    energy-map grid. ``observation`` and ``achieved_goal`` are the observed (noisy) object
    centre, ``desired_goal`` the goal. The servos take time to reach a command, so the hand's
    actuation is part of the state: ``observe_actuation=True`` makes ``observation`` a Box(4),
    (x, y, a_left, a_right), for agents that need a Markov state.

    ## Rewards
    ``compute_reward(achieved_goal, desired_goal, info)`` (vectorised, usable by HER):
    ``"sparse"`` (default) 1 on reaching the goal, else 0; ``"dense"`` −distance/1 cm. Minus
    ``drop_penalty`` on the step the object is dropped (read from ``info["dropped"]``; pass
    ``copy_info_dict=True`` to SB3's HerReplayBuffer to keep it in relabelled rewards). With
    the dense reward a negative per-step reward can make an early drop attractive; raise
    ``drop_penalty`` toward the episode length if that matters.

    ## Starting State
    Start: uniform over the caged grid nodes (caged under at least one map), jittered within
    the node's cell, held by the loosest actuation that cages it. Goal: drawn the same way,
    farther than η from the start. ``reset(options=...)`` accepts ``"start"``, ``"goal"`` (m)
    and ``"require_reachable_goal"`` (bool, default the constructor's). Reachability needs a
    ``goal_sampler(rng, start)`` or a ``reachable_goal_fn(start, goal)`` (e.g. from the graph);
    demanding it without either raises ``ValueError``.

    ## Episode End
    Terminated with success when the observed object is within η of the goal
    (``info["is_success"]``), or as a failure when the object leaves the caged region of the
    applied map or the grid (``info["dropped"]``). Truncated after ``max_episode_steps``
    (100 in the registration). A ``step`` after termination (instead of ``reset``) warns once,
    as Gymnasium's own envs do, and returns the last observation with reward 0 and
    ``terminated`` True: nothing moves, and no drop penalty or success is paid twice.

    ## Arguments
    ``gym.make("T42Caging-v0", object_radius=0.018, ...)``, all keyword arguments:

    * ``object_radius`` (m, default 0.018), ``hand`` (:class:`HandParams`, default T42) or
      ``library`` (an :class:`EnergyMapLibrary`, e.g. synthetic); with a library, a given
      radius or hand must be the library's (``ValueError`` otherwise).
    * ``backend``: ``"sim"`` or a name in :data:`t42_env.dynamics.BACKENDS` (a package
      registers its own on import: ``import hardware`` for ``"hardware"``); extra keyword
      arguments go to that backend's factory (``port=...``, ``camera=...``). Or ``dynamics``:
      a ready :class:`~t42_env.dynamics.Dynamics` object (injected; no ``backend``).
    * ``params`` (:class:`~t42_env.dynamics.FlowParams`) or its fields: ``control_period``
      (s, 0.2), ``mobility`` (m/(N·s), 0.005), ``max_speed`` (m/s, 0.05), ``friction_force``
      (N, 0.06), ``process_noise`` (fraction of travel, 0.1), ``observation_noise`` (m,
      0.0005) — all estimates, see :mod:`t42_env.dynamics`; ``max_substep``; ``actuation_ramp``
      (True: the servos ramp toward each command at ``HandParams.servo_speed``; False: the
      paper's instant switch to the commanded map). Another backend gets them too and applies
      those its world has (the twin: period and observation noise; the emulated hand: all but
      the observation noise; the real hand: the period), refusing any other set away from
      its default.
    * ``observe_actuation`` (False): add the actuation to the observation (see above).
    * ``task`` (:class:`~t42_env.task.T42Task`) or its fields: ``goal_tolerance`` η (m, 0.003),
      ``reward_type`` (``"sparse"``/``"dense"``), ``drop_penalty`` (1.0), ``start_sampler``,
      ``goal_sampler``, ``reachable_goal_fn``, ``require_reachable_goal``.
    * ``render_mode``: ``None`` or ``"rgb_array"``; ``render_size`` (pixels, 320).

    ``info``: ``is_success``, ``dropped``, ``distance`` (m, observed), ``actuation`` (2,, the
    hand's actuation now: where the servos have got to), ``action`` (the last commanded
    actuation index), ``valid`` (observation trusted), and the reward's named terms
    ``reward_goal`` and ``reward_drop`` (their sum is the reward).

    ## Version History
    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        object_radius: float | None = None,
        *,
        library: EnergyMapLibrary | None = None,
        hand: HandParams | None = None,
        task: T42Task | None = None,
        params: FlowParams | None = None,
        backend: str = "sim",
        dynamics: Dynamics | None = None,
        observe_actuation: bool = False,
        render_mode: str | None = None,
        render_size: int = 320,
        **kwargs: Any,
    ) -> None:
        rest = dict(kwargs)
        self._adopt(EnvSetup.build(
            self.metadata["render_modes"], object_radius=object_radius, library=library,
            hand=hand, task=task, params=params, observe_actuation=observe_actuation,
            render_mode=render_mode, render_size=render_size, fields=rest))
        if dynamics is not None:
            if backend != "sim" or rest:
                raise ValueError("dynamics= is the backend itself: pass no backend= and no "
                                 f"backend arguments with it, got {backend!r} {sorted(rest)}")
            if not isinstance(dynamics, Dynamics):
                raise ValueError(f"dynamics must satisfy t42_env.dynamics.Dynamics, got "
                                 f"{type(dynamics).__name__}")
            self.dynamics: Dynamics = dynamics
        else:
            self.dynamics = make_dynamics(backend, self.library, self.params, **rest)
        self.action_space = spaces.Discrete(self.library.n_maps)
        self._n_actions = int(self.library.n_maps)
        self.observation_space = goal_observation_space(self.library, self.observe_actuation)
        self._goal = np.zeros(2)
        self._goal32 = np.zeros(2, dtype=np.float32)
        self._goal_xy = (0.0, 0.0)
        self._obs = np.zeros(2, dtype=np.float32)
        self._action = 0
        self._dropped = False
        # The last (observation, info) of a terminated episode, until the next reset.
        self._terminal: tuple[dict[str, NDArray[np.float32]], dict[str, Any]] | None = None
        self._warned_terminal = False

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, Any]]:
        """Draw a start and a goal (see Starting State) and place the object."""
        super().reset(seed=seed)
        opts = self.setup.reset_options(options)
        start, goal = self.task.sample(
            self.library, self.np_random, start=opts.get("start"), goal=opts.get("goal"),
            require_reachable_goal=opts.get("require_reachable_goal"),
        )
        self._goal = goal
        self._goal32 = goal.astype(np.float32)
        self._goal_xy = tuple(self._goal32.tolist())  # floats, for the per-step distance
        obs = self.dynamics.reset(start, self.np_random)
        self._action = int(self.dynamics.action)
        self._dropped = False
        self._terminal = None
        self._warned_terminal = False
        return self._result(obs.position, obs.caged, obs.valid)[::2]  # (obs, info)

    def step(
        self, action: int | np.integer
    ) -> tuple[dict[str, NDArray[np.float32]], float, bool, bool, dict[str, Any]]:
        """Apply actuation pair ``action`` for one control period."""
        a = action
        if type(a) is not int:  # a Python int needs no conversion (the common case first)
            if isinstance(a, np.ndarray) and a.shape == () and a.dtype.kind in "iu":
                a = a.item()
            elif isinstance(a, np.integer):
                a = int(a)
        if type(a) is not int or not 0 <= a < self._n_actions:
            raise ValueError(f"action must be an integer in the action space "
                             f"Discrete({self.action_space.n}), i.e. 0…{self.action_space.n - 1}, "
                             f"got {action!r}")
        if self._terminal is not None:
            return self._after_termination()
        self._action = a
        obs = self.dynamics.apply(a)
        caged = obs.caged
        self._dropped = not caged
        o, reward, info = self._result(obs.position, caged, obs.valid)
        # bool(): a backend's caged flag may be a numpy bool, and is_success with it
        terminated = bool(info["is_success"]) or not caged
        if terminated:
            self._terminal = (o, info)
        return o, reward, terminated, False, info

    def _after_termination(
        self,
    ) -> tuple[dict[str, NDArray[np.float32]], float, bool, bool, dict[str, Any]]:
        """A step after ``terminated``: the episode is over (see Episode End). Warned once, as
        Gymnasium's own envs do; nothing moves and nothing is paid again (no second drop
        penalty, no second success)."""
        if not self._warned_terminal:
            gym.logger.warn("step() called after this episode terminated (the object was "
                            "dropped or the goal reached); call reset(): the episode is over, "
                            "so this and further steps return its last observation with "
                            "reward 0")
            self._warned_terminal = True
        o, info = self._terminal  # type: ignore[misc]
        info = {**info, "reward_goal": 0.0, "reward_drop": 0.0}
        return ({k: v.copy() for k, v in o.items()}, 0.0, True, False, info)

    def render(self) -> NDArray[np.uint8] | None:
        """An HxWx3 uint8 frame (``render_mode="rgb_array"``), else ``None``."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        from t42_env.rendering import render_frame

        true = self.dynamics.true_position
        pos = np.asarray(true if true is not None else self._obs, dtype=float)
        return render_frame(self.library, pos, self._goal, self._action, size=self.render_size,
                            dropped=self._dropped, goal_tolerance=self.task.goal_tolerance)

    def close(self) -> None:
        """Release the backend."""
        self.dynamics.close()

    # ------------------------------------------------------------------ helpers
    @property
    def goal(self) -> NDArray[np.float64]:
        """The current goal, m."""
        return self._goal.copy()

    def _result(
        self, position: NDArray, caged: bool, valid: bool
    ) -> tuple[dict[str, NDArray[np.float32]], float, dict[str, Any]]:
        p = position.astype(np.float32)
        self._obs = p
        actuation = self.dynamics.actuation
        observation = (np.concatenate([p, actuation.astype(np.float32)])
                       if self.observe_actuation else p)
        obs = {"observation": observation, "achieved_goal": p.copy(),
               "desired_goal": self._goal32.copy()}
        # goal_distance for one env, in floats (float64 differences of the float32 positions,
        # hypot): the same numbers as the vector env's; the task's formulas take floats.
        px, py = p.tolist()
        gx, gy = self._goal_xy
        dist = point_distance(px, py, gx, gy)
        dropped = not caged
        valid = bool(valid)
        task = self.task
        terms = task.reward_terms(dist, dropped)
        goal, drop = terms["goal"], terms["drop"]
        info = {
            # Judged on an observation the backend trusts (hardware: the marker was seen).
            "is_success": valid and task.is_success(dist, caged),
            "dropped": dropped,
            "distance": dist,
            "actuation": actuation,
            "action": self._action,
            "valid": valid,
            "reward_goal": goal,
            "reward_drop": drop,
        }
        return obs, goal + drop, info


def as_positions(values: ArrayLike | Sequence[ArrayLike], n: int, name: str) -> list[Any]:
    """``None``, one (2,) position or an (n, 2) array → a list of n entries (None or (2,))."""
    if values is None:
        return [None] * n
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):  # a name ("center"), a ragged list: not numbers
        raise ValueError(f"options['{name}'] must be (2,) or ({n}, 2) positions in m, got "
                         f"{values!r}") from None
    if arr.shape == (2,):
        return [arr] * n
    if arr.shape == (n, 2):
        return list(arr)
    raise ValueError(f"options['{name}'] must be (2,) or ({n}, 2) in m, got shape {arr.shape}")
