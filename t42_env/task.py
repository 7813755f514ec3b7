"""The caging task of ``T42Caging-v0``: what an episode asks, apart from the physics.

:class:`T42Task` (frozen, SI) holds the success radius η, the reward (type, drop penalty) and
the start/goal samplers. Both envs — :class:`t42_env.env.T42CagingEnv` and its numpy-batched
twin :class:`t42_env.vector_env.T42CagingVectorEnv` — take one and call the same
:meth:`T42Task.sample`, :meth:`T42Task.reward` and :meth:`T42Task.is_success`, so the task is
written once (as dm_control's ``Environment(physics, task)``). The reward is a sum of named
terms (:meth:`T42Task.reward_terms`), reported in ``info`` as ``reward_<name>``.

The formulas work on Python floats (the single env's hot path: no array is made) and on
arrays (the vector env, HER's relabelling) with the same operations, hence the same numbers.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.dynamics import _is_real, njit, start_action
from t42_env.energy import placeable, placement_margin
from t42_env.maps import EnergyMapLibrary

RewardType = Literal["sparse", "dense"]
StartSampler = Callable[[EnergyMapLibrary, np.random.Generator], NDArray[np.float64]]
"""``start_sampler(library, rng) -> start`` (m): a position caged under at least one map."""
GoalSampler = Callable[[np.random.Generator, NDArray[np.float64]], ArrayLike | None]
"""``goal_sampler(rng, start) -> goal`` (m): draws a goal the caller knows is reachable, or
``None`` when the start has none (a new start is then drawn)."""
ReachableGoalFn = Callable[[NDArray[np.float64], NDArray[np.float64]], bool]
"""``reachable_goal_fn(start, goal) -> bool``: whether the goal can be reached from the start."""

DEFAULT_GOAL_TOLERANCE = 0.003
"""η, m. The paper does not state it; the same 3 mm as the graph planner's default (above the
1.4 mm snapping error of a 2 mm node grid plus observation noise, well below R)."""
DEFAULT_DROP_PENALTY = 1.0
"""Reward subtracted on the step the object is dropped (reward units)."""
DENSE_DISTANCE_SCALE = 0.01
"""m: the dense reward is −distance / 1 cm."""
MAX_SAMPLE_TRIES = 1000
"""Goal draws per start before sampling gives up on that start."""
MAX_START_TRIES = 100
"""Starts drawn before giving up when no goal can be found from them."""
REWARD_TERMS = ("goal", "drop")
"""The names of the reward's terms (``info["reward_goal"]``, ``info["reward_drop"]``)."""
JITTER = 0.49
"""A drawn position lies within this fraction of a grid spacing of its caged node (< ½, so
the node stays the nearest one)."""
JITTER_TRIES = 8
"""Jitters drawn around a node before :func:`sample_caged_position` takes the node itself."""


def caged_nodes(library: EnergyMapLibrary) -> NDArray[np.int64]:
    """Flat indices (into (nx, ny)) of the grid nodes caged under at least one map
    (:attr:`EnergyMapLibrary.caged_nodes`); ``ValueError`` if there are none."""
    nodes = library.caged_nodes
    if nodes.size == 0:
        raise ValueError("the library cages the object nowhere: no start can be drawn")
    return nodes


class _Nodes(NamedTuple):
    """What :func:`sample_caged_position` reads of a library, as Python numbers (m)."""

    nodes: list[int]  # caged_nodes
    ny: int
    xs: list[float]
    ys: list[float]
    spacing: float
    clear: list[bool]  # per caged node: its whole jitter square is placeable


_NODES: weakref.WeakKeyDictionary[EnergyMapLibrary, _Nodes] = weakref.WeakKeyDictionary()


def _nodes(library: EnergyMapLibrary) -> _Nodes:
    """The library's :class:`_Nodes`, made once (every reset of every env draws from them)."""
    table = _NODES.get(library)
    if table is None:
        nodes = caged_nodes(library)
        i, j = np.divmod(nodes, library.ys.size)
        # The margin is a distance (1-Lipschitz): beyond the jitter square's half-diagonal
        # (+ 1 µm for rounding) every jitter is placeable and needs no test of its own.
        reach = math.sqrt(2.0) * JITTER * library.grid_spacing + 1e-6
        margin = placement_margin(library.hand, library.object_radius,
                                  np.stack([library.xs[i], library.ys[j]], axis=-1))
        table = _Nodes(nodes.tolist(), int(library.ys.size), library.xs.tolist(),
                       library.ys.tolist(), float(library.grid_spacing),
                       (margin > reach).tolist())
        _NODES[library] = table
    return table


