"""``T42Caging-v0``: move a caged cylinder to a goal inside a Yale OpenHand Model T42.

The task pieces here — drawing a start and a goal, the goal-conditioned reward — are module
functions so that :class:`T42CagingEnv` and the vector twin
(:class:`t42_env.vector_env.T42CagingVectorEnv`) share one implementation.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from t42_env.dynamics import (
    DEFAULT_CONTROL_PERIOD,
    DEFAULT_FRICTION_FORCE,
    DEFAULT_MAX_SPEED,
    DEFAULT_MOBILITY,
    DEFAULT_OBSERVATION_NOISE,
    DEFAULT_PROCESS_NOISE,
    Dynamics,
    FlowParams,
    _is_real,
    caged_nodes,
    make_dynamics,
    start_action,
)
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary

RewardType = Literal["sparse", "dense"]
GoalSampler = Callable[[np.random.Generator, NDArray[np.float64]], ArrayLike | None]
"""``goal_sampler(rng, start) -> goal`` (m): draws a goal the caller knows is reachable, or
``None`` when the start has none (a new start is then drawn)."""
ReachableGoalFn = Callable[[NDArray[np.float64], NDArray[np.float64]], bool]
"""``reachable_goal_fn(start, goal) -> bool``: whether the goal can be reached from the start."""

DEFAULT_OBJECT_RADIUS = 0.018
"""m: the paper's smallest object (18 mm)."""
DEFAULT_GOAL_TOLERANCE = 0.003
"""η, m. The paper does not state it; the same 3 mm as the graph planner's default (above the
1.4 mm snapping error of a 2 mm node grid plus observation noise, well below R)."""
DEFAULT_DROP_PENALTY = 1.0
"""Reward subtracted on the step the object is dropped (reward units)."""
DENSE_DISTANCE_SCALE = 0.01
"""m: the dense reward is −distance / 1 cm."""
MAX_SAMPLE_TRIES = 1000
"""Goal draws per start before reset gives up on that start."""
MAX_START_TRIES = 100
"""Starts drawn before giving up when no goal can be found from them."""


# ---------------------------------------------------------------------------- task
@functools.lru_cache(maxsize=8)
def default_library(hand: HandParams, object_radius: float) -> EnergyMapLibrary:
    """The physical library for ``hand`` and radius (m), from the disk cache; memoised in the
    process so N envs share one copy."""
    library, _ = EnergyMapLibrary.cached(hand, object_radius)
    return library


def _caged_nodes(library: EnergyMapLibrary) -> NDArray[np.int64]:
    nodes = caged_nodes(library)
    if nodes.size == 0:
        raise ValueError("the library cages the object nowhere: no start can be drawn")
    return nodes


def sample_caged_position(library: EnergyMapLibrary, rng: np.random.Generator) -> NDArray:
    """A uniformly drawn position (m) caged under at least one map: a caged node, jittered
    within its cell (< half a spacing, so the node stays the nearest one)."""
    nodes = _caged_nodes(library)
    k = int(nodes[rng.integers(nodes.size)])
    i, j = divmod(k, library.ys.size)
    jx, jy = (rng.uniform(-0.49, 0.49, size=2) * library.grid_spacing).tolist()
    # Scalar arithmetic: resets are a per-env Python loop in the vector env, so keep it lean.
    x0, x1 = float(library.xs[0]), float(library.xs[-1])
    y0, y1 = float(library.ys[0]), float(library.ys[-1])
    return np.array([min(max(float(library.xs[i]) + jx, x0), x1),
                     min(max(float(library.ys[j]) + jy, y0), y1)])


def _as_position(library: EnergyMapLibrary, value: ArrayLike, name: str) -> NDArray:
    p = np.asarray(value, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)) or not bool(library.contains(p)):
        (x0, x1), (y0, y1) = library.bounds
        raise ValueError(f"{name} must be an (x, y) position in m inside x ∈ [{x0:.4f}, "
                         f"{x1:.4f}], y ∈ [{y0:.4f}, {y1:.4f}], got {value!r}")
    return p


