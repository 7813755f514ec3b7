"""Actuator models: the energy a back-driven tendon actuator stores, one class per model.

The solver (:mod:`t42_env.energy`) and :meth:`HandParams.free_finger_configuration` need three
things from an actuator, all functions of the back-drive Δθ = θ_A − θ(q) (rad; the command θ_A
minus the spool angle the finger's configuration q takes up; Δθ ≤ 0 means a slack tendon):

* :meth:`Actuator.energy` — the stored energy U(Δθ), J, zero where Δθ ≤ 0; convex and
  nondecreasing, so that the finger energy stays convex in q2 at fixed q1;
* :meth:`Actuator.free_tendon_force` — the tendon tension of a finger that touches nothing,
  closed form, from the tendon excess θ_A − θ(q_rest);
* :meth:`Actuator.argmin_with_spring` — the closed-form minimiser of
  ½k(x − x_rest)² + U(α − βx) over x (the distal joint at fixed proximal angle).

A new model is a new frozen dataclass subclassing :class:`Actuator`, with a
:meth:`Actuator.from_hand` that reads its parameters from the flat :class:`HandParams` fields,
added to :data:`ACTUATOR_MODELS` under the name ``HandParams.actuator_model`` takes. Nothing else
changes: the solver, the brute-force reference and the free-finger closed form call only these
methods.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from t42_env.hand import HandParams

Array = NDArray[np.float64]


class Actuator(ABC):
    """A back-drivable tendon actuator (servo + spool) seen through its stored energy (SI)."""

    @classmethod
    @abstractmethod
    def from_hand(cls, hand: HandParams) -> Actuator:
        """The actuator described by ``hand``'s flat fields (``actuator_torque``, …)."""

    @abstractmethod
    def energy(self, backdrive: ArrayLike) -> Array:
        """U(Δθ), J, for back-drive Δθ = θ_A − θ(q) (rad); 0 where Δθ ≤ 0."""

    @abstractmethod
    def backdrive(self, torque: ArrayLike) -> Array:
        """Back-drive Δθ (rad) of the servo while it holds ``torque`` (N·m) at its spool (the
        inverse of dU/dΔθ below the torque limit)."""

    @abstractmethod
    def free_tendon_force(
        self, excess: ArrayLike, spool_radius: float, compliance: float
    ) -> Array:
        """Tendon tension λ (N) of a finger touching nothing.

        The joint springs give way by Δq_i = λ·r_i/k_i, taking up λ·s/r_s of spool angle with
        ``compliance`` s = Σ r_i²/k_i (m²/(N·m)); the actuator balances λ·r_s against its torque
        at the remaining back-drive ``excess`` − λ·s/r_s, where ``excess`` = θ_A − θ(q_rest)
        (rad). λ = 0 while the tendon is slack (excess ≤ 0).
        """

    @abstractmethod
    def argmin_with_spring(
        self, alpha: ArrayLike, beta: float, stiffness: float, rest: float
    ) -> Array:
        """x (rad) minimising ½·k·(x − rest)² + U(α − β·x), k = ``stiffness`` (N·m/rad, may be 0).

        The back-drive falls by β rad of spool per rad of x (β = r2/r_s); α (rad) is the
        back-drive at x = 0. Never below ``rest``: the tendon cannot push. Not clipped to any
        joint range.
        """

    @abstractmethod
    def saturating_quadratic(self) -> tuple[float, float]:
        """(K, τ): this model as U(Δθ) = ½·K·Δθ² up to Δθ = τ/K, then τ·Δθ − ½·τ²/K (N·m/rad,
        N·m; K = ∞ is the pure torque limit). The compiled finger–finger contact search
        (:mod:`t42_env.contact`) evaluates U in this form; a model outside the family must bring
        its own kernel there.
        """


