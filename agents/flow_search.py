"""Best-first search over command sequences in the env's own noise-free dynamics.

The sampled MDPs (:mod:`agents.mdp`, :mod:`agents.servo_mdp`) chain one-period outcomes through
a node grid: a landing is snapped to its node and the next step starts from the node, not from
the landing. Where the flow is sensitive to where the object starts (near a ridge of the maps,
or a goal it passes at speed), a chain of snapped steps can promise a goal that no sequence of
commands reaches from where the object really is.

:class:`FlowSearch` asks the world itself. From the object's true position and the servos'
actuation it runs one noise-free control period (:class:`t42_env.dynamics.FlowPlan`, the env's
``params`` with the process noise off) for every command within one period's reach of the
servos (the commands after which the servos sit exactly at a grid pair; the others end
between pairs), best first (closest to the goal), and stops at the first landing within η of
the goal. Every state it keeps is a real trajectory's end — positions are never snapped; two
landings in the same ``cell`` (1 mm) under the same pair count as one state, which bounds the
search (≤ 10⁵ states over the whole 18 mm workspace) and is the only approximation. A hit is
therefore an executable plan of the noise-free world (``actions``), and "not found" means that
no command sequence of that world reaches the goal, up to the cell merge.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.servo_mdp import reach_mask
from t42_env.dynamics import FlowParams, FlowPlan, start_actions
from t42_env.maps import EnergyMapLibrary
from t42_env.task import DEFAULT_GOAL_TOLERANCE

DEFAULT_CELL = 0.001
"""m. Landings closer than this (same cell, same pair) merge into one state: the map grid's
spacing, half the graph's node step. Finer cells decided the same goals alike at ≈ 4× the cost
(``docs/design/planners.md``, "World-reachable goals")."""
DEFAULT_MAX_DEPTH = 100
"""Control periods searched: the env's episode length."""
DEFAULT_BATCH = 256
"""States expanded per round (one kernel call of ≈ 7 000 periods on the T42's 28 commands per
pair): large enough for the kernel's threads, small enough to stay best first."""
DEFAULT_MAX_STATES = 2_000_000
"""States kept before the search gives up undecided (memory: ≈ 0.1 kB each, most of it the
set of visited keys)."""


@dataclass(frozen=True)
class SearchResult:
    """What :meth:`FlowSearch.search` found: ``actions`` the commands of the first plan that
    reaches the goal (empty where none), ``reached`` whether one does, ``exhausted`` whether the
    search ran out of new states (a definite "unreachable") rather than out of depth or
    states, and its size: ``states`` kept, ``simulations`` control periods run, ``seconds``."""

    reached: bool
    actions: tuple[int, ...]
    exhausted: bool
    states: int
    simulations: int
    seconds: float

    @property
    def depth(self) -> int:
        """Commands of the plan, −1 where none reaches the goal."""
        return len(self.actions) if self.reached else -1


