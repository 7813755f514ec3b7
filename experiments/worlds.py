"""The worlds an agent can be evaluated in: env keyword arguments per name, and the one place
that turns a world's name into the (library, tasks, env keywords) an evaluation runs on."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from t42_env.dynamics import DEFAULT_OBSERVATION_NOISE, DEFAULT_PROCESS_NOISE, start_actions
from t42_env.twin.model import SOURCED_TWIN

ROBUSTNESS_WORLDS: dict[str, dict[str, object]] = {
    "noise-x2": {"process_noise": 2 * DEFAULT_PROCESS_NOISE,
                 "observation_noise": 2 * DEFAULT_OBSERVATION_NOISE},
    "radius+2mm": {"radius_offset_mm": 2.0},
    "radius-2mm": {"radius_offset_mm": -2.0},
}
"""Worlds the planners were not built from (issue 13's robustness rows): the simulator with
doubled process and observation noise (0.2 of the travel, 1 mm), and objects 2 mm larger or
smaller than the one whose maps every agent plans on (the env's maps are the world's own
object; the agents keep theirs)."""

WORLDS: dict[str, dict[str, object]] = {
    "sim": {},
    "mujoco": {"backend": "mujoco"},
    "mujoco-sourced": {"backend": "mujoco", "finger_friction": SOURCED_TWIN.finger_friction,
                       "table_friction": SOURCED_TWIN.table_friction,
                       "object_mass": SOURCED_TWIN.object_mass},
    "mujoco-frictionless": {"backend": "mujoco", "frictionless": True},
    "mujoco-no-finger-contact": {"backend": "mujoco", "finger_contacts": False},
    "mujoco-frictionless-no-finger-contact": {"backend": "mujoco", "frictionless": True,
                                              "finger_contacts": False},
    **ROBUSTNESS_WORLDS,
}
"""``t42 compare --backend`` worlds → env keyword arguments: the energy-flow simulator, the
MuJoCo twin with its contact parameters identified by replay (pad μ = 2, table μ 0.3, a 50 g
object: ``docs/twin_identification.json``), the twin as it was sourced before that (pad μ =
1.16, table 0.3, 20 g: :data:`t42_env.twin.model.SOURCED_TWIN`), the twin with no friction at
all, and both without finger–finger contact (as the energy model with
``finger_contact=False``): the frictionless twin with its finger contacts is the one closest to
the default energy model's assumptions; and the robustness worlds above."""



def world_case(world: str, library: Any, tasks: Any) -> tuple[Any, Any, dict[str, Any]]:
    """The (library, tasks, env keywords) of evaluating in ``world`` agents built on
    ``library`` with ``tasks``. A radius offset swaps the env's library for the world object's
    (same hand and grid, built or loaded from the cache) and keeps the tasks whose start and
    goal that object can be caged at — the same subset for every agent."""
    from t42_env.maps import EnergyMapLibrary

    if world not in WORLDS:
        raise ValueError(f"unknown world {world!r}; worlds are {', '.join(WORLDS)}")
    kwargs = dict(WORLDS[world])
    offset = float(kwargs.pop("radius_offset_mm", 0.0)) * 1e-3
    if offset == 0.0:
        return library, tasks, kwargs
    lib, _ = EnergyMapLibrary.cached(library.hand, library.object_radius + offset,
                                     grid_spacing=library.grid_spacing)
    # The env's own rule: a start or goal is valid where some map of the world cages it.
    keep = (start_actions(lib, tasks.starts) >= 0) & (start_actions(lib, tasks.goals) >= 0)
    if not keep.any():
        raise ValueError(f"no task of the set can be caged with the {world} object")
    sub = replace(tasks, object_radius=lib.object_radius, starts=tasks.starts[keep],
                  goals=tasks.goals[keep], seeds=tasks.seeds[keep])
    return lib, sub, kwargs