def sample_task(
    library: EnergyMapLibrary,
    rng: np.random.Generator,
    *,
    goal_tolerance: float,
    start: ArrayLike | None = None,
    goal: ArrayLike | None = None,
    require_reachable_goal: bool = False,
    goal_sampler: GoalSampler | None = None,
    reachable_goal_fn: ReachableGoalFn | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Start and goal (m) of an episode.

    The start is ``start`` or a caged position (:func:`sample_caged_position`). The goal is
    ``goal``, else ``goal_sampler(rng, start)`` when given, else a caged position farther than
    η from the start; with ``require_reachable_goal`` such draws are repeated until
    ``reachable_goal_fn(start, goal)`` holds. A drawn start from which no goal is found (the
    sampler returns ``None``, or no draw is reachable) is drawn again. Demanding reachability
    with neither a sampler nor a checker is an error: without the graph the env cannot know what
    is reachable.
    """
    if require_reachable_goal and goal_sampler is None and reachable_goal_fn is None:
        raise ValueError("require_reachable_goal needs a goal_sampler or a reachable_goal_fn "
                         "(e.g. from agents.graph); the env alone cannot tell what is reachable")
    if start is not None:
        s = _as_position(library, start, "options['start']")
        start_action(library, s)  # raises ValueError if no map cages it
    if goal is not None:
        if start is None:
            s = sample_caged_position(library, rng)
        g = _as_position(library, goal, "options['goal']")
        try:
            start_action(library, g)
        except ValueError:
            raise ValueError(f"options['goal'] {g.tolist()} m is not caged under any map: no "
                             "actuation can hold the object there") from None
        if require_reachable_goal and reachable_goal_fn is not None and not reachable_goal_fn(s, g):
            raise ValueError(f"options['goal'] {g.tolist()} is not reachable from {s.tolist()}")
        return s, g
    for _ in range(MAX_START_TRIES if start is None else 1):
        if start is None:
            s = sample_caged_position(library, rng)
        g = _draw_goal(library, rng, s, goal_tolerance, require_reachable_goal, goal_sampler,
                       reachable_goal_fn)
        if g is not None:
            return s, g
    raise ValueError(f"no goal satisfying the constraints from {'any of ' if start is None else ''}"
                     f"{MAX_START_TRIES if start is None else 1} start(s) ({MAX_SAMPLE_TRIES} "
                     "goal draws each)")


def _draw_goal(
    library: EnergyMapLibrary,
    rng: np.random.Generator,
    s: NDArray[np.float64],
    goal_tolerance: float,
    require_reachable_goal: bool,
    goal_sampler: GoalSampler | None,
    reachable_goal_fn: ReachableGoalFn | None,
) -> NDArray[np.float64] | None:
    """A goal for start ``s`` (see :func:`sample_task`), or ``None`` if none is found."""
    if goal_sampler is not None:
        g = goal_sampler(rng, s)
        return None if g is None else _as_position(library, g, "goal_sampler's goal")
    for _ in range(MAX_SAMPLE_TRIES):
        g = sample_caged_position(library, rng)
        if math.dist(s, g) <= goal_tolerance:
            continue
        if require_reachable_goal and not reachable_goal_fn(s, g):  # type: ignore[misc]
            continue
        return g
    return None


def _dropped_flags(info: Any) -> Any:
    """``dropped`` from a single info dict, a sequence of info dicts, or a batched info dict
    (absent = not dropped, as in HER's empty relabelling infos)."""
    if info is None:
        return False
    if isinstance(info, Mapping):
        return info.get("dropped", False)
    return np.array([bool(i.get("dropped", False)) if isinstance(i, Mapping) else False
                     for i in info])


def goal_distance(achieved_goal: ArrayLike, desired_goal: ArrayLike) -> NDArray[np.float64]:
    """Euclidean distance (m) between goals (..., 2), in float64 (one formula for all callers)."""
    d = np.subtract(achieved_goal, desired_goal, dtype=np.float64)
    return np.hypot(d[..., 0], d[..., 1])


def reward_from_distance(
    distance: ArrayLike, dropped: Any, *, reward_type: RewardType, goal_tolerance: float,
    drop_penalty: float,
) -> NDArray[np.float64]:
    """The reward for goal distances (m) and dropped flags: the goal term minus
    ``drop_penalty`` if dropped.

    sparse: 1 when within η of the goal and still caged, else 0 (terminating on success and on a
    drop, 0/1 rewards make dropping no better than failing). dense: −distance / 1 cm.
    """
    drop = np.asarray(dropped, dtype=np.float64)
    if reward_type == "sparse":
        goal = np.less_equal(distance, goal_tolerance) * (1.0 - drop)
    else:
        goal = np.negative(distance) / DENSE_DISTANCE_SCALE
    return goal - drop_penalty * drop


def goal_reward(
    achieved_goal: ArrayLike,
    desired_goal: ArrayLike,
    info: Any,
    *,
    reward_type: RewardType,
    goal_tolerance: float,
    drop_penalty: float,
) -> NDArray[np.float64]:
    """Vectorised reward for goals (..., 2) m (:func:`reward_from_distance` of their
    distance; ``dropped`` read from ``info``)."""
    return reward_from_distance(
        goal_distance(achieved_goal, desired_goal), _dropped_flags(info),
        reward_type=reward_type, goal_tolerance=goal_tolerance, drop_penalty=drop_penalty,
    )


def validate_task_args(
    reward_type: str, goal_tolerance: float, drop_penalty: float, library: EnergyMapLibrary
) -> None:
    """Raise a clear ``ValueError`` for a bad reward type, η or drop penalty."""
    if reward_type not in ("sparse", "dense"):
        raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
    if not (_is_real(goal_tolerance) and 0 < goal_tolerance < 0.1):
        raise ValueError(f"goal_tolerance (η) must be in (0, 0.1) m, got {goal_tolerance!r}")
    if not (_is_real(drop_penalty) and math.isfinite(drop_penalty)
            and drop_penalty >= 0):
        raise ValueError(f"drop_penalty must be a finite number ≥ 0, got {drop_penalty!r}")
    if library.n_maps < 1:
        raise ValueError("the library has no maps")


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
    library: EnergyMapLibrary | None, hand: HandParams | None, object_radius: float
) -> EnergyMapLibrary:
    """``library`` if given (its radius must match), else the cached physical one."""
    if library is None:
        if hand is not None and not isinstance(hand, HandParams):
            raise ValueError(f"hand must be a HandParams (e.g. HandParams.t42()), got "
                             f"{type(hand).__name__} {hand!r}")
        if not _is_real(object_radius):
            raise ValueError(f"object_radius must be a number in m (e.g. 0.018), got "
                             f"{type(object_radius).__name__} {object_radius!r}")
        return default_library(hand if hand is not None else HandParams.t42(), float(object_radius))
    if not isinstance(library, EnergyMapLibrary):
        raise ValueError(f"library must be an EnergyMapLibrary, got {type(library).__name__}")
    return library


class TaskConfig:
    """The task settings both env classes share, validated once: the library, the flow
    parameters, the reward, goals and rendering."""

    metadata: ClassVar[dict[str, Any]]

    def _configure(
        self,
        *,
        object_radius: float,
        library: EnergyMapLibrary | None,
        hand: HandParams | None,
        control_period: float,
        mobility: float,
        max_speed: float,
        friction_force: float,
        process_noise: float,
        observation_noise: float,
        actuation_ramp: bool,
        observe_actuation: bool,
        goal_tolerance: float,
        reward_type: RewardType,
        drop_penalty: float,
        goal_sampler: GoalSampler | None,
        reachable_goal_fn: ReachableGoalFn | None,
        require_reachable_goal: bool,
        render_mode: str | None,
        render_size: int,
    ) -> None:
        self.library = resolve_library(library, hand, object_radius)
        validate_task_args(reward_type, goal_tolerance, drop_penalty, self.library)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        if not (isinstance(render_size, int) and 32 <= render_size <= 4096):
            raise ValueError(f"render_size must be an int in [32, 4096] pixels, "
                             f"got {render_size!r}")
        self.params = FlowParams(
            control_period=control_period, mobility=mobility, max_speed=max_speed,
            friction_force=friction_force, process_noise=process_noise,
            observation_noise=observation_noise, actuation_ramp=actuation_ramp,
        )
        if not isinstance(observe_actuation, bool):
            raise ValueError(f"observe_actuation must be a bool, got {observe_actuation!r}")
        self.observe_actuation = observe_actuation
        self.reward_type: RewardType = reward_type
        self.goal_tolerance = float(goal_tolerance)
        self.drop_penalty = float(drop_penalty)
        self.goal_sampler = goal_sampler
        self.reachable_goal_fn = reachable_goal_fn
        self.require_reachable_goal = bool(require_reachable_goal)
        self.render_mode = render_mode
        self.render_size = render_size
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / control_period))}