class FlowSearch:
    """Best-first search of ``library``'s noise-free flow (the env's dynamics ``params``,
    process noise off) from a true state toward a goal (see the module). ``cell`` m merges
    landings; ``max_depth`` periods and ``max_states`` states bound it."""

    def __init__(
        self,
        library: EnergyMapLibrary,
        params: FlowParams = FlowParams(),
        *,
        goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
        cell: float = DEFAULT_CELL,
        max_depth: int = DEFAULT_MAX_DEPTH,
        max_states: int = DEFAULT_MAX_STATES,
        batch: int = DEFAULT_BATCH,
    ) -> None:
        if not (np.isfinite(cell) and cell > 0):
            raise ValueError(f"cell must be a positive length (m), got {cell!r}")
        if not (np.isfinite(goal_tolerance) and goal_tolerance > 0):
            raise ValueError(f"goal_tolerance must be a positive length (m), got "
                             f"{goal_tolerance!r}")
        for name, v in (("max_depth", max_depth), ("max_states", max_states),
                        ("batch", batch)):
            if not (isinstance(v, int | np.integer) and v >= 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        self.library = library
        self.params = params
        self.goal_tolerance = float(goal_tolerance)
        self.cell = float(cell)
        self.max_depth = int(max_depth)
        self.max_states = int(max_states)
        self.batch = int(batch)
        self._plan = FlowPlan.build(library, params, 0.0)
        reach = float(library.hand.actuation_rate * params.control_period)
        near = reach_mask(library.actuations, reach)
        self._commands = [np.flatnonzero(row).astype(np.int64) for row in near]
        # Cell indices over the library's grid (landings never leave it: the flow clips).
        lo = np.array([library.xs[0], library.ys[0]])
        hi = np.array([library.xs[-1], library.ys[-1]])
        self._origin = lo
        self._shape = (np.floor((hi - lo) / self.cell).astype(np.int64) + 1)

    def start_pair(self, start: ArrayLike) -> int:
        """The pair the env's reset rule holds an object at ``start`` (m) with, −1 if none."""
        return int(start_actions(self.library, np.asarray(start, float).reshape(1, 2))[0])

    def search(self, start: ArrayLike, goal: ArrayLike, pair: int | None = None) -> SearchResult:
        """Search from the object at ``start`` (m), the servos at grid pair ``pair`` (default:
        the env's reset rule at ``start``), toward ``goal`` (m).

        Best first, in batches: each round expands the ``batch`` kept states closest to the
        goal (one kernel call for all their commands), so a goal that is reachable is usually
        found long before the workspace is covered; one that is not costs the whole reachable
        set (0.4–3·10⁶ periods at 18 mm, 1–8 s)."""
        t0 = time.perf_counter()
        s = np.asarray(start, dtype=float).reshape(2)
        g = np.asarray(goal, dtype=float).reshape(2)
        p0 = self.start_pair(s) if pair is None else int(pair)
        if not 0 <= p0 < self.library.n_maps:
            return SearchResult(False, (), True, 0, 0, time.perf_counter() - t0)
        seen: set[int] = set()  # (cell, pair) keys of the kept states
        # Per kept state (global id): its parent and the command that led there (the plan).
        parents: list[NDArray[np.int64]] = [np.array([-1])]
        commands: list[NDArray[np.int64]] = [np.array([-1])]
        # The open states, not yet expanded.
        pos, pair_of = s[None].copy(), np.array([p0], dtype=np.int64)
        depth, ids = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
        kept, sims, capped = 1, 0, False
        while ids.size:
            dist = np.hypot(pos[:, 0] - g[0], pos[:, 1] - g[1])
            take = (np.argpartition(dist, self.batch)[: self.batch] if ids.size > self.batch
                    else np.arange(ids.size))
            rest = np.ones(ids.size, dtype=bool)
            rest[take] = False
            b_pos, b_pair, b_depth, b_ids = pos[take], pair_of[take], depth[take], ids[take]
            pos, pair_of, depth, ids = pos[rest], pair_of[rest], depth[rest], ids[rest]
            counts = np.array([self._commands[p].size for p in b_pair])
            src = np.repeat(np.arange(b_pair.size), counts)
            act = np.concatenate([self._commands[p] for p in b_pair])
            out, held = self._plan.samples(
                np.ascontiguousarray(b_pos[src]), act, np.zeros((act.size, 1, 2)),
                np.ascontiguousarray(self.library.actuations[b_pair[src]]),
                parallel=act.size >= 4096)
            out, held = out[:, 0], held[:, 0]
            sims += act.size
            hit = np.flatnonzero(held & (np.hypot(out[:, 0] - g[0], out[:, 1] - g[1])
                                         <= self.goal_tolerance))
            if hit.size:
                best = hit[np.argmin(b_depth[src[hit]])]  # the shortest of this round's hits
                plan = [int(act[best])]
                node = int(b_ids[src[best]])
                par, cmd = np.concatenate(parents), np.concatenate(commands)
                while par[node] >= 0:
                    plan.append(int(cmd[node]))
                    node = int(par[node])
                return SearchResult(True, tuple(reversed(plan)), False, kept, sims,
                                    time.perf_counter() - t0)
            ij = np.clip(np.floor((out - self._origin) / self.cell).astype(np.int64), 0,
                         self._shape - 1)
            key = np.where(held, (ij[:, 0] * self._shape[1] + ij[:, 1]) * self.library.n_maps
                           + act, -1)
            new, first = np.unique(key, return_index=True)
            fresh = np.fromiter((k >= 0 and k not in seen for k in new.tolist()), dtype=bool,
                                count=new.size)
            new, first = new[fresh], first[fresh]
            seen.update(new.tolist())
            parents.append(b_ids[src[first]])
            commands.append(act[first])
            # Only states with periods left go on (the episode's length bounds a plan).
            go = b_depth[src[first]] + 1 < self.max_depth
            new_ids = np.arange(kept, kept + new.size, dtype=np.int64)
            kept += new.size
            pos = np.concatenate([pos, out[first][go]])
            pair_of = np.concatenate([pair_of, act[first][go]])
            depth = np.concatenate([depth, b_depth[src[first]][go] + 1])
            ids = np.concatenate([ids, new_ids[go]])
            capped = capped or not go.all()
            if kept > self.max_states:
                return SearchResult(False, (), False, kept, sims, time.perf_counter() - t0)
        return SearchResult(False, (), not capped, kept, sims, time.perf_counter() - t0)

    def reaches(self, start: ArrayLike, goal: ArrayLike) -> bool:
        """Whether some command sequence of the noise-free world takes the object from the
        reset at ``start`` to within η of ``goal`` (m)."""
        return self.search(start, goal).reached
