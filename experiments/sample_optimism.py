"""How optimistic the servo MDP's values are: each goal's V by the samples its policy was chosen
on, against the same policy's exact value on independent samples (``docs/design/planners.md``,
"Samples per row"). With few samples per row the best of ≈ 30 commands is often the one whose
samples were lucky, near the goal most of all, where one lucky sample is a hit.

    .venv/bin/python -m experiments.sample_optimism                 # 18 mm, 100 tasks, JSON
    .venv/bin/python -m experiments.sample_optimism --samples 4 --tasks 20

Three builds of the planner's MDP (``--samples`` per row, default the planner's): the one the
policy is solved on (seed 0, 2× the env's noise, as the agent plans), an independent one with
the same noise (seed 1), and one at the env's own noise (seed 2). Per confirmed world-reachable
task (``t42 compare --world-reachable``): the values at the task's start and, over the states
near the goal (node within ``--near-mm`` of it, own V > 0.5), their mean.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from agents.servo_mdp import DEFAULT_NOISE_MARGIN, DEFAULT_SERVO_SAMPLES, ServoMDP, planning_params
from experiments.report import setup_radius, world_reachable_tasks
from t42_env.dynamics import FlowParams


def run(radius_mm: float = 18.0, tasks: int = 100, *, samples: int = DEFAULT_SERVO_SAMPLES,
        near_mm: float = 8.0, progress: bool = False) -> dict[str, Any]:
    """Per task and averaged: V at the start and near the goal by the policy's own samples
    (``own``), on independent samples at the planner's noise (``fresh``) and at the env's own
    noise (``world_noise``)."""
    from tqdm.auto import tqdm

    if not (isinstance(tasks, int) and 1 <= tasks <= 100):
        raise ValueError(f"tasks must be an integer in 1..100 (the confirmed set), got {tasks!r}")
    setup = setup_radius(radius_mm, 2, task_seed=0)
    task_set = world_reachable_tasks(setup, 100, seed=0).head(tasks)
    lib = setup.library
    plan = planning_params(FlowParams(), DEFAULT_NOISE_MARGIN)
    own = ServoMDP.build(lib, samples=samples, params=plan, seed=0, progress=progress)
    others = {"fresh": ServoMDP.build(lib, samples=samples, params=plan, seed=1),
              "world_noise": ServoMDP.build(lib, samples=samples, params=FlowParams(), seed=2)}
    pos = own.grid.positions[own.state_node]
    rows = []
    for k in tqdm(range(len(task_set)), desc="goals", unit="goal", disable=not progress):
        goal = np.asarray(task_set[k].goal)
        start = own.start_state(task_set[k].start)
        sol = own.solve(goal)
        policy = own.greedy_rows(sol)
        values = {"own": sol.value} | {name: m.policy_values(goal, policy)
                                       for name, m in others.items()}
        near = (np.hypot(*(pos - goal).T) < near_mm * 1e-3) & (sol.value > 0.5)
        rows.append({"task": k, "near_goal_states": int(near.sum()),
                     "start": {n: float(v[start]) for n, v in values.items()},
                     "near_goal": {n: float(v[near].mean()) if near.any() else None
                                   for n, v in values.items()}})

    def mean(part: str, name: str) -> float:
        got = [r[part][name] for r in rows if r[part][name] is not None]
        return float(np.mean(got)) if got else float("nan")

    names = ("own", *others)
    return {"radius_mm": radius_mm, "samples": samples, "near_mm": near_mm,
            "mean_start": {n: mean("start", n) for n in names},
            "mean_near_goal": {n: mean("near_goal", n) for n in names},
            "tasks": rows}


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m experiments.sample_optimism",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--radius-mm", type=float, default=18.0)
    ap.add_argument("--tasks", type=int, default=100, help="the first N confirmed tasks")
    ap.add_argument("--samples", type=int, default=DEFAULT_SERVO_SAMPLES,
                    help="samples per row of the three builds")
    ap.add_argument("--near-mm", type=float, default=8.0,
                    help="radius of the near-goal states, mm")
    a = ap.parse_args(argv)
    print(json.dumps(run(a.radius_mm, a.tasks, samples=a.samples, near_mm=a.near_mm,
                         progress=True), indent=1))


if __name__ == "__main__":
    main()