def sample_caged_position(library: EnergyMapLibrary, rng: np.random.Generator
                          ) -> NDArray[np.float64]:
    """A uniformly drawn position (m) caged under at least one map: a caged node, jittered
    within its cell (< half a spacing, so the node stays the nearest one) but never where the
    open hand could not hold the object (overlapping an open finger or the palm: no
    equilibrium exists there, and a backend that places the object physically, the MuJoCo
    twin, refuses it) — a jitter that lands there is drawn again, :data:`JITTER_TRIES` times,
    then the node itself (placeable: it is caged). The default start sampler, and the default
    goal draw."""
    t = _nodes(library)
    k = rng.integers(len(t.nodes))
    i, j = divmod(t.nodes[k], t.ny)
    for _ in range(JITTER_TRIES):
        ux, uy = rng.uniform(-JITTER, JITTER, size=2).tolist()
        # Scalar arithmetic on Python floats (the same IEEE operations as on arrays): resets
        # are a per-env Python loop in the vector env, and one every ~30 steps of the single env.
        p = np.array([min(max(t.xs[i] + ux * t.spacing, t.xs[0]), t.xs[-1]),
                      min(max(t.ys[j] + uy * t.spacing, t.ys[0]), t.ys[-1])])
        if t.clear[k] or placeable(library.hand, library.object_radius, p)[0]:
            return p
    return np.array([t.xs[i], t.ys[j]])


def _as_position(library: EnergyMapLibrary, value: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):  # a name ("center"), a ragged list: not numbers
        p = np.full(1, np.nan)
    if p.shape != (2,) or not np.all(np.isfinite(p)) or not bool(library.contains(p)):
        (x0, x1), (y0, y1) = library.bounds
        raise ValueError(f"{name} must be an (x, y) position in m inside x ∈ [{x0:.4f}, "
                         f"{x1:.4f}], y ∈ [{y0:.4f}, {y1:.4f}], got {value!r}")
    return p


def dropped_flags(info: Any) -> Any:
    """``dropped`` from a single info dict, a sequence of info dicts, or a batched info dict
    (absent = not dropped, as in HER's empty relabelling infos)."""
    if info is None:
        return False
    if isinstance(info, Mapping):
        return info.get("dropped", False)
    return np.array([bool(i.get("dropped", False)) if isinstance(i, Mapping) else False
                     for i in info])


@njit(cache=True)
def point_distance(px: float, py: float, gx: float, gy: float) -> float:
    """|p − g| (m) of one pair of points, in floats: libm's hypot of the float64 differences,
    as :func:`goal_distance` (``np.hypot``) computes it, hence the same number — without
    making an array (the single env's every step)."""
    return math.hypot(px - gx, py - gy)


def goal_distance(achieved_goal: ArrayLike, desired_goal: ArrayLike) -> NDArray[np.float64]:
    """Euclidean distance (m) between goals (..., 2), in float64 (one formula for all callers)."""
    d = np.subtract(achieved_goal, desired_goal, dtype=np.float64)
    return np.hypot(d[..., 0], d[..., 1])


