"""The worlds an agent can be evaluated in: env keyword arguments per name."""

from __future__ import annotations

WORLDS: dict[str, dict[str, object]] = {
    "sim": {},
    "mujoco": {"backend": "mujoco"},
    "mujoco-frictionless": {"backend": "mujoco", "frictionless": True},
    "mujoco-no-finger-contact": {"backend": "mujoco", "finger_contacts": False},
    "mujoco-frictionless-no-finger-contact": {"backend": "mujoco", "frictionless": True,
                                              "finger_contacts": False},
}
"""``t42 compare --backend`` worlds → env keyword arguments: the energy-flow simulator, the
MuJoCo twin with its sourced friction (finger μ = 1.16, table and palm 0.3), the twin with no
friction at all, and both without finger–finger contact (the energy model has none): the last
one is the twin as close to the energy model's assumptions as it goes."""
