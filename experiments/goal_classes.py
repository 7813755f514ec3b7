"""Where the mdp-servo planner fails: its success on the world-reachable tasks, broken down by
what the world offers at each goal — how far above the palm it lies and how hard the maps push
the object there (the *holding force*: the smallest |γ| among the maps that cage it at the
goal; near 0 where some map's energy minimum is close, so the object can be stopped there).

    .venv/bin/python -m experiments.goal_classes              # 18 mm, 100 tasks, JSON (≈ 6 min)
    .venv/bin/python -m experiments.goal_classes --node-step-mm 1 --lookahead 16
    .venv/bin/python -m experiments.goal_classes --unconfirmed  # the MDP's candidates alone
    .venv/bin/python -m experiments.goal_classes --policy-seed 1 --world noise-x2

The task set is always the default build's world-reachable set (``t42 compare
--world-reachable``: the servo MDP's candidates, confirmed by the noise-free flow search), so
runs with other MDP settings are compared on the same goals.
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.episode import Status
from agents.evaluation import evaluate, wilson_interval
from agents.mdp import DEFAULT_LOOKAHEAD
from agents.servo_mdp import DEFAULT_NOISE_MARGIN, DEFAULT_SERVO_SAMPLES, ServoMDPPolicy
from experiments.report import setup_radius, world_reachable_tasks
from experiments.worlds import WORLDS, world_case
from t42_env.maps import EnergyMapLibrary

CLEARANCE_EDGES_MM = (10.0, 20.0, 30.0)
"""Bands of the goal's clearance above the palm (y − R), mm."""
HOLDING_EDGES_N = (0.5, 2.0, 5.0)
"""Bands of the holding force at the goal, N."""