@dataclass(frozen=True)
class T42Task:
    """Bring the caged object within η of a goal without dropping it.

    ``goal_tolerance`` η (m); ``reward_type`` ``"sparse"`` (1 within η and still caged, else 0)
    or ``"dense"`` (−distance / 1 cm); ``drop_penalty`` subtracted on the step the object is
    dropped. Starts come from ``start_sampler(library, rng)`` (default: uniform over the caged
    nodes, jittered); goals from ``goal_sampler(rng, start)`` when given, else drawn like the
    starts farther than η away — with ``require_reachable_goal`` until
    ``reachable_goal_fn(start, goal)`` holds.
    """

    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE
    """η, m."""
    reward_type: RewardType = "sparse"
    drop_penalty: float = DEFAULT_DROP_PENALTY
    """Reward units, ≥ 0."""
    start_sampler: StartSampler = sample_caged_position
    goal_sampler: GoalSampler | None = None
    reachable_goal_fn: ReachableGoalFn | None = None
    require_reachable_goal: bool = False

    def __post_init__(self) -> None:
        if self.reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {self.reward_type!r}")
        if not (_is_real(self.goal_tolerance) and 0 < self.goal_tolerance < 0.1):
            raise ValueError(f"goal_tolerance (η) must be in (0, 0.1) m, got "
                             f"{self.goal_tolerance!r}")
        if not (_is_real(self.drop_penalty) and math.isfinite(self.drop_penalty)
                and self.drop_penalty >= 0):
            raise ValueError(f"drop_penalty must be a finite number ≥ 0, got "
                             f"{self.drop_penalty!r}")
        # Plain floats: the reward runs on every step.
        object.__setattr__(self, "goal_tolerance", float(self.goal_tolerance))
        object.__setattr__(self, "drop_penalty", float(self.drop_penalty))
        object.__setattr__(self, "require_reachable_goal", bool(self.require_reachable_goal))

    # ------------------------------------------------------------------ episodes
    def sample(
        self,
        library: EnergyMapLibrary,
        rng: np.random.Generator,
        *,
        start: ArrayLike | None = None,
        goal: ArrayLike | None = None,
        require_reachable_goal: bool | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Start and goal (m) of an episode (``start``/``goal`` given: checked and kept;
        ``require_reachable_goal``: ``None`` = the task's own).

        A drawn start from which no goal is found (the sampler returns ``None``, or no draw is
        reachable) is drawn again. Demanding reachability with neither a sampler nor a checker
        is an error: without the graph the env cannot know what is reachable.
        """
        reachable = (self.require_reachable_goal if require_reachable_goal is None
                     else bool(require_reachable_goal))
        if reachable and self.goal_sampler is None and self.reachable_goal_fn is None:
            raise ValueError("require_reachable_goal needs a goal_sampler or a "
                             "reachable_goal_fn (e.g. from agents.graph); the env alone cannot "
                             "tell what is reachable")
        if start is not None:
            s = _as_position(library, start, "options['start']")
            start_action(library, s)  # raises ValueError if no map cages it
        if goal is not None:
            g = _as_position(library, goal, "options['goal']")
            try:
                start_action(library, g)
            except ValueError:
                raise ValueError(f"options['goal'] {g.tolist()} m is not caged under any map: "
                                 "no actuation can hold the object there") from None
            if start is None:  # a start the goal is not already reached from
                for _ in range(MAX_SAMPLE_TRIES):
                    s = self.start_sampler(library, rng)
                    if math.dist(s, g) > self.goal_tolerance:
                        break
                else:
                    raise ValueError(f"no start drawn farther than η = "
                                     f"{self.goal_tolerance * 1e3:g} mm from options['goal'] "
                                     f"{g.tolist()} m in {MAX_SAMPLE_TRIES} draws")
            elif math.dist(s, g) <= self.goal_tolerance:
                raise ValueError(f"options['goal'] {g.tolist()} m lies within η = "
                                 f"{self.goal_tolerance * 1e3:g} mm of options['start'] "
                                 f"{s.tolist()} m: the episode would be won before its first "
                                 "step")
            if reachable and self.reachable_goal_fn is not None and not self.reachable_goal_fn(
                    s, g):
                raise ValueError(f"options['goal'] {g.tolist()} is not reachable from "
                                 f"{s.tolist()}")
            return s, g
        tries = MAX_START_TRIES if start is None else 1
        for _ in range(tries):
            if start is None:
                s = self.start_sampler(library, rng)
            g = self._draw_goal(library, rng, s, reachable)
            if g is not None:
                return s, g
        raise ValueError(f"no goal satisfying the constraints from "
                         f"{'any of ' if start is None else ''}{tries} start(s) "
                         f"({MAX_SAMPLE_TRIES} goal draws each)")

    def _draw_goal(self, library: EnergyMapLibrary, rng: np.random.Generator,
                   s: NDArray[np.float64], reachable: bool) -> NDArray[np.float64] | None:
        """A goal for start ``s`` (see :meth:`sample`), or ``None`` if none is found."""
        if self.goal_sampler is not None:
            g = self.goal_sampler(rng, s)
            return None if g is None else _as_position(library, g, "goal_sampler's goal")
        for _ in range(MAX_SAMPLE_TRIES):
            g = sample_caged_position(library, rng)
            if math.dist(s, g) <= self.goal_tolerance:
                continue
            if reachable and not self.reachable_goal_fn(s, g):  # type: ignore[misc]
                continue
            return g
        return None

    # ------------------------------------------------------------------ reward
    def is_success(self, distance: Any, caged: Any) -> Any:
        """Within η of the goal (distance in m) and still caged: a bool for floats, an array
        for arrays."""
        return caged & (distance <= self.goal_tolerance)

    def reward_terms(self, distance: Any, dropped: Any) -> dict[str, Any]:
        """The reward's named terms (:data:`REWARD_TERMS`) for goal distances (m) and dropped
        flags (floats or arrays): ``goal`` (sparse: 1 within η and not dropped, else 0 —
        terminating on success and on a drop, 0/1 rewards make dropping no better than
        failing; dense: −distance / 1 cm) and ``drop`` (−drop_penalty if dropped)."""
        # Python bools by identity (the single env's every step), anything else as an array.
        drop = (1.0 if dropped is True else 0.0 if dropped is False
                else np.asarray(dropped, dtype=np.float64))
        if self.reward_type == "sparse":
            goal = (distance <= self.goal_tolerance) * (1.0 - drop)
        else:
            goal = -distance / DENSE_DISTANCE_SCALE
        return {"goal": goal, "drop": -self.drop_penalty * drop}

    def reward(self, distance: Any, dropped: Any) -> Any:
        """The sum of :meth:`reward_terms`."""
        terms = self.reward_terms(distance, dropped)
        return terms["goal"] + terms["drop"]

    def compute_reward(self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any
                       ) -> NDArray[np.float64]:
        """Vectorised reward for goals (..., 2) m, ``dropped`` read from ``info`` (the envs'
        ``compute_reward``, usable by HER)."""
        distance = goal_distance(achieved_goal, desired_goal)
        drop = np.asarray(dropped_flags(info), dtype=np.float64)
        return self.reward(distance, drop)
