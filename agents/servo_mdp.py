"""The sampled MDP over (node, servo pair): the object's node *and* where the servos are.

With the actuation ramp the env's state is the object's position and the servos' actuation, not
the position alone: the same command from the same node does different things when the servos
start from different pairs, and the node-only :class:`agents.mdp.SampledMDP` averages that away
(it assumes the servos already sit at the commanded pair). This MDP keeps the pair in the state
and keeps it exact by only commanding pairs the servos reach **within one control period**
(each finger's value within ``actuation_rate × control_period`` of where it is — 0.349 on the
T42, so ±3 steps of the 0.1 value grid, up to 49 commands): after every step the servos sit
exactly at the commanded pair, so the state stays on the grid and the model is Markov up to the
node snap.

States s = (n, p): node n of the node grid and pair p that cages the object there. Rows: every
command l within one period's reach of p that cages at n; ``samples`` noisy control periods of
:class:`t42_env.dynamics.FlowPlan` from n's position with the servos ramping from p to l give
the landings, and the next state is (node(landing), l) where the object stayed caged.

Per goal g and tolerance η, :meth:`ServoMDP.solve` finds the fixed point of

    Q(s, l) = 1/K Σ_k [ held_k, landing_k within η of g ]
              + γ/K Σ_k [ held_k, not within η ] · V(node(landing_k), l),   V(s) = max_l Q(s, l),

the same fixed point as the node MDP's, on ≈ 30× more rows, by policy iteration (greedy
Gauss–Seidel sweeps, each picked policy evaluated exactly over its strongly connected
components, sinks first). :class:`ServoMDPPolicy` acts on it in closed loop from the observed
position and the tracked (or observed) actuation.

On a mirror-symmetric library (:attr:`t42_env.maps.EnergyMapLibrary.mirror_maps`: every hand
library) the build simulates one row of each mirror pair — (x, y), pairs (a, b) → (−x, y),
(b, a) — and stores the other as its mirror image: half the flow integration, an MDP that is
exactly symmetric (without noise, rows simulated directly agree with it but for a few flows
along the palm that stop on a map cell's edge on one side only: a test holds them below 10⁻⁴
of the rows).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.graph import NodeGrid
from agents.mdp import DEFAULT_DISCOUNT, ClosedLoopPolicy, GoalValues, SampledRows
from agents.policies import aligned_actions
from t42_env.dynamics import FlowParams, FlowPlan, njit, start_actions
from t42_env.env import DEFAULT_GOAL_TOLERANCE
from t42_env.maps import EnergyMapLibrary

DEFAULT_SERVO_NODE_STEP = 0.002
"""Node spacing of the servo MDP, m, on maps no coarser (:func:`servo_node_step`). The last
step must land within η = 3 mm of the goal, and the MDP plans it from the node, up to half a
diagonal away from the object (1.4 mm at 2 mm nodes): where the node's landing hits and the
object's misses, the planner circles the goal until it times out. Finer nodes cut that, but
their rows grow with 1/step² (4.1 M rows at 2 mm, 16.4 M at 1 mm for 18 mm) and so do the build
and every solve; measured, they did not raise the success enough to pay for it
(``docs/design/planners.md``, "Node spacing"), while more samples per row did
(:data:`DEFAULT_SERVO_SAMPLES`)."""
DEFAULT_SERVO_SAMPLES = 8
"""Noisy runs per (state, command). A goal's V is the best command's mean over these samples,
so with few of them it is optimistic where the best command's samples were lucky (the
optimizer's curse) — near the goal most of all, where one lucky sample is a hit. Doubling the
samples halves the variance of every mean at twice the build, memory and solve; 8 is where
the confirmed 18 mm tasks stopped gaining (``docs/design/planners.md``, "Samples per row";
``experiments.sample_optimism`` measures the optimism)."""
DEFAULT_NOISE_MARGIN = 2.0
"""The noise the planner plans for, as a multiple of the world's: its MDP samples and its
rollouts draw process and observation noise ``DEFAULT_NOISE_MARGIN`` × the env's. The env's
noise levels are estimates (``t42_env.dynamics``), and a planner that expects more scatter than
it meets keeps clear of the states where a little more would drop the object; 2× balanced the
default world against doubled noise best (``docs/design/planners.md``, "Noise margin")."""
CHUNK = 65_536
"""Flow simulations per batch while building (progress and memory)."""


_LAST_BUILT: list[Any] = []
"""(key, ServoMDP) of the last :meth:`ServoMDP.cached` build in this process, or empty."""


def servo_node_step(library: EnergyMapLibrary) -> float:
    """The servo MDP's default node spacing on ``library``, m: :data:`DEFAULT_SERVO_NODE_STEP`,
    or the map grid's spacing where that is coarser (nodes finer than the maps add nothing)."""
    return max(DEFAULT_SERVO_NODE_STEP, float(library.grid_spacing))


def planning_params(params: FlowParams, noise_margin: float) -> FlowParams:
    """``params`` with the process and observation noise scaled by ``noise_margin`` (≥ 1)."""
    if not (np.isfinite(noise_margin) and noise_margin >= 1.0):
        raise ValueError(f"noise_margin must be a finite number ≥ 1, got {noise_margin!r}")
    return replace(params, process_noise=params.process_noise * noise_margin,
                   observation_noise=params.observation_noise * noise_margin)


def reach_mask(pairs: NDArray[np.float64], reach: float) -> NDArray[np.bool_]:
    """(M, M) bool: command l is within one period's ``reach`` (in units of a, per finger) of
    pair p — both fingers arrive within the period."""
    return np.all(np.abs(pairs[:, None, :] - pairs[None, :, :]) <= reach + 1e-9, axis=2)


