"""Throughput of T42Caging-v0 next to CartPole-v1, in one run; prints JSON.

    .venv/bin/python benchmarks/bench_env.py            # small defaults (~1 min)
    .venv/bin/python benchmarks/bench_env.py --big      # longer runs, steadier numbers

Single env: ``gym.make`` (with its wrappers) for both, random actions, reset on episode end;
``single_env_step_parts_us`` splits one T42 step into its parts (kernel, backend, env, wrappers,
reset), from the run of ``--repeats`` with the fastest step.
Vector env: the native vector entry points at ``--num-envs`` (1024) for both. SB3: PPO training
steps/s on each env through ``gym.make``. Measurements alternate T42 / CartPole and keep the
best of ``--repeats`` so that load from other processes on the machine hits both alike.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import t42_env  # noqa: F401 - registers T42Caging-v0


def single_steps_per_s(env_id: str, steps: int, seed: int = 0, **kwargs: object) -> float:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, env.action_space.n, steps)
    for a in actions[:100]:  # warm-up: JIT, caches
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    t0 = time.perf_counter()
    for a in actions:
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    return steps / (time.perf_counter() - t0)


def single_step_parts_us(steps: int, seed: int = 0) -> dict[str, float]:
    """Where one T42 step's time goes, µs: the flow kernel alone on the states a random-action
    run visits (split into periods whose servos ramp and static ones), the backend's
    ``apply`` (kernel + noise + observation), the env's ``step`` without and with
    ``gym.make``'s wrappers (resets included, amortised), and one ``reset``."""
    from t42_env.dynamics import _flow_object

    env = gym.make("T42Caging-v0")
    env.reset(seed=seed)
    base = env.unwrapped
    dyn = base.dynamics
    actions = np.random.default_rng(seed).integers(0, base.action_space.n, steps).tolist()
    calls: list[tuple[bool, tuple]] = []  # (ramping, kernel arguments after the tables)
    for a in actions:
        if dyn.caged:
            x, y = dyn.position.tolist()
            al, ar = dyn.actuation.tolist()
            calls.append((tuple(dyn.library.actuations[a]) != (al, ar), (a, x, y, al, ar, 0.0,
                                                                           0.0)))
        dyn.apply(a)
        if not dyn.caged:
            base.reset()
    tables = dyn._kernel_args

    def kernel_us(ramping: bool) -> float:
        chosen = [c for r, c in calls if r == ramping] or [calls[0][1]]
        t0 = time.perf_counter()
        for c in chosen:
            _flow_object(*tables, *c)
        return (time.perf_counter() - t0) / len(chosen) * 1e6

    def loop_us(step: Callable[[int], tuple], reset: Callable[[], object]) -> float:
        t0 = time.perf_counter()
        for a in actions:
            out = step(a)
            if out[2] or out[3]:
                reset()
        return (time.perf_counter() - t0) / len(actions) * 1e6

    def apply(a: int) -> tuple:
        caged = dyn.apply(a).caged
        return (None, None, not caged, False)

    def reset_us(n: int = 1000) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            base.reset()
        return (time.perf_counter() - t0) / n * 1e6

    return {"kernel_ramping": round(kernel_us(True), 2),
            "kernel_static": round(kernel_us(False), 2),
            "ramping_share": round(sum(r for r, _ in calls) / len(calls), 3),
            "backend_apply": round(loop_us(apply, base.reset), 2),
            "env_step_unwrapped": round(loop_us(base.step, base.reset), 2),
            "env_step_gym_make": round(loop_us(env.step, env.reset), 2),
            "reset": round(reset_us(), 2)}


def vector_steps_per_s(env_id: str, num_envs: int, steps: int, seed: int = 0) -> float:
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point")
    envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n_act = envs.single_action_space.n
    actions = rng.integers(0, n_act, (steps, num_envs))
    for a in actions[:5]:
        envs.step(a)
    t0 = time.perf_counter()
    for a in actions:
        envs.step(a)
    return steps * num_envs / (time.perf_counter() - t0)


def ppo_steps_per_s(env_id: str, timesteps: int, seed: int = 0) -> float:
    from stable_baselines3 import PPO

    env = gym.make(env_id)
    policy = "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else (
        "MlpPolicy")
    model = PPO(policy, env, n_steps=512, batch_size=64, n_epochs=4, seed=seed, device="cpu")
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    return model.num_timesteps / (time.perf_counter() - t0)


def best_of(repeats: int, pair: tuple[Callable[[], float], Callable[[], float]]) -> list[float]:
    """Alternate the two measurements ``repeats`` times; best of each."""
    a, b = [], []
    for _ in range(repeats):
        a.append(pair[0]())
        b.append(pair[1]())
    return [max(a), max(b)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--big", action="store_true", help="10× longer runs")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-sb3", action="store_true", help="skip the PPO measurement")
    args = parser.parse_args()
    scale = 10 if args.big else 1
    single_steps, vec_steps, ppo_steps = 20_000 * scale, 50 * scale, 4096 * scale

    t42_single, cp_single = best_of(args.repeats, (
        lambda: single_steps_per_s("T42Caging-v0", single_steps),
        lambda: single_steps_per_s("CartPole-v1", single_steps),
    ))
    t42_vec, cp_vec = best_of(args.repeats, (
        lambda: vector_steps_per_s("T42Caging-v0", args.num_envs, vec_steps),
        lambda: vector_steps_per_s("CartPole-v1", args.num_envs, vec_steps),
    ))
    result: dict[str, object] = {
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "numpy": np.__version__, "gymnasium": gym.__version__},
        "single_env_steps_per_s": {"T42Caging-v0": round(t42_single), "CartPole-v1":
                                   round(cp_single), "ratio": round(t42_single / cp_single, 3)},
        "vector_env_steps_per_s": {"num_envs": args.num_envs, "T42Caging-v0": round(t42_vec),
                                   "CartPole-v1": round(cp_vec),
                                   "ratio": round(t42_vec / cp_vec, 3)},
        "targets": {"single_ratio_min": 0.5, "vector_ratio_min": 0.5},
        "single_env_step_parts_us": min(
            (single_step_parts_us(single_steps) for _ in range(args.repeats)),
            key=lambda parts: parts["env_step_gym_make"]),
    }
    if not args.no_sb3:
        t42_ppo, cp_ppo = best_of(1, (
            lambda: ppo_steps_per_s("T42Caging-v0", ppo_steps),
            lambda: ppo_steps_per_s("CartPole-v1", ppo_steps),
        ))
        result["sb3_ppo_train_steps_per_s"] = {
            "T42Caging-v0": round(t42_ppo), "CartPole-v1": round(cp_ppo),
            "ratio": round(t42_ppo / cp_ppo, 3), "timesteps": ppo_steps,
        }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
