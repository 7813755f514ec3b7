"""Throughput of the MuJoCo twin (``backend="mujoco"``) next to the energy-flow simulator; JSON.

    .venv/bin/python benchmarks/bench_twin.py             # defaults (~1 min)
    .venv/bin/python benchmarks/bench_twin.py --steps 500 --repeats 5

Reported (best of ``--repeats``, measurements alternating twin / sim so that load from other
processes hits both alike):

* ``twin_apply_ms``: one control period of the twin backend alone (``MujocoDynamics.apply``:
  the servo ramp, the physics, the caged test, the observation), random actions, resets not
  counted; ``physics_steps_per_s``: MuJoCo time steps per wall-clock second inside it;
  ``real_time_factor``: simulated seconds per wall-clock second (control period / apply time;
  the issue's target is ≥ 20);
* ``twin_reset_ms``: one reset (the energy model's equilibrium for the start actuation);
* ``env_step_ms``: one ``gym.make("T42Caging-v0", backend=...)`` step with its wrappers, resets
  on episode end included, for the twin and the simulator;
* ``vector_sync_steps_per_s``: ``gym.make_vec(..., vectorization_mode="sync")`` with one twin
  per sub-env (the native vector env simulates the energy flow only).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import mujoco
import numpy as np

import t42_env  # noqa: F401 - registers T42Caging-v0
from t42_env import EnergyMapLibrary, HandParams
from t42_env.dynamics import DEFAULT_CONTROL_PERIOD
from t42_env.twin.backend import MujocoDynamics

START = np.array([0.0, 0.05])
"""m: a caged start position of the 18 mm object."""


def apply_seconds(library: EnergyMapLibrary, steps: int, seed: int) -> tuple[float, float, int]:
    """(s per apply, s per reset, MuJoCo steps per apply) of the twin backend alone."""
    dyn = MujocoDynamics(library)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, library.n_maps, steps)
    dyn.reset(START, rng)
    busy = 0.0
    resets = []
    for a in actions:
        t0 = time.perf_counter()
        obs = dyn.apply(int(a))
        busy += time.perf_counter() - t0
        if not obs.caged:
            t0 = time.perf_counter()
            dyn.reset(START, rng)
            resets.append(time.perf_counter() - t0)
    per_period = round(dyn.control_period / dyn.twin.timestep)
    reset = float(np.median(resets)) if resets else float("nan")
    return busy / steps, reset, per_period


def env_step_seconds(backend: str, library: EnergyMapLibrary, steps: int, seed: int) -> float:
    """s per gym.make env step (resets on episode end included)."""
    env = gym.make("T42Caging-v0", library=library, backend=backend)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, env.action_space.n, steps + 20)
    for a in actions[:20]:  # warm-up: JIT, caches
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    t0 = time.perf_counter()
    for a in actions[20:]:
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    elapsed = time.perf_counter() - t0
    env.close()
    return elapsed / steps


def vector_steps_per_s(library: EnergyMapLibrary, num_envs: int, steps: int, seed: int) -> float:
    """Sub-env steps per second of a sync vector env of twins."""
    envs = gym.make_vec("T42Caging-v0", num_envs=num_envs, vectorization_mode="sync",
                        library=library, backend="mujoco")
    envs.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, 100, (steps, num_envs))
    t0 = time.perf_counter()
    for a in actions:
        envs.step(a)
    elapsed = time.perf_counter() - t0
    envs.close()
    return steps * num_envs / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--radius-mm", type=float, default=18.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    library, _ = EnergyMapLibrary.cached(HandParams.t42(), args.radius_mm / 1000)
    apply_s, reset_s, env_twin, env_sim, vec = [], [], [], [], []
    per_period = 0
    for r in range(args.repeats):
        a, z, per_period = apply_seconds(library, args.steps, args.seed + r)
        apply_s.append(a)
        reset_s.append(z)
        env_twin.append(env_step_seconds("mujoco", library, args.steps, args.seed + r))
        env_sim.append(env_step_seconds("sim", library, args.steps, args.seed + r))
        vec.append(vector_steps_per_s(library, args.num_envs, max(1, args.steps // 4),
                                      args.seed + r))
    best_apply = min(apply_s)
    print(json.dumps({
        "benchmark": "mujoco twin",
        "mujoco": mujoco.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "control_period_s": DEFAULT_CONTROL_PERIOD,
        "physics_timestep_s": DEFAULT_CONTROL_PERIOD / per_period,
        "physics_steps_per_period": per_period,
        "twin_apply_ms": round(1e3 * best_apply, 3),
        "physics_steps_per_s": round(per_period / best_apply),
        "real_time_factor": round(DEFAULT_CONTROL_PERIOD / best_apply, 1),
        "real_time_factor_target": 20,
        "twin_reset_ms": round(1e3 * float(np.nanmin(reset_s)), 3),
        "env_step_ms": {"mujoco": round(1e3 * min(env_twin), 3),
                        "sim": round(1e3 * min(env_sim), 3)},
        "env_steps_per_s": {"mujoco": round(1 / min(env_twin), 1),
                            "sim": round(1 / min(env_sim), 1)},
        "vector_sync_num_envs": args.num_envs,
        "vector_sync_steps_per_s": round(max(vec), 1),
        "steps": args.steps,
        "repeats": args.repeats,
    }, indent=2))


if __name__ == "__main__":
    main()
