"""``t42 env``: roll out ``T42Caging-v0`` with a simple policy and report what happened.

    t42 env --radius-mm 18 --policy random --episodes 20 --seed 0
    t42 env --policy constant --action 44 --frames out/env_frames   # PNG per step, episode 0

Prints JSON: success / drop / truncation rates, mean episode length, final distance (mm), and
the dynamics parameters used. Useful to see what the energy-flow physics does to an object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from experiments.inputs import (
    MM_PER_M,
    int_range,
    output_dir,
    positive_int,
    radius_mm,
    random_seed,
)


def _rollout(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import t42_env  # noqa: F401 - registers T42Caging-v0

    frames_dir = output_dir(args.frames, "--frames") if args.frames else None
    env = gym.make("T42Caging-v0", object_radius=args.radius_mm / MM_PER_M,
                   render_mode="rgb_array" if args.frames else None,
                   max_episode_steps=args.max_steps)
    rng = np.random.default_rng(args.seed)
    ends = {"success": 0, "dropped": 0, "truncated": 0}
    lengths, final_mm, written = [], [], []
    for ep in range(args.episodes):
        env.reset(seed=args.seed + ep)
        for t in range(args.max_steps):
            if frames_dir is not None and ep == 0:
                written.append(_save_frame(env.render(), frames_dir / f"step_{t:03d}.png"))
            action = int(rng.integers(100)) if args.policy == "random" else args.action
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        ends["success"] += info["is_success"]
        ends["dropped"] += info["dropped"]
        ends["truncated"] += bool(truncated and not terminated)
        lengths.append(t + 1)
        final_mm.append(1000.0 * info["distance"])
    u = env.unwrapped
    summary = {
        "radius_mm": args.radius_mm,
        "policy": args.policy if args.policy == "random" else f"constant {args.action}",
        "episodes": args.episodes,
        "rates": {k: v / args.episodes for k, v in ends.items()},
        "mean_length": float(np.mean(lengths)),
        "mean_final_distance_mm": round(float(np.mean(final_mm)), 3),
        "goal_tolerance_mm": 1000.0 * u.task.goal_tolerance,
        "dynamics": {k: getattr(u.params, k) for k in (
            "control_period", "mobility", "max_speed", "friction_force", "process_noise",
            "observation_noise")},
        "frames": written,
    }
    print(json.dumps(summary, indent=1))
    return 0


def _save_frame(img: np.ndarray, path: Path) -> str:
    import matplotlib.image

    matplotlib.image.imsave(path, img)
    return str(path)


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    """Add ``t42 env``."""
    p = sub.add_parser("env", help="roll out T42Caging-v0 with a random or constant policy")
    p.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius (mm)")
    p.add_argument("--policy", choices=("random", "constant"), default="random")
    p.add_argument("--action", type=int_range(0, 99), default=44,
                   help="action of the constant policy (0–99)")
    p.add_argument("--episodes", type=positive_int, default=10)
    p.add_argument("--max-steps", type=positive_int, default=100, help="episode length (steps)")
    p.add_argument("--seed", type=random_seed, default=0)
    p.add_argument("--frames", default=None, help="directory for PNG frames of episode 0")
    p.set_defaults(func=_rollout)
