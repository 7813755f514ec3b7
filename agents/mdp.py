"""The sampled MDP over the node grid, and the planner a user would deploy on it.

The paper's gradient graph keeps one arrow per (node, action) that passes an angle test; what an
action *does* in one control period is a distribution. :class:`SampledMDP` samples it from the
env's own dynamics: from every node n of the graph's node grid and every action l that cages the
object there, ``samples`` runs of one control period of :func:`t42_env.dynamics.flow_step` with
the env's process noise (servos at l's pair, ``held_actuation="commanded"`` as in the flow graph)
give the outcomes — the landing positions, continuous, and whether the object stayed caged.

Per goal g and tolerance η, :meth:`SampledMDP.solve` runs value iteration on

    Q(n, l) = 1/K Σ_k [ landing_k within η of g and caged ]
              + γ/K Σ_k [ caged, not within η ] · V(node(landing_k)),   V(n) = max_l Q(n, l),

so V(n) is the probability of reaching the goal before dropping it, each step discounted by γ
(shorter is better at equal probability; γ → 1 gives the plain probability). A landing that is
within η of g *ends* the episode (success), as in the env, so the goal region is the continuous
η-disk, not a node.

:class:`MDPPolicy` acts in closed loop: it snaps the observed position to its node, takes the
``lookahead`` best actions by Q there, runs each once (noise-free) from the *observed* position
— the object is rarely on a node — and picks the one whose landing is worth most
(1 within η, 0 dropped, γ·V of its node otherwise). Where V is 0 around the object (no way to
the goal in the model) it recovers greedily toward the goal and gives up (``decide``) only
after ``patience`` such decisions in a row.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.graph import DEFAULT_NODE_STEP, NodeGrid
from agents.policies import GreedyGradientPolicy, _Policy, _shape_actions, split_observation
from t42_env.dynamics import (
    FlowParams,
    FlowPlan,
    flow_step,
    njit,
    ramp_actuations,
    start_actions,
)
from t42_env.env import DEFAULT_GOAL_TOLERANCE
from t42_env.maps import EnergyMapLibrary

if TYPE_CHECKING:  # the annotation only: a sampler works without a search
    from agents.flow_search import FlowSearch

DEFAULT_SAMPLES = 8
"""Noisy runs per (node, action). The process noise is 10 % of the travel (≤ 1 mm per action at
v_max), a small cloud: 8 samples resolve drop risks of ≳ 10 % and the spread over neighbouring
nodes."""
DEFAULT_DISCOUNT = 0.97
"""γ per control period: at equal success probability, a 10-step path beats a 20-step one by
γ¹⁰ ≈ 0.74 — enough to prefer short paths, small enough not to trade much probability for speed."""
DEFAULT_LOOKAHEAD = 8
"""Actions (best by Q at the node) re-simulated from the observed position at each decision:
the node's Q ranks them from the node, the rollouts re-check the best from where the object
is (fewer candidates lost success on the reachable 18 mm tasks: ``docs/log.md``)."""
DEFAULT_ROLLOUTS = 8
"""Noisy runs per candidate action at each decision (8 candidates × 8 runs: one kernel call)."""
DEFAULT_PATIENCE = 3
"""Decisions in a row with no way to the goal (V = 0) before the policy gives up."""
CHUNK = 65_536
"""Flow simulations per batch while building (progress and memory)."""


@dataclass(frozen=True)
class GoalValues:
    """The solution for one goal (m) with ``goal_tolerance`` (m) and ``discount``: ``value``
    per state (a node, or a (node, pair) of the servo MDP), ``q`` (P,) per row where the solver
    keeps it (``None``: the servo MDP gives a state's rows on demand, ServoMDP.q_values)."""

    goal: NDArray[np.float64]
    value: NDArray[np.float64]
    q: NDArray[np.float64] | None
    iterations: int
    solve_seconds: float
    goal_tolerance: float
    discount: float


@dataclass(frozen=True, eq=False)
class SampledRows:
    """What both sampled MDPs are: per state, a contiguous block of rows (one per action) with
    ``samples`` outcomes each, from the env's dynamics ``params`` on ``library``'s node
    ``grid``, noise from one generator seeded ``seed``. ``row_start`` (S + 1,): state s's rows
    are ``row_start[s]:row_start[s+1]``; ``row_action`` (P,)."""

    library: EnergyMapLibrary
    grid: NodeGrid
    params: FlowParams
    samples: int
    seed: int
    row_start: NDArray[np.int64]
    row_action: NDArray[np.int64]
    build_seconds: float

    @property
    def n_rows(self) -> int:
        """(state, action) rows."""
        return int(self.row_action.size)

    def rows(self, state: int) -> slice:
        """State ``state``'s rows."""
        return slice(int(self.row_start[state]), int(self.row_start[state + 1]))

    def node_of(self, xy: ArrayLike) -> int:
        """The node nearest to ``xy`` (m) (:meth:`NodeGrid.node_of`)."""
        return self.grid.node_of(xy)


@dataclass(frozen=True, eq=False)
class SampledMDP(SampledRows):
    """Outcome samples of every caging (node, action) pair; rows sorted by node, then action.

    ``row_start`` (n + 1,): node n's rows are ``row_start[n]:row_start[n+1]``; ``row_action``
    (P,); ``landing`` (P, K, 2) m; ``held`` (P, K); ``landing_node`` (P, K), −1 where dropped
    or off the node set.
    """

    landing: NDArray[np.float64]
    held: NDArray[np.bool_]
    landing_node: NDArray[np.int64]

    @classmethod
    def build(
        cls,
        library: EnergyMapLibrary,
        *,
        node_step: float = DEFAULT_NODE_STEP,
        samples: int = DEFAULT_SAMPLES,
        params: FlowParams = FlowParams(),
        seed: int = 0,
        held_actuation: str = "commanded",
        progress: bool = False,
    ) -> SampledMDP:
        """Sample ``samples`` noisy control periods from every node under every caging action
        (the env's dynamics ``params``, noise drawn from one generator seeded ``seed``)."""
        from tqdm.auto import tqdm

        if not (isinstance(samples, int | np.integer) and samples >= 1):
            raise ValueError(f"samples must be a positive integer, got {samples!r}")
        if held_actuation not in ("commanded", "caging"):
            raise ValueError(f"held_actuation must be 'commanded' or 'caging', got "
                             f"{held_actuation!r}")
        t0 = time.perf_counter()
        grid = NodeGrid(library, node_step)
        nodes = np.arange(grid.n)
        xy = np.broadcast_to(grid.positions[:, None, :], (grid.n, library.n_maps, 2))
        caged = library.is_caged(np.broadcast_to(np.arange(library.n_maps), xy.shape[:2]), xy)
        row_node, row_action = np.nonzero(caged)  # sorted by node, then action
        n_rows = row_node.size
        pos = np.repeat(grid.positions[row_node], samples, axis=0)
        act = np.repeat(row_action, samples)
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal(pos.shape)
        start = None
        if held_actuation == "caging":
            # Each sample starts from a pair drawn among those that cage the object at its node:
            # the hand holds one of them, the model does not know which.
            first = np.searchsorted(row_node, np.arange(grid.n))
            count = np.bincount(row_node, minlength=grid.n)
            src = np.repeat(row_node, samples)
            pick = first[src] + (rng.random(src.size) * count[src]).astype(np.int64)
            start = library.actuations[row_action[pick]]
        out = np.empty_like(pos)
        held = np.empty(pos.shape[0], dtype=bool)
        if start is None:
            # Every sample of a row starts alike and the noise comes after the flow: integrate
            # each row once, perturb it K times (FlowPlan.samples).
            plan = FlowPlan.build(library, params, params.process_noise)
            src = np.ascontiguousarray(grid.positions[row_node])
            acts = row_action.astype(np.int64)
            z = noise.reshape(n_rows, samples, 2)
            rows_out = out.reshape(n_rows, samples, 2)
            rows_held = held.reshape(n_rows, samples)
            step = max(1, CHUNK // samples)
            for lo in tqdm(range(0, n_rows, step), desc="MDP samples", unit="chunk",
                           leave=False, disable=not progress):
                hi = min(lo + step, n_rows)
                rows_out[lo:hi], rows_held[lo:hi] = plan.samples(
                    src[lo:hi], acts[lo:hi], np.ascontiguousarray(z[lo:hi]),
                    np.ascontiguousarray(plan.pairs[acts[lo:hi]]))
        else:
            for lo in tqdm(range(0, pos.shape[0], CHUNK), desc="MDP samples", unit="chunk",
                           leave=False, disable=not progress):
                hi = min(lo + CHUNK, pos.shape[0])
                out[lo:hi], held[lo:hi] = flow_step(library, pos[lo:hi], act[lo:hi], params,
                                                    rng=noise[lo:hi], actuations=start[lo:hi])
        node, _ = grid.nearest(out)
        landing_node = np.where(held, node, -1)
        row_start = np.searchsorted(row_node, np.append(nodes, grid.n)).astype(np.int64)
        return cls(
            library=library, grid=grid, params=params, samples=int(samples), seed=int(seed),
            row_start=row_start, row_action=row_action.astype(np.int64),
            landing=out.reshape(n_rows, samples, 2), held=held.reshape(n_rows, samples),
            landing_node=landing_node.reshape(n_rows, samples).astype(np.int64),
            build_seconds=time.perf_counter() - t0,
        )

    @property
    def n_nodes(self) -> int:
        """Nodes of the grid."""
        return self.grid.n

    def solve(
        self,
        goal: ArrayLike,
        *,
        goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
        discount: float = DEFAULT_DISCOUNT,
        tolerance: float = 1e-5,
        max_iterations: int = 1000,
    ) -> GoalValues:
        """Value iteration for ``goal`` (m): V per node and Q per row (see the module)."""
        if not 0.0 < discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {discount!r}")
        t0 = time.perf_counter()
        g = np.asarray(goal, dtype=float).reshape(2)
        hit = self.held & (np.hypot(self.landing[..., 0] - g[0],
                                    self.landing[..., 1] - g[1]) <= goal_tolerance)
        reward = hit.mean(axis=1)
        go_on = np.where(hit, -1, self.landing_node)  # a hit ends the episode
        value = np.zeros(self.n_nodes)
        q = np.zeros(self.n_rows)
        # Sweep outward from the goal: value flows from it, so one Gauss–Seidel sweep in this
        # order carries it most of the way (same fixed point, far fewer sweeps).
        order = np.argsort(np.hypot(self.grid.positions[:, 0] - g[0],
                                    self.grid.positions[:, 1] - g[1]), kind="stable")
        iterations = _value_iteration(self.row_start, go_on, reward, float(discount),
                                      float(tolerance), int(max_iterations), value, q, order)
        return GoalValues(goal=g, value=value, q=q, iterations=int(iterations),
                          solve_seconds=time.perf_counter() - t0,
                          goal_tolerance=float(goal_tolerance), discount=float(discount))

    def goal_reachable(self, start: ArrayLike, goal: ArrayLike, *,
                       goal_tolerance: float = DEFAULT_GOAL_TOLERANCE) -> bool:
        """Whether the MDP reaches ``goal`` from ``start``'s node with probability > 0 (the
        honest reachability: paths of actions in the env's own dynamics)."""
        node = self.node_of(np.asarray(start, dtype=float))
        return bool(self.solve(goal, goal_tolerance=goal_tolerance, discount=1.0,
                               max_iterations=self.n_nodes).value[node] > 0.0)

    def reachable_nodes(self, start: ArrayLike) -> NDArray[np.bool_]:
        """Nodes (n,) that some sequence of actions can carry the object to from ``start``'s
        node with probability > 0: breadth-first over every sample's landing (held)."""
        from scipy.sparse import csgraph

        order = csgraph.breadth_first_order(self._transitions, self.node_of(
            np.asarray(start, dtype=float)), directed=True, return_predecessors=False)
        seen = np.zeros(self.n_nodes, dtype=bool)
        seen[order] = True
        return seen

    @cached_property
    def _transitions(self) -> Any:
        """(n, n) CSR: s → t when a sample from s lands (held) at node t."""
        from scipy import sparse

        src = np.repeat(np.repeat(np.arange(self.n_nodes), np.diff(self.row_start)),
                        self.samples)
        dst = self.landing_node.ravel()
        ok = dst >= 0
        return sparse.csr_matrix((np.ones(int(ok.sum())), (src[ok], dst[ok])),
                                 shape=(self.n_nodes, self.n_nodes))

class WorldGoalSampler:
    """``goal_sampler(rng, start) -> goal`` (m) whose goals are reachable *in the world the agent
    acts in* — the sampled MDP of the env's own dynamics — not in the paper's gradient graph: a
    node :meth:`SampledMDP.reachable_nodes` finds from the start, farther than η, jittered by up
    to a quarter node step (its landings, within 1.4 mm of the node, then fall inside η = 3 mm
    of the goal). ``None`` when the start reaches nothing.

    The MDP chains snapped landings, which can promise goals no command sequence reaches from
    where the object really is (``docs/design/planners.md``, "World-reachable goals").
    With ``search`` (an :class:`agents.flow_search.FlowSearch` of the same world) a candidate
    counts only where the noise-free world itself reaches it from the start; up to
    ``max_tries`` candidates per start (then ``None``: the task set redraws the start)."""

    def __init__(self, mdp: SampledRows, *, goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
                 search: FlowSearch | None = None, max_tries: int = 4) -> None:
        if not (isinstance(max_tries, int | np.integer) and max_tries >= 1):
            raise ValueError(f"max_tries must be a positive integer, got {max_tries!r}")
        self.mdp = mdp
        self.goal_tolerance = float(goal_tolerance)
        self.search = search
        self.max_tries = int(max_tries)
        self.rejected = 0
        """Candidates the flow search did not confirm."""

    def __call__(self, rng: np.random.Generator, start: ArrayLike) -> NDArray[np.float64] | None:
        s = np.asarray(start, dtype=float)
        pos = self.mdp.grid.positions
        far = np.hypot(pos[:, 0] - s[0], pos[:, 1] - s[1]) > self.goal_tolerance
        nodes = np.flatnonzero(self.mdp.reachable_nodes(s) & far)
        for _ in range(self.max_tries if nodes.size else 0):
            p = pos[nodes[rng.integers(nodes.size)]]
            g = p + rng.uniform(-0.25, 0.25, size=2) * self.mdp.grid.step
            g = g if bool(self.mdp.library.contains(g)) else p
            if self.search is None or self.search.reaches(s, g):
                return g
            self.rejected += 1
        return None


@njit(cache=True)
def _value_iteration(row_start, go_on, reward, discount, tolerance, max_iterations, value, q,
                     order):
    """Gauss–Seidel value iteration in place, sweeping nodes in ``order``: Q(row) = reward +
    γ·mean_k V[go_on[row, k]] (−1 = ends), V(n) = max(0, max over its rows). Returns the sweeps
    run (until no value changes by more than ``tolerance``)."""
    k_samples = go_on.shape[1]
    for it in range(max_iterations):
        delta = 0.0
        for s in order:
            best = 0.0
            for r in range(row_start[s], row_start[s + 1]):
                acc = 0.0
                for k in range(k_samples):
                    t = go_on[r, k]
                    if t >= 0:
                        acc += value[t]
                qr = reward[r] + discount * acc / k_samples
                q[r] = qr
                if qr > best:
                    best = qr
            change = abs(best - value[s])
            if change > delta:
                delta = change
            value[s] = best
        if delta < tolerance:
            return it + 1
    return max_iterations


class ClosedLoopPolicy(_Policy):
    """What the closed-loop MDP policies share: the goal-solution cache (LRU, ``cache``), the
    servo follower, the step loop and the give-up rule. A subclass chooses the action
    (:meth:`_choose`: ``None`` where its model sees no way) and may change the recovery
    (:meth:`_recover`, default: greedy toward the goal); after ``patience`` recoveries in a row
    the policy gives up (``decide``)."""

    def __init__(
        self,
        mdp: Any,
        *,
        goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
        discount: float = DEFAULT_DISCOUNT,
        lookahead: int = DEFAULT_LOOKAHEAD,
        patience: int = DEFAULT_PATIENCE,
        rollouts: int = DEFAULT_ROLLOUTS,
        seed: int = 0,
        cache: int = 64,
    ) -> None:
        if not (isinstance(rollouts, int | np.integer) and rollouts >= 1):
            raise ValueError(f"rollouts must be a positive integer, got {rollouts!r}")
        self.mdp = mdp
        self.rollouts = int(rollouts)
        self._rng = np.random.default_rng(seed)
        # The env's flow, built once (a decision runs lookahead × rollouts periods).
        self._plan = FlowPlan.build(mdp.library, mdp.params, mdp.params.process_noise)
        self.library = mdp.library
        self.n_actions = int(mdp.library.n_maps)
        self.goal_tolerance = float(goal_tolerance)
        self.discount = float(discount)
        self.lookahead = int(lookahead)
        self.patience = int(patience)
        self._cache: OrderedDict[tuple[float, float], Any] = OrderedDict()
        self._cache_size = int(cache)
        self._greedy = GreedyGradientPolicy(mdp.library)
        self._stuck = 0
        self._last_goal: tuple[float, float] | None = None
        self._actuation: NDArray[np.float64] | None = None

    def values(self, goal: ArrayLike) -> Any:
        """The (cached) solution for ``goal`` (m)."""
        key = tuple(float(v) for v in np.asarray(goal, dtype=float).reshape(2))
        hit = self._cache.get(key)
        if hit is None:
            hit = self.mdp.solve(key, goal_tolerance=self.goal_tolerance,
                                 discount=self.discount)
            self._cache[key] = hit
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return hit

    def decide(
        self,
        observation: Mapping[str, ArrayLike],
        state: Any = None,
        episode_start: ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Actions and give-up flags (``predict`` returns the actions) for one observation or
        a batch. With ``observe_actuation`` the
        observation carries the hand's actuation; otherwise the policy follows it itself — from
        the env's reset rule (the loosest caging pair at the first position of a task: a new
        goal or ``episode_start``) through the servos' ramp after each of its actions — which is
        exact in the simulator and an estimate on any other world."""
        p, g, single = split_observation(observation)
        obs = np.atleast_2d(np.asarray(observation["observation"], dtype=float))
        observed = obs[:, 2:4] if obs.shape[1] == 4 else None
        starts = (np.zeros(p.shape[0], dtype=bool) if episode_start is None
                  else np.broadcast_to(np.asarray(episode_start, dtype=bool), (p.shape[0],)))
        out, no_path = self._decide(p, g, observed, starts)
        return _shape_actions(out, single), _shape_actions(no_path, single)

    def _act(self, p: NDArray, g: NDArray, deterministic: bool
             ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        return self._decide(p, g, None, np.zeros(p.shape[0], dtype=bool))

    def _decide(self, p: NDArray, g: NDArray, observed: NDArray | None,
                starts: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        out = np.empty(p.shape[0], dtype=np.int64)
        no_path = np.zeros(p.shape[0], dtype=bool)
        if p.shape[0] > 1 and observed is None:
            raise ValueError("a batch of observations needs the actuation in them "
                             "(observe_actuation=True): the policy follows one hand only")
        for k in range(p.shape[0]):
            goal_key = (float(g[k, 0]), float(g[k, 1]))
            first = False
            if goal_key != self._last_goal or starts[k]:  # a new task: reset the followers
                self._stuck, self._last_goal = 0, goal_key
                held_by = self._reset_guess(p[k])
                self._actuation = (None if held_by < 0
                                   else self.library.actuations[held_by].copy())
                first = observed is None  # the pair is the reset rule's guess
            actuation = observed[k] if observed is not None else self._actuation
            a = (self._choose(p[k], g[k], actuation, first)
                 if bool(self.library.contains(p[k])) else None)
            if a is None:
                self._stuck += 1
                no_path[k] = self._stuck >= self.patience
                a = self._recover(p[k], g[k], actuation)
            else:
                self._stuck = 0
            if actuation is not None:
                self._actuation = ramp_actuations(self.library, np.reshape(actuation, (1, 2)),
                                                  [a], self.mdp.params)[0]
            out[k] = a
        return out, no_path

    def _choose(self, p: NDArray, g: NDArray, actuation: NDArray | None, first: bool
                ) -> int | None:
        """The action for the object at ``p`` toward ``g`` (m) with the servos at
        ``actuation`` (``None``: unknown; ``first``: the reset rule's guess), or ``None``."""
        raise NotImplementedError

    def _recover(self, p: NDArray, g: NDArray, actuation: NDArray | None) -> int:
        """The action where the model sees no way: greedy toward the goal."""
        return int(self._greedy.actions(p[None], g[None])[0])

    def _reset_guess(self, observed: NDArray[np.float64]) -> int:
        """The pair the env's reset rule most likely chose for an object observed at
        ``observed`` (m): the rule at the observation, else — an observation just outside the
        caged workspace — the most common answer over draws of the true position; −1 if none."""
        held_by = int(start_actions(self.library, observed.reshape(1, 2))[0])
        if held_by >= 0:
            return held_by
        sigma = max(self.mdp.params.observation_noise, 1e-4)
        draws = start_actions(self.library, observed + sigma * self._rng.standard_normal((32, 2)))
        draws = draws[draws >= 0]
        return int(np.bincount(draws).argmax()) if draws.size else -1


class MDPPolicy(ClosedLoopPolicy):
    """Closed-loop policy on a :class:`SampledMDP` (see the module): re-plans from the observed
    position at every step, recovers greedily where the model sees no way, gives up after
    ``patience`` such steps (``decide``). Goal solutions are cached (LRU, ``cache``)."""

    mdp: SampledMDP

    @classmethod
    def from_library(cls, library: EnergyMapLibrary, *, node_step: float = DEFAULT_NODE_STEP,
                     samples: int = DEFAULT_SAMPLES, params: FlowParams = FlowParams(),
                     seed: int = 0, **kwargs: float) -> MDPPolicy:
        """Build the MDP (``node_step`` m, ``samples`` per pair, the env's ``params``) and the
        policy on it."""
        return cls(SampledMDP.build(library, node_step=node_step, samples=samples,
                                    params=params, seed=seed), **kwargs)  # type: ignore[arg-type]

    def action(self, position: ArrayLike, goal: ArrayLike,
               actuation: ArrayLike | None = None) -> int | None:
        """The action for the object at ``position`` toward ``goal`` (m) with the hand at
        ``actuation`` (``None``: at each candidate's own pair), or ``None`` where the model has
        no way to the goal from here."""
        p = np.asarray(position, dtype=float).reshape(2)
        g = np.asarray(goal, dtype=float).reshape(2)
        sol = self.values(g)
        rows = self.mdp.rows(self.mdp.node_of(p))
        q = sol.q[rows]
        if q.size == 0 or q.max() <= 0.0:
            return None
        order = np.argsort(-q, kind="stable")[: self.lookahead]
        actions = self.mdp.row_action[rows][order]
        # The one step that matters now, from where the object and the servos really are: the
        # servos' ramp from the current actuation can cross maps that let the object go.
        # ``rollouts`` noisy runs each (the env's process noise, from the policy's own seeded
        # generator): a step that lands on the goal on average but overshoots into a region
        # with no way back half the time is worth half.
        k = self.rollouts
        start = (self._plan.pairs[actions] if actuation is None else np.repeat(
            np.asarray(actuation, dtype=float).reshape(1, 2), actions.size, axis=0))
        out, held = self._plan.samples(
            np.repeat(p[None], actions.size, axis=0), actions.astype(np.int64),
            self._rng.standard_normal((actions.size, k, 2)), np.ascontiguousarray(start))
        out, held = out.reshape(-1, 2), held.ravel()
        node, _ = self.mdp.grid.nearest(out)
        later = np.where(node >= 0, sol.value[np.maximum(node, 0)], 0.0)
        reached = np.hypot(out[:, 0] - g[0], out[:, 1] - g[1]) <= self.goal_tolerance
        score = np.where(held, np.where(reached, 1.0, self.discount * later), 0.0)
        return int(actions[int(np.argmax(score.reshape(-1, k).mean(axis=1)))])  # ties: better Q

    def _choose(self, p: NDArray, g: NDArray, actuation: NDArray | None, first: bool
                ) -> int | None:
        return self.action(p, g, actuation)
