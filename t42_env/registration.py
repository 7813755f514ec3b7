"""All Gymnasium registrations of the package, in one place (entry points as strings, so
importing ``t42_env`` does not import the env modules until an env is made)."""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "T42Caging-v0"

DEFAULT_MAX_EPISODE_STEPS = 100
"""Registered episode length. At ≤ v_max·T = 1 cm per step the 8 cm workspace is crossed in
< 10 steps; 100 leaves room for the detours the energy landscape forces."""


def register_envs() -> None:
    """Register ``T42Caging-v0`` (single and native vector entry points); idempotent."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="t42_env.env:T42CagingEnv",
        vector_entry_point="t42_env.vector_env:T42CagingVectorEnv",
        max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
    )