@dataclass(frozen=True, eq=False)
class ServoMDP(SampledRows):
    """Outcome samples of every (state, reachable caging command) row; rows sorted by state,
    then command; states sorted by node, then pair.

    ``state_node``/``state_pair`` (S,); ``state_index`` (n, M), −1 where pair p does not cage
    at node n; ``row_start`` (S + 1,); ``row_action`` (P,); ``landing`` (P, K, 2) float32 m;
    ``landing_state`` (P, K) int32, −1 where dropped or off the state set; ``row_travel``
    (P,) float32 m, the farthest of each row's landings from its node.
    """

    reach: float
    state_node: NDArray[np.int64]
    state_pair: NDArray[np.int64]
    state_index: NDArray[np.int64]
    row_state: NDArray[np.int32]
    landing: NDArray[np.float32]
    landing_state: NDArray[np.int32]
    row_travel: NDArray[np.float32]

    @classmethod
    def build(
        cls,
        library: EnergyMapLibrary,
        *,
        node_step: float | None = None,
        samples: int = DEFAULT_SERVO_SAMPLES,
        params: FlowParams = FlowParams(),
        seed: int = 0,
        progress: bool = False,
    ) -> ServoMDP:
        """Sample ``samples`` noisy control periods of every row (the env's dynamics
        ``params``, noise from one generator seeded ``seed``) on nodes ``node_step`` m apart
        (``None``: :func:`servo_node_step`)."""
        from tqdm.auto import tqdm

        if not (isinstance(samples, int | np.integer) and samples >= 1):
            raise ValueError(f"samples must be a positive integer, got {samples!r}")
        if not params.actuation_ramp:
            raise ValueError("ServoMDP models the servos' ramp; with actuation_ramp=False the "
                             "node-only agents.mdp.SampledMDP is exact")
        t0 = time.perf_counter()
        grid = NodeGrid(library, servo_node_step(library) if node_step is None else node_step)
        xy = np.broadcast_to(grid.positions[:, None, :], (grid.n, library.n_maps, 2))
        caged = library.is_caged(np.broadcast_to(np.arange(library.n_maps), xy.shape[:2]), xy)
        state_node, state_pair = np.nonzero(caged)
        n_states = state_node.size
        state_index = np.full(caged.shape, -1, dtype=np.int64)
        state_index[state_node, state_pair] = np.arange(n_states)
        reach = float(library.hand.actuation_rate * params.control_period)
        near = reach_mask(library.actuations, reach)
        row_start, row_state, acts = _rows_of_states(state_node, state_pair, near, caged)
        n_rows = row_state.size
        # A mirror-symmetric world (M_(a,b)(x, y) = M_(b,a)(−x, y)) flows the mirrored row to the
        # mirrored landings: only one row of each mirror pair is simulated, the other is its
        # mirror image (x negated, the landing's state mirrored) — half the integration.
        row_mirror, state_mirror = _mirror_rows(library, grid, state_index, state_node,
                                                state_pair, row_start, acts)
        if row_mirror is None:
            simulated = np.arange(n_rows)
            row_mirror = state_mirror = np.empty(0, dtype=np.int64)  # _settle_landings: none
        else:
            simulated = _first_of_pairs(row_mirror)
        plan = FlowPlan.build(library, params, params.process_noise)
        rng = np.random.default_rng(seed)
        landing = np.empty((n_rows, samples, 2), dtype=np.float32)
        landing_state = np.empty((n_rows, samples), dtype=np.int32)
        row_travel = np.empty(n_rows, dtype=np.float32)
        step = max(1, CHUNK // samples)
        for lo in tqdm(range(0, simulated.size, step), desc="servo-MDP samples", unit="chunk",
                       leave=False, disable=not progress):
            rows = simulated[lo:lo + step]
            s = row_state[rows]
            out, held = plan.samples(
                np.ascontiguousarray(grid.positions[state_node[s]]), acts[rows],
                rng.standard_normal((rows.size, samples, 2)),
                np.ascontiguousarray(library.actuations[state_pair[s]]), parallel=True)
            _settle_landings(out, held, grid.positions, state_node[s], acts[rows],
                             grid.gx[0], grid.gy[0], grid.step, grid.lookup, state_index, rows,
                             row_mirror, state_mirror, landing, landing_state, row_travel)
        mdp = cls(
            library=library, grid=grid, params=params, samples=int(samples), seed=int(seed),
            reach=reach, state_node=state_node.astype(np.int64, copy=False),
            state_pair=state_pair.astype(np.int64, copy=False), state_index=state_index,
            row_start=row_start, row_state=row_state, row_action=acts,
            landing=landing,
            landing_state=landing_state, row_travel=row_travel, build_seconds=0.0,
        )
        _ = mdp._backward  # part of the build: every solve walks it
        object.__setattr__(mdp, "build_seconds", time.perf_counter() - t0)
        return mdp

    @classmethod
    def cached(cls, library: EnergyMapLibrary, *, node_step: float | None = None,
               samples: int = DEFAULT_SERVO_SAMPLES, params: FlowParams = FlowParams(),
               seed: int = 0, progress: bool = False) -> ServoMDP:
        """:meth:`build`, or the same MDP built last in this process for the same maps
        (``library.key``) and arguments: a report evaluates one agent on several task sets and
        worlds, and the build is the slow part (≈ 0.3 GB, so only the last one is kept)."""
        if node_step is None:
            node_step = servo_node_step(library)
        key = (library.key, float(node_step), int(samples), params, int(seed))
        if _LAST_BUILT and _LAST_BUILT[0] == key:
            return _LAST_BUILT[1]
        _LAST_BUILT.clear()
        mdp = cls.build(library, node_step=node_step, samples=samples, params=params, seed=seed,
                        progress=progress)
        _LAST_BUILT.extend((key, mdp))
        return mdp

    @cached_property
    def max_travel(self) -> float:
        """The farthest any landing lies from its row's node, m."""
        return float(self.row_travel.max(initial=0.0))

    @property
    def n_states(self) -> int:
        """(node, caging pair) states."""
        return int(self.state_node.size)

    def solve(
        self,
        goal: ArrayLike,
        *,
        goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
        discount: float = DEFAULT_DISCOUNT,
        tolerance: float = 1e-5,
        max_iterations: int = 1000,
    ) -> GoalValues:
        """V per state for ``goal`` (m) (see the module), by policy iteration: Gauss–Seidel
        Bellman sweeps (``iterations`` of them, until none moves a value by more than
        ``tolerance``), each policy they pick evaluated exactly between them. Q per row is not
        kept (16 M rows at 1 mm nodes): :meth:`q_values` gives a state's rows on demand.

        Why not value iteration alone: under noise the object jitters among neighbouring
        nodes, and around a map's minimum such jitter forms nearly closed clusters of states
        whose values converge at ≈ 0.92 per sweep — 20–80 sweeps of every row. The greedy
        policy's own graph is nearly acyclic (at 1 mm nodes 99 % of the states are alone in
        their strongly connected component, the largest cluster ≈ 4·10³ states), so its exact
        evaluation costs about one sweep of one row per state (:func:`_evaluate_policy`)."""
        if not 0.0 < discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {discount!r}")
        t0 = time.perf_counter()
        g = np.asarray(goal, dtype=float).reshape(2)
        hit_start, hit_row, hit_mask = self._goal_hits(g, goal_tolerance)
        # Sweep only the states that can reach the goal at all, in breadth-first order
        # backward from the states whose rows can hit it: value flows from the goal along
        # these paths, so the first sweep already carries it all the way (the rest stay 0).
        back = self._backward
        order = _backward_bfs(back.indptr, back.indices, np.flatnonzero(np.diff(hit_start)),
                              self.n_states)
        value = np.zeros(self.n_states)
        iterations = _servo_policy_iteration(
            self.row_start, self.landing_state, hit_start, hit_row, hit_mask, float(discount),
            float(tolerance), int(max_iterations), value, order, back.indptr, back.indices)
        return GoalValues(goal=g, value=value, q=None, iterations=int(iterations),
                          solve_seconds=time.perf_counter() - t0,
                          goal_tolerance=float(goal_tolerance), discount=float(discount))

    def greedy_rows(self, solution: GoalValues) -> NDArray[np.int64]:
        """(S,) the row of each state's best command under ``solution`` (−1 where none has
        value): the policy whose value the solve's V is."""
        hit_start, hit_row, hit_mask = self._goal_hits(solution.goal, solution.goal_tolerance)
        n = self.n_states
        choice = np.full(n, -1, dtype=np.int64)
        _improve(self.row_start, self.landing_state, hit_start, hit_row, hit_mask,
                 solution.discount, solution.value.copy(), np.arange(n), choice,
                 np.full(n, -1, dtype=np.int64), True, np.zeros(n, dtype=np.bool_),
                 np.zeros(n), 0.0, np.empty(n, dtype=np.int64), self._backward.indptr,
                 self._backward.indices)
        return choice

    def policy_values(self, goal: ArrayLike, rows: ArrayLike, *,
                      goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
                      discount: float = DEFAULT_DISCOUNT) -> NDArray[np.float64]:
        """(S,) the exact value, on this MDP's samples, of the fixed policy playing ``rows``
        (one row index per state, −1: none) for ``goal`` (m) — e.g. :meth:`greedy_rows` of a
        solution found on another build with other samples: a solve's V scores its own policy
        on the samples it was chosen on, and so is optimistic; this scores it on fresh ones
        (``experiments.sample_optimism``). The builds must share their rows (same library,
        nodes and reach)."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if rows.size != self.n_states:
            raise ValueError(f"rows must give one row per state ({self.n_states}), got "
                             f"{rows.size}")
        mine = rows >= 0
        if np.any(rows >= self.n_rows) or np.any(
                self.row_state[rows[mine]] != np.flatnonzero(mine)):
            raise ValueError("rows are not rows of their own states in this MDP (built on "
                             "other maps, nodes or reach?)")
        g = np.asarray(goal, dtype=float).reshape(2)
        hit_start, hit_row, hit_mask = self._goal_hits(g, goal_tolerance)
        choice_hit = _hit_index(rows, hit_start, hit_row)
        value = np.zeros(self.n_states)
        _evaluate_policy(self.landing_state, hit_mask, float(discount), 1e-12, 1_000_000,
                         value, np.arange(self.n_states), rows, choice_hit)
        return value

    def _goal_hits(self, goal: NDArray[np.float64], goal_tolerance: float
                   ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """:func:`_goal_hits` for ``goal`` (m) and η (m)."""
        pos = self.grid.positions
        node_dist = np.hypot(pos[:, 0] - goal[0], pos[:, 1] - goal[1])
        return _goal_hits(self.row_start, self.state_node, node_dist, self.row_travel,
                          self.landing, self.landing_state, float(goal[0]), float(goal[1]),
                          self.max_travel, float(goal_tolerance))

    def q_values(self, solution: GoalValues, rows: slice) -> NDArray[np.float64]:
        """Q of ``rows`` (a state's: :meth:`rows`) under ``solution``: the one-step backup of
        its V, with the goal tolerance and discount it was solved for."""
        g = solution.goal
        return _rows_q(self.landing, self.landing_state, rows.start, rows.stop, float(g[0]),
                       float(g[1]), solution.goal_tolerance, solution.discount, solution.value)

    def start_state(self, start: ArrayLike) -> int:
        """The state the env resets to at ``start`` (m): its node and the reset rule's pair
        (the loosest caging pair there); −1 where no pair cages."""
        xy = np.asarray(start, dtype=float).reshape(1, 2)
        held_by = int(start_actions(self.library, xy)[0])
        return -1 if held_by < 0 else int(self.state_index[self.node_of(xy), held_by])

    def reachable_nodes(self, start: ArrayLike) -> NDArray[np.bool_]:
        """Nodes (n,) that some sequence of commands can carry the object to with probability
        > 0 from the state the env resets to at ``start``: breadth-first over every sample's
        landing (held), in (node, pair) states — the honest reachability of the world."""
        from scipy.sparse import csgraph

        seen = np.zeros(self.grid.n, dtype=bool)
        state = self.start_state(start)
        if state < 0:
            return seen
        order = csgraph.breadth_first_order(self._transitions, state, directed=True,
                                            return_predecessors=False)
        seen[self.state_node[order]] = True
        return seen

    def components(self, band: tuple[float, float] | None = None) -> dict[str, object]:
        """The strongly connected components of the world's state graph (s → t when a sample
        from s lands held in t): the graph of what the world itself can do, the servos' pair in
        every state. Summary (JSON-ready): the number of states, the largest SCCs' sizes, the
        nodes the largest one visits (as a share of all nodes with a state) and, with ``band``
        (y_min, y_max) m, the share of the band's nodes it visits."""
        from scipy.sparse import csgraph

        n, labels = csgraph.connected_components(self._transitions, directed=True,
                                                 connection="strong")
        sizes = np.bincount(labels, minlength=n)
        big = int(np.argmax(sizes)) if n else -1
        nodes = np.unique(self.state_node)
        in_big = np.unique(self.state_node[labels == big]) if n else nodes[:0]
        out: dict[str, object] = {
            "states": self.n_states, "components": int(n),
            "largest_scc_states": int(sizes[big]) if n else 0,
            "top_sccs_states": np.sort(sizes)[::-1][:5].tolist(),
            "nodes": int(nodes.size), "largest_scc_nodes": int(in_big.size),
            "largest_scc_node_share": float(in_big.size / nodes.size) if nodes.size else 0.0,
        }
        if band is not None:
            y = self.grid.positions[nodes, 1]
            in_band = nodes[(y >= band[0]) & (y <= band[1])]
            out["band_m"] = [float(band[0]), float(band[1])]
            out["band_nodes"] = int(in_band.size)
            out["band_node_share_in_largest_scc"] = (
                float(np.isin(in_band, in_big).mean()) if in_band.size else None)
        return out

    @cached_property
    def _transitions(self) -> Any:
        """(S, S) CSR: s → t when a sample from s lands (held) in state t (each t once, in
        ascending order)."""
        from scipy import sparse

        indptr, indices = _successors(self.row_start, self.landing_state, self.n_states)
        return sparse.csr_matrix((np.ones(indices.size, dtype=np.int8), indices, indptr),
                                 shape=(self.n_states, self.n_states))

    @cached_property
    def _backward(self) -> Any:
        """(S, S) CSR of the reversed transitions: t → s when a sample from s lands in t."""
        from scipy import sparse

        fwd = self._transitions
        indptr, indices = _transpose(fwd.indptr, fwd.indices, self.n_states)
        return sparse.csr_matrix((fwd.data, indices, indptr),  # the same nnz of ones
                                 shape=(self.n_states, self.n_states))


@njit(cache=True)
def _rows_of_states(state_node, state_pair, near, caged):
    """(row_start (S + 1,), row_state (P,) int32, row_action (P,) int64): every state's rows —
    the commands within reach of its pair (``near`` (M, M)) that cage at its node (``caged``
    (n, M)) — in ascending order, states in order."""
    n_states, n_maps = state_node.size, near.shape[0]
    row_start = np.zeros(n_states + 1, dtype=np.int64)
    for s in range(n_states):
        c = 0
        for a in range(n_maps):
            if near[state_pair[s], a] and caged[state_node[s], a]:
                c += 1
        row_start[s + 1] = row_start[s] + c
    row_state = np.empty(row_start[-1], dtype=np.int32)
    row_action = np.empty(row_start[-1], dtype=np.int64)
    for s in range(n_states):
        r = row_start[s]
        for a in range(n_maps):
            if near[state_pair[s], a] and caged[state_node[s], a]:
                row_state[r] = s
                row_action[r] = a
                r += 1
    return row_start, row_state, row_action


@njit(cache=True)
def _first_of_pairs(row_mirror):
    """Rows r with ``row_mirror[r] >= r``: one of each mirror pair (and the rows that are
    their own mirror), ascending."""
    keep = np.empty(row_mirror.size, dtype=np.int64)
    m = 0
    for r in range(row_mirror.size):
        if row_mirror[r] >= r:
            keep[m] = r
            m += 1
    return keep[:m].copy()


@njit(cache=True)
def _settle_landings(out, held, positions, nodes, acts, x0, y0, step, lookup, state_index, rows,
                     row_mirror, state_mirror, landing, landing_state, row_travel):
    """Store one chunk of the build's flow outcomes (of rows ``rows``): ``out`` (N, K, 2) m and
    ``held`` (N, K) of the rows starting at node ``nodes`` (N,) under command ``acts`` (N,)
    become ``landing`` (float32), ``landing_state`` (the state of the landing's node — the
    :meth:`agents.graph.NodeGrid.nearest` rule, half-way rounding to even — and the command;
    −1 where dropped or off the node set) and ``row_travel`` (the farthest landing, m). With
    ``row_mirror`` (P,) (empty: none), each row's mirror image row gets the mirrored outcome:
    x negated, the landing's state mapped by ``state_mirror``."""
    nx, ny = lookup.shape
    mirrored = row_mirror.size > 0
    for r in range(out.shape[0]):
        row = rows[r]
        twin = row_mirror[row] if mirrored else row
        far = 0.0
        px = positions[nodes[r], 0]
        py = positions[nodes[r], 1]
        for k in range(out.shape[1]):
            x = out[r, k, 0]
            y = out[r, k, 1]
            landing[row, k, 0] = x
            landing[row, k, 1] = y
            far = max(far, np.sqrt((x - px) ** 2 + (y - py) ** 2))
            t = -1
            i = int(np.rint((x - x0) / step))
            j = int(np.rint((y - y0) / step))
            if held[r, k] and 0 <= i < nx and 0 <= j < ny and lookup[i, j] >= 0:
                t = state_index[lookup[i, j], acts[r]]
            landing_state[row, k] = t
            if twin != row:
                landing[twin, k, 0] = -landing[row, k, 0]
                landing[twin, k, 1] = landing[row, k, 1]
                landing_state[twin, k] = state_mirror[t] if t >= 0 else -1
        row_travel[row] = far
        row_travel[twin] = far


def _mirror_rows(library: EnergyMapLibrary, grid: NodeGrid, state_index: NDArray[np.int64],
                 state_node: NDArray[np.int64], state_pair: NDArray[np.int64],
                 row_start: NDArray[np.int64], row_action: NDArray[np.int64]
                 ) -> tuple[NDArray[np.int64] | None, NDArray[np.int64] | None]:
    """(row_mirror (P,), state_mirror (S,)): the row and state of each one's mirror image —
    node x → −x, pairs (a, b) → (b, a) — or (None, None) where the library is not mirror
    symmetric (:attr:`EnergyMapLibrary.mirror_maps`) or its states and rows are not."""
    mirror_pair = library.mirror_maps
    if mirror_pair is None:
        return None, None
    i, j = grid.ij[:, 0], grid.ij[:, 1]
    mirror_node = grid.lookup[grid.gx.size - 1 - i, j]  # the node axes are symmetric about 0
    if np.any(mirror_node < 0):
        return None, None
    state_mirror = state_index[mirror_node[state_node], mirror_pair[state_pair]]
    if np.any(state_mirror < 0):  # a node snapped to the maps' grid asymmetrically
        return None, None
    row_mirror = _mirror_row_index(row_start, row_action, state_mirror, mirror_pair)
    return (None, None) if row_mirror is None else (row_mirror, state_mirror)


@njit(cache=True)
def _mirror_row_index(row_start, row_action, state_mirror, mirror_pair):
    """The row of each row's mirror image (mirror state, mirror command), or None where one
    is missing."""
    where = np.full(mirror_pair.size, -1, dtype=np.int64)  # command → row of the mirror state
    out = np.empty(row_action.size, dtype=np.int64)
    for s in range(row_start.size - 1):
        m = state_mirror[s]
        for r in range(row_start[m], row_start[m + 1]):
            where[row_action[r]] = r
        for r in range(row_start[s], row_start[s + 1]):
            t = where[mirror_pair[row_action[r]]]
            if t < 0:
                return None
            out[r] = t
        for r in range(row_start[m], row_start[m + 1]):
            where[row_action[r]] = -1
    return out


@njit(cache=True)
def _successors(row_start, landing_state, n_states):
    """CSR (indptr, indices) of s → every state a sample of s's rows lands in, each once and
    in ascending order."""
    seen = np.full(n_states, -1, dtype=np.int64)  # the last state that listed t
    indptr = np.zeros(n_states + 1, dtype=np.int64)
    indices = np.empty(landing_state.size, dtype=np.int32)
    m = 0
    for s in range(n_states):
        first = m
        for r in range(row_start[s], row_start[s + 1]):
            for k in range(landing_state.shape[1]):
                t = landing_state[r, k]
                if t >= 0 and seen[t] != s:
                    seen[t] = s
                    indices[m] = t
                    m += 1
        indices[first:m].sort()
        indptr[s + 1] = m
    return indptr, indices[:m].copy()


@njit(cache=True)
def _transpose(indptr, indices, n):
    """The CSR (indptr, indices) of the reversed graph, each row's entries ascending."""
    count = np.zeros(n + 1, dtype=np.int64)
    for e in range(indices.size):
        count[indices[e] + 1] += 1
    out_ptr = np.cumsum(count)
    fill = out_ptr[:-1].copy()
    out = np.empty(indices.size, dtype=np.int32)
    for s in range(n):  # ascending sources: every reversed row comes out sorted
        for e in range(indptr[s], indptr[s + 1]):
            t = indices[e]
            out[fill[t]] = s
            fill[t] += 1
    return out_ptr, out


@njit(cache=True)
def _servo_policy_iteration(row_start, landing_state, hit_start, hit_row, hit_mask, discount,
                            tolerance, max_iterations, value, order, back_indptr, back_indices):
    """V in place (from 0) over the states in ``order``: a greedy Gauss–Seidel sweep
    (:func:`_improve`), then the exact value of the policy it picked (:func:`_evaluate_policy`),
    until a sweep moves no value by more than ``tolerance``. Values only rise, toward V*, and
    the stopping rule is value iteration's, so the result is at least as close to the fixed
    point. Returns the sweeps run.

    While more than a quarter of the states move, every sweep visits every state. Once fewer
    do, a sweep visits only the states something they land in has moved since (a state flags
    its predecessors, the CSR ``back_indptr`` / ``back_indices``, once it has moved by more than
    ``tolerance``/10 in all), and the evaluation starts from the states that sweep visited: on
    an easy goal most values are final after the first sweep and its evaluation."""
    n = value.size
    choice = np.full(n, -1, dtype=np.int64)
    choice_hit = np.full(n, -1, dtype=np.int64)
    dirty = np.zeros(n, dtype=np.bool_)
    moved = np.zeros(n)  # |ΔV| since the state last flagged its predecessors
    visited = np.empty(order.size, dtype=np.int64)
    before = np.empty(n)
    flag_at = 0.1 * tolerance
    full = True
    for it in range(max_iterations):
        delta, m = _improve(row_start, landing_state, hit_start, hit_row, hit_mask, discount,
                            value, order, choice, choice_hit, full, dirty, moved, flag_at,
                            visited, back_indptr, back_indices)
        if delta <= tolerance:
            return it + 1
        for s in order:
            before[s] = value[s]
        _evaluate_policy(landing_state, hit_mask, discount, 0.01 * tolerance, max_iterations,
                         value, visited[:m], choice, choice_hit)
        moving = 0
        for s in order:
            moved[s] += abs(value[s] - before[s])
            if moved[s] > flag_at:
                moving += 1
        full = moving > order.size // 4
        if not full:
            for s in order:
                _flag_if_moved(s, moved, dirty, flag_at, back_indptr, back_indices)
    return max_iterations


@njit(cache=True, inline="always")
def _flag_if_moved(s, moved, dirty, flag_at, back_indptr, back_indices):
    """Flag s's predecessors for the next sweep once s has moved by more than ``flag_at``."""
    if moved[s] > flag_at:
        moved[s] = 0.0
        for e in range(back_indptr[s], back_indptr[s + 1]):
            dirty[back_indices[e]] = True


@njit(cache=True)
def _goal_hits(row_start, state_node, node_dist, row_travel, landing, landing_state, gx, gy,
               max_travel, eta):
    """The rows whose samples can end an episode at goal (``gx``, ``gy``) m within ``eta``:
    (hit_start (S + 1,), hit_row (H,), hit_mask (H, K)) — state s's such rows are
    ``hit_row[hit_start[s]:hit_start[s+1]]`` (ascending), ``hit_mask`` the samples that land
    within ``eta`` and held. ``node_dist`` (n,): each node's distance to the goal, m. Only a
    row whose node lies within its farthest landing (``row_travel``) + η of the goal can hit
    (triangle inequality; + 1 µm for the float32 travel), so only those are measured."""
    n_states = row_start.size - 1
    k_samples = landing_state.shape[1]
    hit_start = np.zeros(n_states + 1, dtype=np.int64)
    rows = np.empty(64, dtype=np.int64)
    masks = np.zeros((64, k_samples), dtype=np.bool_)
    m = 0
    for s in range(n_states):
        d_node = node_dist[state_node[s]]
        if d_node <= max_travel + eta:
            for r in range(row_start[s], row_start[s + 1]):
                if d_node > row_travel[r] + eta + 1e-6:
                    continue
                if m == rows.size:  # grow the buffers
                    rows = np.concatenate((rows, np.empty(m, dtype=np.int64)))
                    masks = np.concatenate((masks, np.zeros((m, k_samples), np.bool_)))
                any_hit = False
                for k in range(k_samples):
                    hit = _sample_hits(landing, landing_state, r, k, gx, gy, eta)
                    masks[m, k] = hit
                    any_hit = any_hit or hit
                if any_hit:
                    rows[m] = r
                    m += 1
        hit_start[s + 1] = m
    return hit_start, rows[:m].copy(), masks[:m].copy()


@njit(cache=True, inline="always")
def _sample_hits(landing, landing_state, r, k, gx, gy, eta):
    """Whether row ``r``'s sample ``k`` ends the episode at goal (``gx``, ``gy``): held and
    within ``eta`` (m)."""
    dx = np.float64(landing[r, k, 0]) - gx
    dy = np.float64(landing[r, k, 1]) - gy
    return landing_state[r, k] >= 0 and np.hypot(dx, dy) <= eta


@njit(cache=True)
def _rows_q(landing, landing_state, lo, hi, gx, gy, eta, discount, value):
    """Q of rows ``lo:hi`` for goal (``gx``, ``gy``), tolerance ``eta`` (m): the one-step backup
    of ``value``, each sample's hit found as the solve finds it."""
    out = np.empty(hi - lo)
    mask = np.zeros((1, landing_state.shape[1]), dtype=np.bool_)
    for r in range(lo, hi):
        for k in range(landing_state.shape[1]):
            mask[0, k] = _sample_hits(landing, landing_state, r, k, gx, gy, eta)
        out[r - lo] = _row_backup(landing_state, mask, r, 0, discount, value)
    return out


@njit(cache=True, inline="always")
def _row_terms(landing_state, hit_mask, r, h, value, own):
    """Row ``r``'s samples summed: (hits, Σ V[next] over the others that go on to a state other
    than ``own``, how many go on to ``own``); ``h`` the row's index into ``hit_mask`` (−1: no
    sample hits), ``own`` −1 to sum every sample's V."""
    won = 0.0
    acc = 0.0
    stay = 0.0
    for k in range(landing_state.shape[1]):
        t = landing_state[r, k]
        if h >= 0 and hit_mask[h, k]:
            won += 1.0
        elif t == own:
            stay += 1.0
        elif t >= 0:
            acc += value[t]
    return won, acc, stay


@njit(cache=True, inline="always")
def _row_backup(landing_state, hit_mask, r, h, discount, value):
    """Q of row ``r``: (hits + γ·Σ_k V[next_k] over the samples that go on)/K."""
    won, acc, _ = _row_terms(landing_state, hit_mask, r, h, value, -1)
    return (won + discount * acc) / landing_state.shape[1]


@njit(cache=True)
def _improve(row_start, landing_state, hit_start, hit_row, hit_mask, discount, value, order,
             choice, choice_hit, full, dirty, moved, flag_at, visited, back_indptr,
             back_indices):
    """One Gauss–Seidel sweep of the Bellman backup over the states in ``order`` (all of them
    if ``full``, else those flagged ``dirty``, whose flags it clears), in place: V(s) = max(0,
    max over its rows of Q), Q(row) = (hits + γ·Σ_k V[next_k] over the samples that go on)/K.
    Records each state's best row (``choice``, −1 where none has value) and its index into
    ``hit_row`` (``choice_hit``, −1: it cannot hit), adds |ΔV| to ``moved`` (flagging the
    predecessors of a state that moved; a ``full`` sweep restarts the count instead) and lists
    the states it visited in ``visited``. Returns (max |ΔV|, states visited)."""
    delta = 0.0
    m = 0
    for s in order:
        if not full:
            if not dirty[s]:
                continue
            dirty[s] = False
        visited[m] = s
        m += 1
        best = 0.0
        arg = -1
        arg_hit = -1
        j = hit_start[s]
        j_end = hit_start[s + 1]
        for r in range(row_start[s], row_start[s + 1]):
            h = -1
            if j < j_end and hit_row[j] == r:
                h = j
                j += 1
            qr = _row_backup(landing_state, hit_mask, r, h, discount, value)
            if qr > best:
                best = qr
                arg = r
                arg_hit = h
        change = abs(best - value[s])
        if change > delta:
            delta = change
        value[s] = best
        choice[s] = arg
        choice_hit[s] = arg_hit
        if full:  # every state sees this sweep's values: count only what moves from here on
            moved[s] = change
        else:
            moved[s] += change
            _flag_if_moved(s, moved, dirty, flag_at, back_indptr, back_indices)
    return delta, m


@njit(cache=True)
def _evaluate_policy(landing_state, hit_mask, discount, tolerance, max_sweeps, value, roots,
                     choice, choice_hit):
    """V of the policy ``choice`` (a row per state, −1: V = 0) at ``roots`` and every state
    they lead to, in place, exact up to ``tolerance``: its graph (s → the states its row's
    samples go on to) is nearly acyclic, so its strongly connected components are solved one
    at a time in topological order, sinks first (Tarjan's algorithm emits them so) — a state
    alone in closed form (its own loops included), a cycle of states by Gauss–Seidel sweeps
    over it alone (until no value moves by more than ``tolerance``, at most ``max_sweeps``),
    its successors already final. Starting from values no higher than the policy's own (those
    of a greedy sweep), each sweep only raises them, so the result lies between the start and
    V*."""
    n = value.size
    k_samples = landing_state.shape[1]
    index = np.full(n, -1, dtype=np.int64)
    low = np.zeros(n, dtype=np.int64)
    on_stack = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)  # Tarjan's stack of visited, unassigned states
    call = np.empty(n, dtype=np.int64)  # the depth-first path
    edge = np.empty(n, dtype=np.int64)  # the next sample to follow at each depth
    top = 0
    counter = 0
    for root in roots:
        if index[root] >= 0:
            continue
        depth = 0
        call[0] = root
        edge[0] = 0
        index[root] = low[root] = counter
        counter += 1
        stack[top] = root
        top += 1
        on_stack[root] = True
        while depth >= 0:
            v = call[depth]
            r = choice[v]
            k = edge[depth]
            if r >= 0 and k < k_samples:
                edge[depth] = k + 1
                t = landing_state[r, k]
                h = choice_hit[v]
                if t < 0 or (h >= 0 and hit_mask[h, k]):
                    continue
                if index[t] < 0:
                    depth += 1
                    call[depth] = t
                    edge[depth] = 0
                    index[t] = low[t] = counter
                    counter += 1
                    stack[top] = t
                    top += 1
                    on_stack[t] = True
                elif on_stack[t] and index[t] < low[v]:
                    low[v] = index[t]
                continue
            if low[v] == index[v]:  # v roots a component: stack[first:top]
                first = top - 1
                while stack[first] != v:
                    first -= 1
                for i in range(first, top):
                    on_stack[stack[i]] = False
                _solve_component(stack[first:top], landing_state, hit_mask, discount,
                                 tolerance, max_sweeps, value, choice, choice_hit)
                top = first
            depth -= 1
            if depth >= 0 and low[v] < low[call[depth]]:
                low[call[depth]] = low[v]