def goal_features(library: EnergyMapLibrary, goals: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """Per goal (N, 2) m: ``clearance_m`` (y − R: the gap between object and palm) and
    ``holding_force_n`` (min |γ| over the maps that cage the object there; inf where none)."""
    g = np.asarray(goals, dtype=float).reshape(-1, 2)
    maps = np.arange(library.n_maps)
    holding = np.full(g.shape[0], np.inf)
    for i, goal in enumerate(g):
        at = np.broadcast_to(goal, (library.n_maps, 2))
        caging = maps[library.is_caged(maps, at)]
        if caging.size:
            gamma = library.gamma(caging, at[: caging.size])
            holding[i] = float(np.hypot(gamma[:, 0], gamma[:, 1]).min())
    return {"clearance_m": g[:, 1] - library.object_radius, "holding_force_n": holding}


def breakdown(success: ArrayLike, feature: ArrayLike, edges: Sequence[float]
              ) -> list[dict[str, Any]]:
    """Success per band [lo, hi) of ``feature`` cut at ``edges`` (ascending; the last band
    also holds inf): one row per band with its bounds, the tasks in it, the success rate and
    its Wilson 95 % interval."""
    ok = np.asarray(success, dtype=bool)
    x = np.asarray(feature, dtype=float)
    if ok.shape != x.shape:
        raise ValueError(f"success {ok.shape} and feature {x.shape} differ in shape")
    bounds = [-np.inf, *edges, np.inf]
    rows = []
    for lo, hi in itertools.pairwise(bounds):
        inside = (x >= lo) & ((x < hi) | (hi == np.inf))  # the last band keeps inf
        n, k = int(inside.sum()), int(ok[inside].sum())
        rows.append({"from": float(lo), "to": float(hi), "tasks": n,
                     "success_rate": k / n if n else None,
                     "success_ci95": list(wilson_interval(k, n))})
    return rows


def run(radius_mm: float = 18.0, episodes: int = 100, *, node_step: float | None = None,
        samples: int = DEFAULT_SERVO_SAMPLES, lookahead: int = DEFAULT_LOOKAHEAD,
        seed: int = 0, confirm: bool = True, policy_seed: int | None = None,
        world: str = "sim", noise_margin: float = DEFAULT_NOISE_MARGIN) -> dict[str, Any]:
    """The mdp-servo agent (MDP with ``node_step`` m, default its own, and ``samples`` per row;
    commands re-simulated per decision) on ``episodes`` world-reachable tasks, broken down by
    goal class; ``tasks`` lists each goal's features and the episode's status. ``confirm``:
    the task set's goals are confirmed by the flow search (:func:`world_reachable_tasks`);
    ``policy_seed`` seeds the agent's rollouts (default ``seed``, which also draws the tasks);
    ``world`` one of :data:`experiments.worlds.WORLDS` (the agent is built for the default,
    planning for ``noise_margin`` × its noise)."""
    setup = setup_radius(radius_mm, 2, task_seed=seed)
    tasks = world_reachable_tasks(setup, episodes, seed=seed, confirm=confirm)
    # The MDP's samples drawn from ``seed``, as the registry's agent draws them; only the
    # rollouts' seed varies with ``policy_seed``.
    policy_seed = seed if policy_seed is None else policy_seed
    agent = ServoMDPPolicy.from_library(setup.library, node_step=node_step, samples=samples,
                                        noise_margin=noise_margin, seed=seed,
                                        rollout_seed=policy_seed, lookahead=lookahead)
    mdp = agent.mdp
    lib, tasks, env_kwargs = world_case(world, setup.library, tasks)
    metrics, eps = evaluate(agent, tasks, lib, name="mdp-servo", env_kwargs=env_kwargs,
                            progress=True)
    status = np.array([str(e.status) for e in eps])
    success = status == Status.SUCCESS
    feats = goal_features(lib, tasks.goals)
    return {
        "radius_mm": radius_mm, "world": world, "confirmed": confirm,
        "policy_seed": policy_seed,
        "node_step_mm": mdp.grid.step * 1e3,
        "samples": samples, "noise_margin": noise_margin,
        "lookahead": lookahead, "mdp_states": mdp.n_states, "mdp_rows": mdp.n_rows,
        "build_s": mdp.build_seconds, "overall": metrics.row(),
        "by_clearance_mm": breakdown(success, feats["clearance_m"] * 1e3, CLEARANCE_EDGES_MM),
        "by_holding_force_n": breakdown(success, feats["holding_force_n"], HOLDING_EDGES_N),
        "tasks": [{"goal_m": [float(v) for v in tasks.goals[i]], "status": str(status[i]),
                   "clearance_mm": float(feats["clearance_m"][i] * 1e3),
                   "holding_force_n": float(feats["holding_force_n"][i])}
                  for i in range(len(eps))],
    }


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m experiments.goal_classes",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--radius-mm", type=float, default=18.0)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--node-step-mm", type=float, default=None,
                    help="the MDP's node spacing (default: servo_mdp.servo_node_step, 2 mm)")
    ap.add_argument("--samples", type=int, default=DEFAULT_SERVO_SAMPLES)
    ap.add_argument("--lookahead", type=int, default=DEFAULT_LOOKAHEAD)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy-seed", type=int, default=None,
                    help="seed of the agent's rollouts (default: --seed, which draws the tasks)")
    ap.add_argument("--noise-margin", type=float, default=DEFAULT_NOISE_MARGIN,
                    help="the noise the agent plans for, × the world's default")
    ap.add_argument("--world", choices=list(WORLDS), default="sim",
                    help="world the agent (built for the default) acts in")
    ap.add_argument("--unconfirmed", action="store_true",
                    help="goals the servo MDP proposes, without the flow search's confirmation")
    a = ap.parse_args(argv)
    node_step = None if a.node_step_mm is None else a.node_step_mm * 1e-3
    print(json.dumps(run(a.radius_mm, a.episodes, node_step=node_step,
                         samples=a.samples, lookahead=a.lookahead, seed=a.seed,
                         confirm=not a.unconfirmed, policy_seed=a.policy_seed,
                         world=a.world, noise_margin=a.noise_margin), indent=1))


if __name__ == "__main__":
    main()