def _require_positive(owner: str, name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{owner}.{name} must be a positive finite number, got {value!r}")


def _torque_cap(beta: float, stiffness: float, rest: float, torque: float) -> float:
    """x at which the spring alone holds the full torque τ through the tendon (∞ without a
    spring): a torque-limited actuator can pull no further."""
    return rest + beta * torque / stiffness if stiffness > 0 else np.inf


@dataclass(frozen=True)
class TorqueLimitedServo(Actuator):
    """The paper's Eq. 1–3: a position servo that holds any load up to ``torque`` τ (N·m) and
    slips beyond it, so a back-driven servo stores U(Δθ) = τ·max(Δθ, 0)."""

    torque: float

    def __post_init__(self) -> None:
        _require_positive(type(self).__name__, "torque", self.torque)

    @classmethod
    def from_hand(cls, hand: HandParams) -> TorqueLimitedServo:
        """τ = ``hand.actuator_torque``."""
        return cls(torque=hand.actuator_torque)

    def energy(self, backdrive: ArrayLike) -> Array:
        """τ·max(Δθ, 0), J."""
        return self.torque * np.maximum(np.asarray(backdrive, dtype=float), 0.0)

    def backdrive(self, torque: ArrayLike) -> Array:
        """0: rigid until it gives way at τ."""
        return np.zeros_like(np.asarray(torque, dtype=float))

    def free_tendon_force(
        self, excess: ArrayLike, spool_radius: float, compliance: float
    ) -> Array:
        """Rigid below τ: the tendon takes up the whole excess, λ_t = excess·r_s/s, until that
        needs more than the servo holds (λ = τ/r_s)."""
        lam = excess * spool_radius / compliance
        return np.clip(lam, 0.0, self.torque / spool_radius)

    def argmin_with_spring(
        self, alpha: ArrayLike, beta: float, stiffness: float, rest: float
    ) -> Array:
        """The tendon just taut (α − βx = 0, x = α/β) unless the spring needs more than τ."""
        cap = _torque_cap(beta, stiffness, rest, self.torque)
        return np.maximum(rest, np.minimum(cap, alpha / beta))

    def saturating_quadratic(self) -> tuple[float, float]:
        """(∞, τ): rigid up to τ."""
        return np.inf, self.torque


@dataclass(frozen=True)
class ServoSpring(Actuator):
    """The paper's text ("linear springs around their commanded setpoints"): a position servo of
    stiffness K (``stiffness``, N·m/rad) that saturates at ``torque`` τ (N·m):
    U = ½·K·Δθ² up to Δθ_sat = τ/K, then the torque-limited line τ·Δθ − ½·τ·Δθ_sat."""

    torque: float
    stiffness: float

    def __post_init__(self) -> None:
        _require_positive(type(self).__name__, "torque", self.torque)
        _require_positive(type(self).__name__, "stiffness", self.stiffness)

    @classmethod
    def from_hand(cls, hand: HandParams) -> ServoSpring:
        """τ = ``hand.actuator_torque``, K = ``hand.servo_stiffness``."""
        return cls(torque=hand.actuator_torque, stiffness=hand.servo_stiffness)

    def energy(self, backdrive: ArrayLike) -> Array:
        """½·K·Δθ² below saturation, τ·Δθ − ½·τ·τ/K above, J (0 where Δθ ≤ 0)."""
        d = np.maximum(np.asarray(backdrive, dtype=float), 0.0)
        tau, k = self.torque, self.stiffness
        d_sat = tau / k
        return np.where(d <= d_sat, 0.5 * k * d**2, tau * d - 0.5 * tau * d_sat)

    def backdrive(self, torque: ArrayLike) -> Array:
        """torque/K, the torque clipped to [0, τ] (beyond τ the servo slips: any Δθ ≥ τ/K)."""
        return np.clip(np.asarray(torque, dtype=float), 0.0, self.torque) / self.stiffness

    def free_tendon_force(
        self, excess: ArrayLike, spool_radius: float, compliance: float
    ) -> Array:
        """λ·r_s = K·(excess − λ·s/r_s) → λ = K·excess/(r_s + K·s/r_s), capped at τ/r_s."""
        k, rs = self.stiffness, spool_radius
        lam = k * excess / (rs + k * compliance / rs)
        return np.clip(lam, 0.0, self.torque / rs)

    def argmin_with_spring(
        self, alpha: ArrayLike, beta: float, stiffness: float, rest: float
    ) -> Array:
        """x_quad solves the unsaturated balance k·(x − rest) = β·K·(α − βx); x_sat is where the
        servo saturates (α − βx = τ/K). The derivative is monotone, so the minimiser is
        max(rest, min(x_cap, max(x_quad, x_sat)))."""
        k, tau = self.stiffness, self.torque
        cap = _torque_cap(beta, stiffness, rest, tau)
        q_quad = (stiffness * rest + beta * k * alpha) / (stiffness + beta * beta * k)
        q_sat = (alpha - tau / k) / beta
        return np.maximum(rest, np.minimum(cap, np.maximum(q_quad, q_sat)))

    def saturating_quadratic(self) -> tuple[float, float]:
        """(K, τ)."""
        return self.stiffness, self.torque


ACTUATOR_MODELS: dict[str, type[Actuator]] = {
    "servo_spring": ServoSpring,
    "torque_limited": TorqueLimitedServo,
}
"""``HandParams.actuator_model`` name → actuator class (built by its ``from_hand``). The first
entry is the default model."""


def actuator_class(name: str) -> type[Actuator]:
    """The registered class for ``name``; ``ValueError`` listing the registered names."""
    try:
        return ACTUATOR_MODELS[name]
    except (KeyError, TypeError):
        allowed = ", ".join(repr(k) for k in ACTUATOR_MODELS)
        raise ValueError(
            f"HandParams.actuator_model must be one of {allowed}, got {name!r}"
        ) from None


__all__ = [
    "ACTUATOR_MODELS",
    "Actuator",
    "ServoSpring",
    "TorqueLimitedServo",
    "actuator_class",
]
