"""Dynamics backends: what happens to the object when the hand applies an action.

The environment talks to its backend only through :class:`Dynamics`, so the energy-flow
simulator and the real hand (``hardware.HardwareDynamics``) are interchangeable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Observation:
    """One observation of the object.

    ``position``: object centre in the hand frame, m, shape (2,), as observed (noisy).
    ``caged``: the object is still held (simulation: the caged test; hardware: tracked inside the
    workspace). ``valid``: the observation can be trusted (hardware: marker detected).
    ``timestamp``: s, backend clock.
    """

    position: NDArray[np.float64]
    caged: bool
    valid: bool = True
    timestamp: float = 0.0


@runtime_checkable
class Dynamics(Protocol):
    """A backend that moves the object: reset to a position, apply an action, observe."""

    control_period: float
    """Duration of one action, s."""

    def reset(self, position: NDArray[np.float64], rng: np.random.Generator) -> Observation:
        """Place the object at ``position`` (m) with the hand at its start actuation."""
        ...

    def apply(self, action: int) -> Observation:
        """Command actuation pair ``action`` for one control period, then observe."""
        ...

    def observe(self) -> Observation:
        """Observe the object without acting."""
        ...

    def close(self) -> None:
        """Release resources (servos torque off, camera closed)."""
        ...