@njit(cache=True)
def _solve_component(members, landing_state, hit_mask, discount, tolerance, max_sweeps, value,
                     choice, choice_hit):
    """V of the policy on one strongly connected component whose successors are final."""
    k_samples = landing_state.shape[1]
    if members.size == 1:
        s = members[0]
        r = choice[s]
        if r < 0:
            value[s] = 0.0
            return
        won, acc, stay = _row_terms(landing_state, hit_mask, r, choice_hit[s], value, s)
        rest = k_samples - discount * stay
        if rest > 0.0:  # V = (won + γ·acc + γ·stay·V)/K
            value[s] = (won + discount * acc) / rest
        return  # γ = 1 and every sample loops: any value is a fixed point, keep it
    for _ in range(max_sweeps):
        delta = 0.0
        for s in members:
            v = _row_backup(landing_state, hit_mask, choice[s], choice_hit[s], discount, value)
            if abs(v - value[s]) > delta:
                delta = abs(v - value[s])
            value[s] = v
        if delta <= tolerance:
            return


@njit(cache=True)
def _hit_index(choice, hit_start, hit_row):
    """Each state's index into ``hit_row`` of its row ``choice`` (−1: none, or it cannot hit)."""
    out = np.full(choice.size, -1, dtype=np.int64)
    for s in range(choice.size):
        r = choice[s]
        if r < 0:
            continue
        for j in range(hit_start[s], hit_start[s + 1]):
            if hit_row[j] == r:
                out[s] = j
                break
    return out