# ---------------------------------------------------------------------------- the env
class T42CagingEnv(TaskConfig, gym.Env[dict[str, NDArray[np.float32]], np.int64]):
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
    (100 in the registration).

    ## Arguments
    ``gym.make("T42Caging-v0", object_radius=0.018, ...)``, all keyword arguments:

    * ``object_radius`` (m, default 0.018), ``hand`` (:class:`HandParams`, default T42) or
      ``library`` (an :class:`EnergyMapLibrary`, e.g. synthetic; overrides both).
    * ``backend``: ``"sim"`` or a name in :data:`t42_env.dynamics.BACKENDS`; extra keyword
      arguments go to that backend's factory (``port=...``, ``camera=...``).
    * dynamics (sim): ``control_period`` (s, 0.2), ``mobility`` (m/(N·s), 0.005),
      ``max_speed`` (m/s, 0.05), ``friction_force`` (N, 0.06), ``process_noise`` (fraction of
      travel, 0.1), ``observation_noise`` (m, 0.0005) — all estimates, see
      :mod:`t42_env.dynamics`; ``actuation_ramp`` (True: the servos ramp toward each command
      at ``HandParams.servo_speed``; False: the paper's instant switch to the commanded map).
    * ``observe_actuation`` (False): add the actuation to the observation (see above).
    * task: ``goal_tolerance`` η (m, 0.003), ``reward_type`` (``"sparse"``/``"dense"``),
      ``drop_penalty`` (1.0), ``goal_sampler``, ``reachable_goal_fn``,
      ``require_reachable_goal``.
    * ``render_mode``: ``None`` or ``"rgb_array"``; ``render_size`` (pixels, 320).

    ``info``: ``is_success``, ``dropped``, ``distance`` (m, observed), ``actuation`` (2,, the
    hand's actuation now: where the servos have got to), ``action`` (the last commanded
    actuation index), ``valid`` (observation trusted).

    ## Version History
    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        object_radius: float = DEFAULT_OBJECT_RADIUS,
        *,
        library: EnergyMapLibrary | None = None,
        hand: HandParams | None = None,
        backend: str = "sim",
        control_period: float = DEFAULT_CONTROL_PERIOD,
        mobility: float = DEFAULT_MOBILITY,
        max_speed: float = DEFAULT_MAX_SPEED,
        friction_force: float = DEFAULT_FRICTION_FORCE,
        process_noise: float = DEFAULT_PROCESS_NOISE,
        observation_noise: float = DEFAULT_OBSERVATION_NOISE,
        actuation_ramp: bool = True,
        observe_actuation: bool = False,
        goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
        reward_type: RewardType = "sparse",
        drop_penalty: float = DEFAULT_DROP_PENALTY,
        goal_sampler: GoalSampler | None = None,
        reachable_goal_fn: ReachableGoalFn | None = None,
        require_reachable_goal: bool = False,
        render_mode: str | None = None,
        render_size: int = 320,
        **backend_kwargs: Any,
    ) -> None:
        self._configure(
            object_radius=object_radius, library=library, hand=hand,
            control_period=control_period, mobility=mobility, max_speed=max_speed,
            friction_force=friction_force, process_noise=process_noise,
            observation_noise=observation_noise, actuation_ramp=actuation_ramp,
            observe_actuation=observe_actuation, goal_tolerance=goal_tolerance,
            reward_type=reward_type, drop_penalty=drop_penalty, goal_sampler=goal_sampler,
            reachable_goal_fn=reachable_goal_fn, require_reachable_goal=require_reachable_goal,
            render_mode=render_mode, render_size=render_size,
        )
        self.dynamics: Dynamics = make_dynamics(backend, self.library, self.params,
                                                **backend_kwargs)
        self.action_space = spaces.Discrete(self.library.n_maps)
        self._n_actions = int(self.library.n_maps)
        self.observation_space = goal_observation_space(self.library, self.observe_actuation)
        self._goal = np.zeros(2)
        self._goal32 = np.zeros(2, dtype=np.float32)
        self._obs = np.zeros(2, dtype=np.float32)
        self._action = 0
        self._dropped = False

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, Any]]:
        """Draw a start and a goal (see Starting State) and place the object."""
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - {"start", "goal", "require_reachable_goal"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: 'start', "
                             "'goal', 'require_reachable_goal'")
        start, goal = sample_task(
            self.library, self.np_random, goal_tolerance=self.goal_tolerance,
            start=opts.get("start"), goal=opts.get("goal"),
            require_reachable_goal=bool(opts.get("require_reachable_goal",
                                                 self.require_reachable_goal)),
            goal_sampler=self.goal_sampler, reachable_goal_fn=self.reachable_goal_fn,
        )
        self._goal = goal
        self._goal32 = goal.astype(np.float32)
        obs = self.dynamics.reset(start, self.np_random)
        self._action = int(self.dynamics.action)
        self._dropped = False
        return self._result(obs.position, obs.caged, obs.valid)[::2]  # (obs, info)

    def step(
        self, action: int | np.integer
    ) -> tuple[dict[str, NDArray[np.float32]], float, bool, bool, dict[str, Any]]:
        """Apply actuation pair ``action`` for one control period."""
        if isinstance(action, np.ndarray) and action.shape == () and action.dtype.kind in "iu":
            action = action.item()
        if (not (type(action) is int or isinstance(action, np.integer))
                or not 0 <= action < self._n_actions):
            raise ValueError(f"action must be an integer in the action space "
                             f"Discrete({self.action_space.n}), i.e. 0…{self.action_space.n - 1}, "
                             f"got {action!r}")
        self._action = int(action)
        obs = self.dynamics.apply(self._action)
        self._dropped = not obs.caged
        o, reward, info = self._result(obs.position, obs.caged, obs.valid)
        return o, reward, bool(info["is_success"] or info["dropped"]), False, info

    def compute_reward(
        self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any
    ) -> NDArray[np.float64]:
        """Vectorised reward for goals of shape (..., 2), m (see Rewards)."""
        return goal_reward(achieved_goal, desired_goal, info, reward_type=self.reward_type,
                           goal_tolerance=self.goal_tolerance, drop_penalty=self.drop_penalty)

    def render(self) -> NDArray[np.uint8] | None:
        """An HxWx3 uint8 frame (``render_mode="rgb_array"``), else ``None``."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        from t42_env.rendering import render_frame

        true = getattr(self.dynamics, "position", None)
        pos = np.asarray(true if true is not None else self._obs, dtype=float)
        return render_frame(self.library, pos, self._goal, self._action, size=self.render_size,
                            dropped=self._dropped, goal_tolerance=self.goal_tolerance)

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
        g = self._goal32
        self._obs = p
        actuation = self.dynamics.actuation
        observation = (np.concatenate([p, actuation.astype(np.float32)])
                       if self.observe_actuation else p)
        obs = {"observation": observation, "achieved_goal": p.copy(), "desired_goal": g.copy()}
        # goal_distance and reward_from_distance for one env, in floats: the same operations
        # (float64 difference of the float32 positions, hypot), hence the same numbers.
        (px, py), (gx, gy) = p.tolist(), g.tolist()
        dist = float(np.hypot(px - gx, py - gy))
        dropped = not caged
        info = {
            "is_success": bool(caged and dist <= self.goal_tolerance),
            "dropped": dropped,
            "distance": dist,
            "actuation": actuation,
            "action": self._action,
            "valid": bool(valid),
        }
        drop = 1.0 if dropped else 0.0
        if self.reward_type == "sparse":
            goal_term = (1.0 if dist <= self.goal_tolerance else 0.0) * (1.0 - drop)
        else:
            goal_term = -dist / DENSE_DISTANCE_SCALE
        reward = goal_term - self.drop_penalty * drop
        return obs, reward, info


def as_positions(values: ArrayLike | Sequence[ArrayLike], n: int, name: str) -> list[Any]:
    """``None``, one (2,) position or an (n, 2) array → a list of n entries (None or (2,))."""
    if values is None:
        return [None] * n
    arr = np.asarray(values, dtype=float)
    if arr.shape == (2,):
        return [arr] * n
    if arr.shape == (n, 2):
        return list(arr)
    raise ValueError(f"options['{name}'] must be (2,) or ({n}, 2) in m, got shape {arr.shape}")