@njit(cache=True)
def _backward_bfs(indptr, indices, sources, n):
    """States reached breadth-first from ``sources`` over the CSR graph (``indptr``,
    ``indices``), in the order reached (the sources first)."""
    seen = np.zeros(n, dtype=np.bool_)
    order = np.empty(n, dtype=np.int64)
    m = 0
    for s in sources:
        if not seen[s]:
            seen[s] = True
            order[m] = s
            m += 1
    head = 0
    while head < m:
        s = order[head]
        head += 1
        for e in range(indptr[s], indptr[s + 1]):
            t = indices[e]
            if not seen[t]:
                seen[t] = True
                order[m] = t
                m += 1
    return order[:m]


class ServoMDPPolicy(ClosedLoopPolicy):
    """Closed-loop policy on a :class:`ServoMDP`: at each step, from the observed position and
    the servos' pair, the ``lookahead`` best commands by Q are re-simulated ``rollouts`` times
    from where the object really is and the best expected landing value wins. Where no command
    has value it first re-grips (steps the servos toward a pair that has value at this node),
    then recovers greedily (holding the grip where no map pulls toward the goal), and gives up
    after ``patience`` such decisions in a row (``decide``). The actuation comes from the
    observation (``observe_actuation=True``) or is followed from the env's reset rule: every
    command is within one period's reach, so after it the servos sit exactly at its pair."""

    mdp: ServoMDP

    def __init__(self, mdp: ServoMDP, *, cache: int = 4, **kwargs: Any) -> None:
        # A goal's solution holds V for every state (4 MB with 1 mm nodes), and an episode has
        # one goal: a few cached solutions are all that is ever reused.
        super().__init__(mdp, cache=cache, **kwargs)
        self._near = reach_mask(mdp.library.actuations, mdp.reach)

    @classmethod
    def from_library(cls, library: EnergyMapLibrary, *, node_step: float | None = None,
                     samples: int = DEFAULT_SERVO_SAMPLES, params: FlowParams = FlowParams(),
                     noise_margin: float = DEFAULT_NOISE_MARGIN, seed: int = 0,
                     rollout_seed: int | None = None, **kwargs: Any) -> ServoMDPPolicy:
        """The MDP (``node_step`` m, default :func:`servo_node_step`; ``samples`` per row drawn
        from ``seed``; the env's dynamics ``params`` with ``noise_margin`` × their noise:
        :func:`planning_params`;
        built, or the last one built for the same inputs: :meth:`ServoMDP.cached`) and the
        policy on it, its rollouts seeded ``rollout_seed`` (default ``seed``)."""
        return cls(ServoMDP.cached(library, node_step=node_step, samples=samples,
                                   params=planning_params(params, noise_margin), seed=seed),
                   seed=seed if rollout_seed is None else rollout_seed, **kwargs)

    def action(self, position: ArrayLike, goal: ArrayLike, actuation: ArrayLike, *,
               first: bool = False) -> int | None:
        """The command for the object at ``position`` toward ``goal`` (m) with the servos at
        ``actuation``, or ``None`` where no reachable command has value here. ``first``: the
        actuation is the reset rule's guess from a noisy observation, so each rollout starts
        from its own draw of the true position and the pair the reset rule gives there."""
        mdp = self.mdp
        p = np.asarray(position, dtype=float).reshape(2)
        g = np.asarray(goal, dtype=float).reshape(2)
        a = np.asarray(actuation, dtype=float).reshape(2)
        sol = self.values(g)
        state = self._state(p, self._pair_of(a))
        if state < 0:
            return None
        rows = mdp.rows(state)
        q = mdp.q_values(sol, rows)
        if q.size == 0 or q.max() <= 0.0:
            return None
        actions = mdp.row_action[rows][np.argsort(-q, kind="stable")[: self.lookahead]]
        n, k = actions.size, self.rollouts
        if first:
            # One integration per (command, draw): K different starts.
            where = p + mdp.params.observation_noise * self._rng.standard_normal((k, 2))
            held_by = start_actions(self.library, where)
            pairs = np.where(held_by[:, None] >= 0, self.library.actuations[held_by], a)
            out, held = self._plan.samples(
                np.ascontiguousarray(np.tile(where, (n, 1))), np.repeat(actions, k),
                self._rng.standard_normal((n * k, 1, 2)), np.ascontiguousarray(np.tile(pairs,
                                                                                      (n, 1))))
        else:
            # One integration per command, K noisy outcomes (the noise comes after the flow).
            out, held = self._plan.samples(
                np.repeat(p[None], n, axis=0), actions, self._rng.standard_normal((n, k, 2)),
                np.ascontiguousarray(np.repeat(a[None], n, axis=0)))
        out, held = out.reshape(-1, 2), held.ravel()
        landed, _ = mdp.grid.nearest(out)
        nxt = mdp.state_index[np.maximum(landed, 0), np.repeat(actions, k)]
        later = np.where((landed >= 0) & (nxt >= 0), sol.value[np.maximum(nxt, 0)], 0.0)
        reached = np.hypot(out[:, 0] - g[0], out[:, 1] - g[1]) <= self.goal_tolerance
        score = np.where(held, np.where(reached, 1.0, self.discount * later), 0.0)
        return int(actions[int(np.argmax(score.reshape(n, k).mean(axis=1)))])

    def regrip(self, position: ArrayLike, goal: ArrayLike, actuation: ArrayLike) -> int | None:
        """A command that steps the servos toward the nearest pair with value at the object's
        node (the position may be fine and the grip wrong), or ``None`` where none has."""
        mdp = self.mdp
        sol = self.values(goal)
        node = mdp.node_of(np.asarray(position, dtype=float))
        pairs = np.flatnonzero(mdp.state_index[node] >= 0)
        good = pairs[sol.value[mdp.state_index[node, pairs]] > 0.0]
        if good.size == 0:
            return None
        a = np.asarray(actuation, dtype=float).reshape(2)
        target = self.library.actuations[good[np.argmin(
            np.abs(self.library.actuations[good] - a).sum(axis=1))]]
        # The command within reach nearest the target that still cages here.
        ok = np.flatnonzero(self._near[self._pair_of(a)] & (mdp.state_index[node] >= 0))
        if ok.size == 0:
            return None
        return int(ok[np.argmin(np.abs(self.library.actuations[ok] - target).sum(axis=1))])

    def _state(self, p: NDArray[np.float64], pair: int) -> int:
        """The state of the object at ``p`` (m) held by ``pair``: at its node, else — where the
        snap to the node lands just outside the pair's caging region, which the object itself
        is not — at the nearest neighbouring node where the pair cages; −1 if none does."""
        mdp = self.mdp
        node = mdp.node_of(p)
        state = int(mdp.state_index[node, pair])
        if state >= 0:
            return state
        around = mdp.grid.neighbours[node]
        around = around[around >= 0]
        ok = around[mdp.state_index[around, pair] >= 0]
        if ok.size == 0:
            return -1
        d = np.hypot(*(mdp.grid.positions[ok] - p).T)
        return int(mdp.state_index[ok[np.argmin(d)], pair])

    def _pair_of(self, actuation: NDArray[np.float64]) -> int:
        return int(np.argmin(np.abs(self.library.actuations - actuation).sum(axis=1)))

    def _choose(self, p: NDArray, g: NDArray, actuation: NDArray | None, first: bool
                ) -> int | None:
        if actuation is None:
            return None
        a = self.action(p, g, actuation, first=first)
        return self.regrip(p, g, actuation) if a is None else a

    def _recover(self, p: NDArray, g: NDArray, actuation: NDArray | None) -> int:
        a = int(aligned_actions(self.library, p[None], (g - p)[None])[0])
        if a < 0:  # no map pulls toward the goal: hold the grip rather than open the hand
            a = self._pair_of(actuation) if actuation is not None else 0
        return a
