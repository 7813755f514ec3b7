"""Dynamics backends: what happens to the object when the hand applies an action.

The environment talks to its backend only through :class:`Dynamics`, so the energy-flow
simulator (:class:`EnergyFlowDynamics`, ``backend="sim"``), the MuJoCo twin and any backend a
package registers (:func:`register_backend`, resolved lazily through :data:`BACKENDS`) are
interchangeable.

The simulator's physics lives in one batched function, :func:`flow_step`: the single env, the
vector env, the graph's flow edges and the hardware emulator all move objects with it.

Physics of one control period (quasi-static). Commanding action l sets the servos'
goal to its actuation pair; each servo ramps toward it at the hand's servo speed
(:attr:`HandParams.actuation_rate`, normalized actuation per second), so a large jump may not
finish within one period and the hand's actuation a = (a_left, a_right) is part of the state.
Along the way the fingers push the object with the net force γ(p; a) = −∇M_a (N) of the
intermediate landscape: where the fingers do not touch each other the hand's energy is a sum of
two finger energies, each depending on its own actuator, so γ at a pair between the library's
grid values is the bilinear blend of the four surrounding maps (exactly each finger's force
interpolated linearly in its command); where they touch (``HandParams.finger_contact``) the
blend interpolates between the coupled maps. The caged
test during the ramp uses the nearest map in actuation (as the nearest node in space). A library
whose maps are not a full grid of actuation pairs (a synthetic one) switches maps at once.

The object slides on its support plane, resisted by Coulomb friction f (N), overdamped (no
inertia at these speeds), so

    v = μ · max(|γ| − f, 0) · γ/|γ|,   capped at |v| ≤ v_max,

with mobility μ (m/(N·s)). Below the friction threshold (|γ| ≤ f) the object does not move at
all. The flow is integrated with the explicit midpoint rule over ``n_substeps`` equal sub-steps
of at most ``max_substep`` (m) of travel each (default half a map cell), so no sub-step jumps
over a cell of the interpolated field; a sub-step in which the object reaches the palm is split
at the contact (while the servos ramp, sub-steps are also short enough that the actuation moves
≤ half a value spacing in each). The object is *dropped* the moment its centre leaves the
grid or a node where map l cages it (nearest node, as :meth:`EnergyMapLibrary.is_caged`) —
unless that node is a *wall* (:attr:`EnergyMapLibrary.feasible` is False: an open finger at its
joint limit is there), in which case the object is pressed against it and slides along it or
stays. The palm (y = 0) is a rigid wall too: the centre stays at y ≥ R, and while it touches
the palm the push into it is cancelled by the palm's reaction, so the object slides along it. Then
process noise proportional to the distance travelled is added (an object that friction holds
still stays still), and the position is observed with Gaussian noise.
"""

from __future__ import annotations

import importlib
import itertools
import math
import numbers
import os
import warnings
import weakref
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, fields
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.actions import actuation_pairs
from t42_env.maps import EnergyMapLibrary

try:  # numba makes the per-object sub-step loop run at C speed for 1 and for 10⁴ objects.
    from numba import njit
except ImportError:  # pragma: no cover - exercised only on machines without numba
    warnings.warn(
        "numba is not installed: t42_env.dynamics.flow_step runs as plain Python (slow). "
        "Install numba for ~100× faster simulation.",
        stacklevel=2,
    )

    def njit(*args: Any, **kwargs: Any) -> Any:  # the same function, un-compiled
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


class Observation(NamedTuple):
    """One observation of the object (immutable; a named tuple because the simulator makes
    one per step and a frozen dataclass costs several times more to construct).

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

    action: int
    """The last commanded action (after ``reset``: the start actuation's map index)."""

    @property
    def actuation(self) -> NDArray[np.float64]:
        """The hand's actuation (a_left, a_right) now, normalized (servos on their way to the
        last command, or there)."""
        ...

    @property
    def true_position(self) -> NDArray[np.float64] | None:
        """Where the object really is (centre, m), for a backend that knows it (a simulator);
        ``None`` for one that only observes it (the real hand: only the camera's estimate)."""
        ...

    def reset(self, position: NDArray[np.float64], rng: np.random.Generator) -> Observation:
        """Place the object at ``position`` (m) with the hand at its start actuation.

        ``rng`` is the environment's generator; a backend draws all its noise from it so that
        the same seed gives the same trajectory."""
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


# ---------------------------------------------------------------------------- parameters
DEFAULT_CONTROL_PERIOD = 0.2
"""s. *Estimate.* One action moves each actuator by a multiple of 0.1 of its travel, ≥ 0.47 rad of
spool; an XM430-W350 turns 4.8 rad/s unloaded (46 rpm at 12 V), so the servos arrive within
0.1–0.5 s depending on the jump; 0.2 s covers the typical one-value change plus a camera frame."""

DEFAULT_MOBILITY = 0.005
"""μ, m/(N·s). *Estimate, not identified*: overdamped sliding speed per newton of net force. It
only matters where the net force is small (|γ| ≲ v_max/μ = 10 N); stronger pushes run at the cap."""

DEFAULT_MAX_SPEED = 0.05
"""v_max, m/s. *Estimate*: the object cannot outrun the fingers that push it; the tendon moves at
r_s·ω ≈ 0.0105 m × 4.8 rad/s ≈ 0.05 m/s at the XM430's no-load speed (the link lever makes the
fingertip faster, so this is conservative)."""

DEFAULT_FRICTION_FORCE = 0.06
"""f, N. *Estimate*: Coulomb friction of the object on its support plane, μ_c·m·g with
μ_c ≈ 0.3 (PLA on acrylic) and m ≈ 20 g (3-D printed cylinder) → 0.3 × 0.02 kg × 9.81 m/s²."""

DEFAULT_PROCESS_NOISE = 0.1
"""Dimensionless. *Estimate*: per-axis standard deviation of the position error after a control
period, as a fraction of the distance travelled in it (slip, unmodelled contact effects)."""

STICKING_PADS = "sticking_pads"
"""Contact model of the identified T42: the object moves with its two sticking pads when the
actuation changes (the carry of :mod:`t42_env.grip`) and slides down the energy landscape only
where the pads cannot hold it (fewer than two touch, or no stable grasp)."""
FRICTIONLESS = "frictionless"
"""Contact model of the paper: the object follows the energy gradient γ = −∇M at all times
("the object's movement is uniquely described by the gradient of the energy map"), resisted only
by the support friction f."""
CONTACT_MODELS = (STICKING_PADS, FRICTIONLESS)
"""The contact models :class:`FlowParams` accepts."""

DEFAULT_OBSERVATION_NOISE = 0.0005
"""m. *Estimate*: per-axis standard deviation of the overhead camera's object position (ArUco at
≈0.3–0.5 mm per pixel)."""

NOISE_BLOCK = 64
"""Rows of standard normals a :class:`NormalStream` draws from a generator at once."""


def _is_real(value: object) -> bool:
    """A real number (Python or numpy), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class FlowParams:
    """Parameters of the energy-flow dynamics (SI; see the module constants for sources)."""

    control_period: float = DEFAULT_CONTROL_PERIOD
    """Duration of one action, s."""
    mobility: float = DEFAULT_MOBILITY
    """μ, m/(N·s)."""
    max_speed: float = DEFAULT_MAX_SPEED
    """v_max, m/s."""
    friction_force: float = DEFAULT_FRICTION_FORCE
    """f, N: no motion while |γ| ≤ f."""
    process_noise: float = DEFAULT_PROCESS_NOISE
    """Per-axis std of the end position as a fraction of the distance travelled."""
    observation_noise: float = DEFAULT_OBSERVATION_NOISE
    """Per-axis std of the observed position, m."""
    max_substep: float | None = None
    """Largest travel per integration sub-step, m; ``None`` = half the map grid spacing."""
    actuation_ramp: bool = True
    """Servos ramp toward each command at the hand's servo speed (the T42). ``False``: the
    paper's idealisation, the commanded map applies at once for the whole period."""
    contact_model: str = STICKING_PADS
    """How the pads hold the object (:data:`CONTACT_MODELS`): :data:`STICKING_PADS`, the
    identified T42 (the recordings' object moves with the fingers and stays put between
    commands), or :data:`FRICTIONLESS`, the paper's gradient flow (:meth:`frictionless`)."""

    @classmethod
    def frictionless(cls, **changes: Any) -> FlowParams:
        """The paper's premise as a world: the object always slides down the energy gradient
        (no pad friction); the other fields as given (``actuation_ramp=False`` adds the paper's
        instant switch of maps)."""
        return cls(**{"contact_model": FRICTIONLESS, **changes})

    def __post_init__(self) -> None:
        positive = {"control_period": "s", "mobility": "m/(N·s)", "max_speed": "m/s"}
        for name, unit in positive.items():
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number ({unit}), got {value!r}")
        nonneg = {"friction_force": "N", "process_noise": "fraction of travel",
                  "observation_noise": "m"}
        for name, unit in nonneg.items():
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number ≥ 0 ({unit}), got {value!r}")
        for name, high, unit in _UPPER_BOUNDS:
            if getattr(self, name) > high:
                raise ValueError(f"{name} must be ≤ {high:g} {unit}, got {getattr(self, name)!r}")
        if not isinstance(self.actuation_ramp, bool | np.bool_):
            raise ValueError(f"actuation_ramp must be a bool, got {self.actuation_ramp!r}")
        if self.contact_model not in CONTACT_MODELS:
            raise ValueError(f"contact_model must be one of {list(CONTACT_MODELS)}, got "
                             f"{self.contact_model!r}")
        if self.max_substep is not None and not (
            _is_real(self.max_substep) and math.isfinite(self.max_substep) and self.max_substep > 0
        ):
            raise ValueError(f"max_substep must be a positive length (m) or None, "
                             f"got {self.max_substep!r}")

    def substep_length(self, library: EnergyMapLibrary) -> float:
        """Longest travel per integration (sub-)step, m: ``max_substep``, or half a map cell."""
        return self.max_substep if self.max_substep is not None else 0.5 * library.grid_spacing

    def n_substeps(self, library: EnergyMapLibrary) -> int:
        """Sub-steps per control period: travel at v_max split into pieces ≤ max_substep, and
        (while the servos ramp) actuation changes ≤ half the smallest value spacing per
        sub-step (``ValueError`` above :data:`MAX_SUBSTEPS`: one action would take minutes)."""
        h = self.substep_length(library)
        n = max(1, math.ceil(self.max_speed * self.control_period / h - 1e-9))
        values = _flow_table(library).values  # ramp_values, computed once per library
        if self.actuation_ramp and values.size > 1:
            # No ramp is longer than the value range: a very fast servo is a near-jump, not a
            # reason for millions of sub-steps.
            da = 0.5 * float(np.min(np.diff(values)))
            reach = min(library.hand.actuation_rate * self.control_period,
                        float(values[-1] - values[0]))
            n = max(n, math.ceil(reach / da - 1e-9))
        if n > MAX_SUBSTEPS:
            raise ValueError(f"one action would need {n} integration sub-steps (max_speed · "
                             f"control_period / max_substep); the limit is {MAX_SUBSTEPS}")
        return n


_UPPER_BOUNDS = (
    ("control_period", 10.0, "s (one action; the servos settle in < 0.5 s)"),
    ("process_noise", 1.0, "(a standard deviation of 100 % of the travel)"),
    ("observation_noise", 0.01, "m (1 cm, about half the radius of the 18 mm object)"),
)
"""Settings beyond these bounds mean nothing for a T42 and are refused (name, bound, unit)."""
MAX_SUBSTEPS = 100_000
"""Integration sub-steps per action above which a flow is refused (it would hang the env)."""


# ---------------------------------------------------------------------------- the flow
@dataclass(frozen=True)
class _FlowTable:
    """Per-library arrays laid out for the kernel, computed once per library."""

    grad: NDArray[np.float64]  # (nx, ny, L, 2) γ, N; 0 where not caged (weight 0 there anyway)
    caged: NDArray[np.bool_]  # (nx, ny, L)
    wall: NDArray[np.bool_]  # (nx, ny) the object cannot be there: palm or an open finger
    carry: NDArray[np.float64]  # (nx, ny, L, 4) C₀₀, C₀₁, C₁₀, C₁₁, m per unit actuation
    gripped: NDArray[np.bool_]  # (nx, ny, L)
    geometry: NDArray[np.float64]  # indexed by _X0, _Y0, _X1, _Y1, _DX, _DY, _PALM (m)
    low: NDArray[np.float64]  # (x0, y0), m
    high: NDArray[np.float64]  # (x1, y1), m
    start_actions: NDArray[np.int64]  # (nx, ny) loosest caging map per node, −1 if none
    values: NDArray[np.float64]  # (n,) per-finger actuation values, () if not a pair grid


def ramp_values(library: EnergyMapLibrary) -> NDArray[np.float64]:
    """The per-finger value set v (n,) when map l = n·i + j holds (v[i], v[j]) — the grid the
    servos can ramp across — else an empty array (maps without that structure)."""
    values = library.actuation_values
    if values.size ** 2 == library.n_maps and np.array_equal(
        library.actuations, actuation_pairs(values)
    ):
        return values
    return np.zeros(0)


_TABLES: weakref.WeakKeyDictionary[EnergyMapLibrary, _FlowTable] = weakref.WeakKeyDictionary()


def _flow_table(library: EnergyMapLibrary) -> _FlowTable:
    table = _TABLES.get(library)
    if table is None:
        caged = np.ascontiguousarray(library.caged, dtype=np.bool_)
        # Uncaged nodes get weight 0 in the interpolation, so their value is irrelevant: 0 keeps
        # the kernel free of NaN tests.
        g = np.where(caged[:, None], np.nan_to_num(library.gradient), 0.0)
        # Node-major, maps innermost: the four maps a ramp blends at a node (l, l + 1, l + n,
        # l + n + 1) lie within a few cache lines and one page instead of four maps apart.
        grad = np.ascontiguousarray(np.transpose(g, (2, 3, 0, 1)))
        node_caged = np.ascontiguousarray(np.transpose(caged, (1, 2, 0)))
        carry = np.where(caged[..., None, None], library.carry, 0.0)
        carry = np.ascontiguousarray(np.transpose(carry, (1, 2, 0, 3, 4)).reshape(
            *caged.shape[1:], caged.shape[0], 4))
        gripped = np.ascontiguousarray(np.transpose(library.gripped & caged, (1, 2, 0)))
        (x0, x1), (y0, y1) = library.bounds
        dx = float(library.xs[1] - library.xs[0])
        dy = float(library.ys[1] - library.ys[0])
        # The loosest hold: smallest a_left + a_right among the caging maps, then lowest index.
        total = np.where(caged, library.actuations.sum(axis=1)[:, None, None], np.inf)
        start = np.where(caged.any(axis=0), np.argmin(total, axis=0), -1).astype(np.int64)
        # Palm wall at y = R; never below the grid's first row (which is R up to rounding).
        geometry = np.array([x0, y0, x1, y1, dx, dy, max(library.object_radius, y0)])  # _X0…
        wall = np.ascontiguousarray(~library.feasible)
        table = _FlowTable(grad, node_caged, wall, carry, gripped, geometry, geometry[[_X0, _Y0]],
                           geometry[[_X1, _Y1]], start,
                           np.ascontiguousarray(ramp_values(library), dtype=np.float64))
        _TABLES[library] = table
    return table


_flow_jit = njit(cache=True, _nrt=False)
"""The decorator of the flow's helpers and of the single object's kernel: they only read arrays
and allocate nothing, so they are compiled without numba's reference counting. With it, each
helper call (hundreds per control period) paid an atomic incref/decref per array argument: over
half the kernel's time. Same machine code otherwise, so the same numbers."""
_flow_leaf = njit(cache=True, _nrt=False, inline="always")
"""The decorator of the small leaf helpers (grid look-ups, one map's bilinear force, the ramp):
inlined where they are called, as LLVM does not inline across numba functions: the same
operations without a call each (≈ 20 % of the kernel; the first compile takes a few seconds
longer)."""


# Entries of the kernels' ``geometry`` array (compile-time constants in numba, as those of
# ``phys`` below): the grid's lower and upper corners (m), its spacings (m) and the palm wall,
# the lowest centre height y = R (m).
_X0, _Y0, _X1, _Y1, _DX, _DY, _PALM = range(7)


@_flow_leaf
def _node(x, y, geo, nx, ny):
    """(i, j) of the grid node nearest to (x, y), or (−1, −1) off the grid (the one rule of the
    kernels; np.rint rounds half to even, exactly as the library's nearest-node look-up)."""
    if not (geo[_X0] <= x <= geo[_X1] and geo[_Y0] <= y <= geo[_Y1]):
        return -1, -1
    i = min(max(int(np.rint((x - geo[_X0]) / geo[_DX])), 0), nx - 1)
    j = min(max(int(np.rint((y - geo[_Y0]) / geo[_DY])), 0), ny - 1)
    return i, j


@_flow_leaf
def _walled(wall, x, y, geo):
    """Inside the grid and the nearest node is a wall: a place the object cannot be because the
    palm or a finger at its open joint limit is there (EnergyMapLibrary.feasible is False)."""
    i, j = _node(x, y, geo, wall.shape[0], wall.shape[1])
    return i >= 0 and wall[i, j]


@njit(cache=True)
def _start_action_at(start, x, y, geo):
    """The loosest caging map at the node nearest to (x, y), −1 if none or off the grid."""
    i, j = _node(x, y, geo, start.shape[0], start.shape[1])
    return start[i, j] if i >= 0 else -1


@njit(cache=True)
def _start_actions_kernel(start, pos, geo, out):
    """:func:`_start_action_at` for each of N positions."""
    for k in range(pos.shape[0]):
        out[k] = _start_action_at(start, pos[k, 0], pos[k, 1], geo)


@_flow_jit
def _slide(caged, wall, values, m, al, ar, x, y, h, geo, phys, vx, vy):
    """The object is pushed into a wall: keep the velocity component that the wall allows
    (the larger one first), or stay where it is; held as :func:`_held_at` (m, al, ar) says.
    Returns the new (x, y)."""
    palm = geo[_PALM]
    for first_x in (abs(vx) >= abs(vy), abs(vx) < abs(vy)):
        xn = x + h * vx if first_x else x
        yn = y if first_x else max(y + h * vy, palm)
        if (_held_at(caged, values, m, al, ar, xn, yn, geo, phys)
                and not _walled(wall, xn, yn, geo)):
            return xn, yn
    return x, y


# Entries of the kernels' ``phys`` array (compile-time constants in numba). _PADS: 1 for the
# sticking-pad contact model, 0 frictionless; _CARRY_STEP: the longest carry per mini-step (m).
(_DT, _MOBILITY, _VMAX, _FRICTION, _SIGMA, _RATE, _PERIOD, _INV_SPACING, _PADS,
 _CARRY_STEP) = range(10)
N_PHYS = 10

WEIGHT_EPS = 1e-9
"""Interpolation weights at or below this count as zero in the kernels' yes/no decisions (a
weight of 10⁻¹⁶ is a rounding error of a position on a node, not a neighbour), so that the
decisions are mirror symmetric and reproducible."""
GRIP_SHARE = WEIGHT_EPS
"""The pads hold the object where more than this share (by interpolation weight) of the caged
grid corners around it are gripped (:attr:`EnergyMapLibrary.gripped`): anywhere a gripped
corner is near, the carry is interpolated (0 at the corners that are not gripped, so it fades
toward the edge of the gripped region); elsewhere the object slides."""


@_flow_leaf
def _cell(caged, x, y, geo):
    """Lower corner (i0, j0) of the grid cell holding (x, y) and the position in it (tx, ty)."""
    fx = (x - geo[_X0]) / geo[_DX]
    fy = (y - geo[_Y0]) / geo[_DY]
    i0 = min(max(math.floor(fx), 0), caged.shape[0] - 2)
    j0 = min(max(math.floor(fy), 0), caged.shape[1] - 2)
    return i0, j0, fx - i0, fy - j0


@_flow_leaf
def _map_force(grad, caged, m, i0, j0, tx, ty):
    """Bilinear γ of map m in cell (i0, j0) at (tx, ty) over its caged corners:
    (Σwγx, Σwγy, Σw), not normalised."""
    sx = 0.0
    sy = 0.0
    ws = 0.0
    for di in range(2):
        wx = tx if di == 1 else 1.0 - tx
        for dj in range(2):
            if caged[i0 + di, j0 + dj, m]:
                w = wx * (ty if dj == 1 else 1.0 - ty)
                sx += w * grad[i0 + di, j0 + dj, m, 0]
                sy += w * grad[i0 + di, j0 + dj, m, 1]
                ws += w
    return sx, sy, ws


@_flow_leaf
def _map_carry(carry, caged, gripped, m, i0, j0, tx, ty):
    """Bilinear carry of map m in cell (i0, j0) at (tx, ty) over its caged corners, not
    normalised: (Σw·C₀₀, Σw·C₀₁, Σw·C₁₀, Σw·C₁₁, Σw·gripped, Σw)."""
    c00 = 0.0
    c01 = 0.0
    c10 = 0.0
    c11 = 0.0
    wg = 0.0
    ws = 0.0
    for di in range(2):
        wx = tx if di == 1 else 1.0 - tx
        for dj in range(2):
            i = i0 + di
            j = j0 + dj
            if caged[i, j, m]:
                w = wx * (ty if dj == 1 else 1.0 - ty)
                c00 += w * carry[i, j, m, 0]
                c01 += w * carry[i, j, m, 1]
                c10 += w * carry[i, j, m, 2]
                c11 += w * carry[i, j, m, 3]
                if gripped[i, j, m]:
                    wg += w
                ws += w
    return c00, c01, c10, c11, wg, ws


@_flow_leaf
def _fraction(values, a, phys):
    """Fractional index of actuation a in the increasing value set (clamped to its ends):
    one division for an evenly spaced set, a scan otherwise."""
    n = values.shape[0]
    if a <= values[0]:
        return 0.0
    if a >= values[n - 1]:
        return n - 1.0
    if phys[_INV_SPACING] > 0.0:
        return (a - values[0]) * phys[_INV_SPACING]
    k = 0
    while values[k + 1] <= a:
        k += 1
    return k + (a - values[k]) / (values[k + 1] - values[k])


@_flow_leaf
def _held_at(caged, values, m, al, ar, x, y, geo, phys):
    """Inside the grid and the nearest node caged: under map m (m ≥ 0, or a library without a
    value grid), or (m < 0) under any map around actuation (al, ar) that weighs in its blend —
    at a map's own pair exactly that map; between the grid's pairs the object is lost only when
    no map around the actuation holds it (the caged set between maps is not computed)."""
    i, j = _node(x, y, geo, caged.shape[0], caged.shape[1])
    if i < 0:
        return False
    if m >= 0 or values.shape[0] < 2:
        return caged[i, j, m]
    n = values.shape[0]
    il, ir, tl, tr = _corner_maps(values, al, ar, phys)
    for k in range(4):
        mk, wl, wr = _corner(il, ir, tl, tr, n, k)
        if wl > WEIGHT_EPS and wr > WEIGHT_EPS and caged[i, j, mk]:
            return True
    return False


@_flow_leaf
def _held_where_crossing(caged, values, al, ar, bl, br, x, y, geo, phys):
    """While the servos move from (al, ar) to (bl, br) in one sub-step, the object at (x, y)
    stays caged at the moment either finger passes one of the value grid's values (the maps
    there are the hand's actual configurations; between them :func:`_held_at` holds it
    wherever any neighbouring map does, so a map that opens the cage on the way is tested
    where the ramp crosses it): under that value's maps for the crossing finger and the
    neighbours of the other finger's actuation then."""
    n = values.shape[0]
    if n < 2:
        return True
    i, j = _node(x, y, geo, caged.shape[0], caged.shape[1])
    if i < 0:
        return False
    for f in range(2):
        u0 = _fraction(values, al if f == 0 else ar, phys)
        u1 = _fraction(values, bl if f == 0 else br, phys)
        if u1 == u0:
            continue
        k = math.floor(u1) if u1 > u0 else math.ceil(u1)
        if (k - u0) * (k - u1) > 0.0 or k == u0:
            continue  # no grid value passed strictly after the start of the sub-step
        t = (k - u0) / (u1 - u0)
        w0 = _fraction(values, ar, phys) if f == 0 else _fraction(values, al, phys)
        w1 = _fraction(values, br, phys) if f == 0 else _fraction(values, bl, phys)
        w = w0 + t * (w1 - w0)  # the other finger's fractional index at the crossing
        lo = min(math.floor(w), n - 1)
        frac = w - lo
        held = False
        for d in range(2):
            if (frac if d == 1 else 1.0 - frac) <= WEIGHT_EPS or lo + d > n - 1:
                continue
            m = k * n + lo + d if f == 0 else (lo + d) * n + k
            if caged[i, j, m]:
                held = True
        if not held:
            return False
    return True


@_flow_leaf
def _ramp(a0, target, max_change):
    """A servo moving from a0 toward target by at most max_change (≥ 0); exactly target once
    it arrives."""
    d = target - a0
    if abs(d) <= max_change:
        return target
    return a0 + max_change if d > 0.0 else a0 - max_change


@_flow_leaf
def _corner_maps(values, al, ar, phys):
    """The four maps around actuation (al, ar) on the value grid and their bilinear weights:
    (il, ir, tl, tr) — maps (il + dl)·n + ir + dr, weights (tl or 1 − tl)·(tr or 1 − tr)."""
    n = values.shape[0]
    ul = _fraction(values, al, phys)
    ur = _fraction(values, ar, phys)
    il = min(math.floor(ul), n - 2)
    ir = min(math.floor(ur), n - 2)
    return il, ir, ul - il, ur - ir


@_flow_leaf
def _corner(il, ir, tl, tr, n, k):
    """Corner k (0 … 3: left finger's step k // 2, right's k % 2) of the four maps around an
    actuation (:func:`_corner_maps`' il, ir, tl, tr on a value grid of n values): its map index
    and its bilinear weights along the left and the right finger's values (their product is the
    map's weight in the blend)."""
    dl = k // 2
    dr = k - 2 * dl
    return (il + dl) * n + ir + dr, (tl if dl == 1 else 1.0 - tl), (tr if dr == 1 else 1.0 - tr)


@_flow_jit
def _velocity(grad, caged, values, m, al, ar, x, y, geo, phys, blend):
    """Object velocity (m/s) at (x, y): γ of map m — or, with ``blend``, of actuation (al, ar)
    between the value set's grid values: the bilinear blend of the four surrounding maps — over
    caged corners only (weights renormalised, as EnergyMapLibrary.gamma), the palm's reaction,
    Coulomb friction, the speed cap."""
    i0, j0, tx, ty = _cell(caged, x, y, geo)
    if not blend:
        sx, sy, ws = _map_force(grad, caged, m, i0, j0, tx, ty)
    else:
        n = values.shape[0]
        il, ir, tl, tr = _corner_maps(values, al, ar, phys)
        sx = 0.0
        sy = 0.0
        ws = 0.0
        for k in range(4):
            mk, wl, wr = _corner(il, ir, tl, tr, n, k)
            w = wl * wr
            if w == 0.0:
                continue
            fx, fy, fw = _map_force(grad, caged, mk, i0, j0, tx, ty)
            sx += w * fx
            sy += w * fy
            ws += w * fw
    if ws <= 1e-12:
        return 0.0, 0.0
    sx /= ws
    sy /= ws
    if y <= geo[_PALM] and sy < 0.0:
        sy = 0.0  # touching the palm: its reaction cancels the push into it; the object slides
    g = math.hypot(sx, sy)
    if g <= phys[_FRICTION]:
        return 0.0, 0.0
    speed = min(phys[_MOBILITY] * (g - phys[_FRICTION]), phys[_VMAX])
    return speed * sx / g, speed * sy / g


@_flow_jit
def _carry(carry, caged, gripped, values, m, al, ar, x, y, geo, phys, blend):
    """The pads' carry at (x, y) under map m — or, with ``blend``, actuation (al, ar) between
    the value grid's maps — interpolated as γ is (caged corners, renormalised): returns
    (C₀₀, C₀₁, C₁₀, C₁₁, grip share) with C in m per unit actuation (C₀₁ = ∂x/∂a_right, …);
    all 0 where no corner is caged."""
    i0, j0, tx, ty = _cell(caged, x, y, geo)
    if not blend:
        c00, c01, c10, c11, wg, ws = _map_carry(carry, caged, gripped, m, i0, j0, tx, ty)
    else:
        n = values.shape[0]
        il, ir, tl, tr = _corner_maps(values, al, ar, phys)
        c00 = 0.0
        c01 = 0.0
        c10 = 0.0
        c11 = 0.0
        wg = 0.0
        ws = 0.0
        for k in range(4):
            mk, wl, wr = _corner(il, ir, tl, tr, n, k)
            w = wl * wr
            if w == 0.0:
                continue
            a, b, c, d, g, s = _map_carry(carry, caged, gripped, mk, i0, j0, tx, ty)
            c00 += w * a
            c01 += w * b
            c10 += w * c
            c11 += w * d
            wg += w * g
            ws += w * s
    if ws <= 1e-12:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / ws
    return c00 * inv, c01 * inv, c10 * inv, c11 * inv, wg * inv


@_flow_jit
def _midpoint(grad, caged, values, m, al, ar, hl, hr, x, y, h, geo, phys, vx, vy, blend):
    """One explicit-midpoint step of length h (s) from (x, y), whose velocity is (vx, vy), in
    the landscape of map m or (``blend``) actuation (al, ar) at the step's middle; positions
    projected onto the palm wall. Caged is tested as :func:`_held_at` (m, hl, hr). Returns
    (x, y, still held)."""
    xm = x + 0.5 * h * vx
    ym = max(y + 0.5 * h * vy, geo[_PALM])  # the palm is a wall: centre y ≥ R
    if not _held_at(caged, values, m, hl, hr, xm, ym, geo, phys):
        return xm, ym, False
    vx, vy = _velocity(grad, caged, values, m, al, ar, xm, ym, geo, phys, blend)
    x += h * vx
    y = max(y + h * vy, geo[_PALM])
    return x, y, _held_at(caged, values, m, hl, hr, x, y, geo, phys)


@_flow_jit
def _carry_step(carry, caged, gripped, values, al, ar, dal, dar, x, y, geo, phys):
    """Carry the object from (x, y) while the actuation moves from (al, ar) by (dal, dar), in
    mini-steps of at most phys[_CARRY_STEP] of travel, each by the explicit midpoint rule in
    the actuation (the carry at the mini-step's middle). Stops early where the pads let go
    (grip share :data:`GRIP_SHARE` or less) or the object leaves the cage (:func:`_held_at`
    the actuation it has reached).
    Returns (x, y, held, fraction of the actuation change carried out)."""
    c00, c01, c10, c11, share = _carry(carry, caged, gripped, values, -1, al, ar, x, y, geo,
                                       phys, True)
    if share <= GRIP_SHARE:
        return x, y, True, 0.0
    travel = math.hypot(c00 * dal + c01 * dar, c10 * dal + c11 * dar)
    k = max(1, math.ceil(travel / phys[_CARRY_STEP] - 1e-9))
    palm = geo[_PALM]
    for i in range(k):
        ml = al + (i + 0.5) * dal / k
        mr = ar + (i + 0.5) * dar / k
        if i > 0:
            c00, c01, c10, c11, share = _carry(carry, caged, gripped, values, -1,
                                               al + i * dal / k, ar + i * dar / k, x, y, geo,
                                               phys, True)
            if share <= GRIP_SHARE:
                return x, y, True, i / k
        xm = x + 0.5 * (c00 * dal + c01 * dar) / k
        ym = max(y + 0.5 * (c10 * dal + c11 * dar) / k, palm)
        if not _held_at(caged, values, -1, ml, mr, xm, ym, geo, phys):
            return xm, ym, False, (i + 0.5) / k
        c00, c01, c10, c11, share = _carry(carry, caged, gripped, values, -1, ml, mr, xm, ym,
                                           geo, phys, True)
        x += (c00 * dal + c01 * dar) / k
        y = max(y + (c10 * dal + c11 * dar) / k, palm)
        if not _held_at(caged, values, -1, al + (i + 1) * dal / k, ar + (i + 1) * dar / k,
                        x, y, geo, phys):
            return x, y, False, (i + 1.0) / k
    return x, y, True, 1.0


@_flow_jit
def _flow_object(grad, caged, wall, carry, gripped, values, geo, phys, n_sub, m, xs, ys, al,
                 ar, z0, z1):
    """Integrate one object from (xs, ys) for one control period while the servos ramp from
    actuation (al, ar) toward map m's pair; (z0, z1) are its standard-normal process-noise
    draws. Returns (x, y, still held, a_left, a_right at the end of the period)."""
    x, y, ok, held_m, end_l, end_r = _integrate(grad, caged, wall, carry, gripped, values, geo,
                                                phys, n_sub, m, xs, ys, al, ar)
    x, y, ok = _perturb(caged, wall, values, geo, phys, held_m, end_l, end_r, xs, ys, x, y, ok,
                        z0, z1)
    return x, y, ok, end_l, end_r


@_flow_jit
def _perturb(caged, wall, values, geo, phys, m, hl, hr, xs, ys, x, y, ok, z0, z1):
    """Process noise after one period: per-axis σ × the distance travelled from (xs, ys), never
    through a wall; the caged test (:func:`_held_at` m, hl, hr) again. Returns (x, y, still
    held)."""
    if ok and phys[_SIGMA] > 0.0:
        travel = math.hypot(x - xs, y - ys)
        xn = x + phys[_SIGMA] * travel * z0
        yn = max(y + phys[_SIGMA] * travel * z1, geo[_PALM])
        if not _walled(wall, xn, yn, geo):  # noise does not push through a wall
            x, y = xn, yn
            ok = _held_at(caged, values, m, hl, hr, x, y, geo, phys)
    return x, y, ok


@_flow_jit
def _integrate(grad, caged, wall, carry, gripped, values, geo, phys, n_sub, m, xs, ys, al,
               ar):
    """The noise-free part of :func:`_flow_object`: (x, y, still held, the map the caged test
    uses at the end — −1: the maps around the end actuation, :func:`_held_at` —, a_left,
    a_right at the end)."""
    n = values.shape[0]
    tl = al
    tr = ar
    if n >= 2:
        tl = values[m // n]
        tr = values[m % n]
    return _integrate_to(grad, caged, wall, carry, gripped, values, geo, phys, n_sub, m, tl, tr,
                         xs, ys, al, ar)


@_flow_jit
def _integrate_to(grad, caged, wall, carry, gripped, values, geo, phys, n_sub, m, tl, tr, xs,
                  ys, al, ar):
    """:func:`_integrate` toward the actuation pair (tl, tr): map m's, or (m = −1, a value
    grid only) any pair of the value range, whose landscape is the blend of its four maps."""
    dt = phys[_DT]
    palm = geo[_PALM]
    pads = phys[_PADS] > 0.0
    max_change = phys[_RATE] * phys[_PERIOD]
    end_l = _ramp(al, tl, max_change)
    end_r = _ramp(ar, tr, max_change)
    x = xs
    y = ys
    t = 0.0
    cl = al  # the actuation now; (al, ar) stays the ramp's origin
    cr = ar
    rate = phys[_RATE]
    held_m = m if (al == tl and ar == tr) else -1
    ok = _held_at(caged, values, held_m, al, ar, x, y, geo, phys)
    if not ok:
        return x, y, ok, held_m, end_l, end_r
    if pads and math.isinf(rate) and (al != tl or ar != tr):
        # An instant switch: the pads carry the object through the whole jump at once, then
        # the period goes on in the commanded landscape.
        x, y, ok, _ = _carry_step(carry, caged, gripped, values, al, ar, tl - al, tr - ar, x, y,
                                  geo, phys)
        ok = ok and _held_at(caged, values, m, tl, tr, x, y, geo, phys)
        cl = tl
        cr = tr
        held_m = m
        if not ok:
            return x, y, ok, held_m, end_l, end_r
    for _ in range(n_sub):
        h = dt
        if cl != tl or cr != tr:
            # The servos are still on their way: the landscape changes under the object.
            # Midpoint rule in time as in space: the half step sees the middle actuation.
            ml = _ramp(al, tl, rate * (t + 0.5 * dt))
            mr = _ramp(ar, tr, rate * (t + 0.5 * dt))
            t += dt
            el = _ramp(al, tl, rate * t)
            er = _ramp(ar, tr, rate * t)
            held_m = m if (el == tl and er == tr) else -1
            done = 0.0
            xn, yn, ok = x, y, True
            if pads:
                # Sticking pads: the object goes where the pads take it.
                xn, yn, ok, done = _carry_step(carry, caged, gripped, values, cl, cr, el - cl,
                                               er - cr, x, y, geo, phys)
            if ok and done < 1.0:
                # The pads let go (or there are none): it slides down the blended landscape.
                vx, vy = _velocity(grad, caged, values, m, cl, cr, xn, yn, geo, phys, True)
                xn, yn, ok = _midpoint(grad, caged, values, held_m, ml, mr, el, er, xn, yn,
                                       dt * (1.0 - done), geo, phys, vx, vy, True)
            else:
                vx, vy = (xn - x) / dt, (yn - y) / dt
            if ok:
                ok = _held_where_crossing(caged, values, cl, cr, el, er, xn, yn, geo, phys)
            cl = el
            cr = er
        else:
            blend = m < 0
            if pads:
                share = _carry(carry, caged, gripped, values, m, tl, tr, x, y, geo, phys,
                               blend)[4]
                if share > GRIP_SHARE:
                    break  # held by the pads in a static landscape: it stays
            vx, vy = _velocity(grad, caged, values, m, tl, tr, x, y, geo, phys, blend)
            if vx == 0.0 and vy == 0.0:
                break  # the field is static: an object at rest stays at rest
            if vy < 0.0 and y > palm and y + dt * vy < palm:
                # It lands on the palm within this sub-step: fly straight to the contact
                # (an event, not an overshoot clipped back), then go on along the palm.
                tau = (y - palm) / -vy
                x += tau * vx
                y = palm
                ok = _held_at(caged, values, m, tl, tr, x, y, geo, phys)
                if not ok:
                    break
                h = dt - tau
                vx, vy = _velocity(grad, caged, values, m, tl, tr, x, y, geo, phys, blend)
                if vx == 0.0 and vy == 0.0:
                    break
            xn, yn, ok = _midpoint(grad, caged, values, m, tl, tr, tl, tr, x, y, h, geo, phys,
                                   vx, vy, blend)
            held_m = m
        if not ok and _walled(wall, xn, yn, geo):
            # Pressed against the palm or an open finger: not an escape. The wall's
            # reaction cancels the push into it; the object slides along it or stays.
            ok = True
            xn, yn = _slide(caged, wall, values, held_m, cl, cr, x, y, h, geo, phys, vx, vy)
            if xn == x and yn == y and cl == tl and cr == tr:
                break  # stuck against the wall in a static field
        x, y = xn, yn
        if not ok:
            break
    return x, y, ok, held_m, end_l, end_r


@njit(cache=True)
def _flow_kernel(grad, caged, wall, carry, gripped, values, geo, phys, n_sub, pos, act, actions,
                 noise, out, held, act_out):
    """:func:`_flow_object` for each of N objects: positions (N, 2), actuations (N, 2)."""
    for k in range(pos.shape[0]):
        x, y, ok, el, er = _flow_object(grad, caged, wall, carry, gripped, values, geo, phys,
                                        n_sub, actions[k], pos[k, 0], pos[k, 1], act[k, 0],
                                        act[k, 1], noise[k, 0], noise[k, 1])
        out[k, 0] = x
        out[k, 1] = y
        held[k] = ok
        act_out[k, 0] = el
        act_out[k, 1] = er


@njit(cache=True, nogil=True)
def _flow_samples_kernel(grad, caged, wall, carry, gripped, values, geo, phys, n_sub, pos, act,
                         actions, noise, out, held):
    """K noisy outcomes per object (noise (N, K, 2) → out (N, K, 2), held (N, K)): the flow is
    deterministic and the noise comes after it, so each object is integrated once. ``nogil``:
    a large batch runs on several threads at once (:meth:`FlowPlan.samples`)."""
    for k in range(pos.shape[0]):
        x, y, ok, held_m, el, er = _integrate(grad, caged, wall, carry, gripped, values, geo,
                                              phys, n_sub, actions[k], pos[k, 0], pos[k, 1],
                                              act[k, 0], act[k, 1])
        for s in range(noise.shape[1]):
            xs, ys, oks = _perturb(caged, wall, values, geo, phys, held_m, el, er, pos[k, 0],
                                   pos[k, 1], x, y, ok, noise[k, s, 0], noise[k, s, 1])
            out[k, s, 0] = xs
            out[k, s, 1] = ys
            held[k, s] = oks


@njit(cache=True)
def _track_kernel(grad, caged, wall, carry, gripped, values, geo, phys, n_sub, pos, act, path,
                  out, held):
    """Objects (W, 2) whose hands start at actuations (W, 2) and are commanded the pairs of
    ``path`` (W, K, 2) one control period each: positions (W, K, 2) and held (W, K) after each
    period (a dropped object stays where it left the cage, held False from then on)."""
    for w in range(pos.shape[0]):
        x = pos[w, 0]
        y = pos[w, 1]
        al = act[w, 0]
        ar = act[w, 1]
        ok = True
        for k in range(path.shape[1]):
            if ok:
                x, y, ok, _, al, ar = _integrate_to(grad, caged, wall, carry, gripped, values,
                                                    geo, phys, n_sub, -1, path[w, k, 0],
                                                    path[w, k, 1], x, y, al, ar)
            out[w, k, 0] = x
            out[w, k, 1] = y
            held[w, k] = ok


def flow_step(
    library: EnergyMapLibrary,
    positions: ArrayLike,
    actions: ArrayLike,
    params: FlowParams = FlowParams(),
    rng: np.random.Generator | ArrayLike | None = None,
    *,
    actuations: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Move N objects for one control period, each under its own action. Batched core physics.

    ``positions`` (N, 2) m, ``actions`` (N,) map indices, ``actuations`` (N, 2) the hands'
    actuation (a_left, a_right) at the start, from which the servos ramp toward each action's
    pair (``None``: each hand already holds its commanded pair, no ramp; the end actuation is
    :func:`ramp_actuations`). ``rng``: a Generator to draw the process noise from, an (N, 2)
    array of standard normals to use instead (so callers control the order of draws), or
    ``None`` for no process noise. An object that is not caged at its start counts as dropped
    and does not move. Returns the new positions (N, 2), m (for a dropped object, where it left
    the cage) and ``caged`` (N,) bool (False = dropped).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or not np.all(np.isfinite(pos)):
        raise ValueError(f"positions must be a finite (N, 2) array in m, got shape {pos.shape}")
    act = _check_actions(library, actions, pos.shape[0])
    start = _start_actuations(library, act, actuations)
    if rng is None:
        noise = np.zeros_like(pos)
        sigma = 0.0
    elif isinstance(rng, np.random.Generator):
        noise = rng.standard_normal(pos.shape)
        sigma = params.process_noise
    else:
        noise = np.asarray(rng, dtype=np.float64)
        if noise.shape != pos.shape:
            raise ValueError(f"noise must have the positions' shape {pos.shape}, got {noise.shape}")
        sigma = params.process_noise
    out, held, _ = FlowPlan.build(library, params, sigma).run(
        np.ascontiguousarray(pos), act, np.ascontiguousarray(noise), start)
    return out, held


def ramp_actuations(
    library: EnergyMapLibrary, actuations: ArrayLike, actions: ArrayLike,
    params: FlowParams = FlowParams(),
) -> NDArray[np.float64]:
    """Where the servos are after one control period: each of the (N, 2) ``actuations`` moved
    toward its action's pair by at most the hand's :attr:`~HandParams.actuation_rate` × the
    period (the object does not slow the servos down in this model), as in :func:`flow_step`."""
    a = np.asarray(actuations, dtype=np.float64)
    act = _check_actions(library, actions, a.shape[0] if a.ndim == 2 else -1)
    return FlowPlan.build(library, params, 0.0).ramp(_start_actuations(library, act, a), act)


def flow_track(
    library: EnergyMapLibrary, positions: ArrayLike, actuations: ArrayLike, path: ArrayLike,
    params: FlowParams = FlowParams(),
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Move W objects along commanded actuation paths, noise-free: object w starts at
    ``positions[w]`` (m) with its hand at ``actuations[w]`` and is commanded the pair
    ``path[w, k]`` for control period k (any pairs within the library's value range, not only
    its maps': the landscape between maps is the blend of the four around the pair). Returns
    the positions (W, K, 2), m, after each period and ``held`` (W, K) (False from the period
    the object leaves the cage on). What a recorded command sequence does in this world."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or not np.all(np.isfinite(pos)):
        raise ValueError(f"positions must be a finite (W, 2) array in m, got shape {pos.shape}")
    w = pos.shape[0]
    start = _start_actuations(library, np.zeros(w, dtype=np.int64), actuations)
    p = np.ascontiguousarray(path, dtype=np.float64)
    if p.ndim != 3 or p.shape[0] != w or p.shape[2] != 2 or not np.all(np.isfinite(p)):
        raise ValueError(f"path must be a finite ({w}, K, 2) array of actuation pairs, got "
                         f"shape {p.shape}")
    _start_actuations(library, np.zeros(p.shape[0] * p.shape[1], dtype=np.int64),
                      p.reshape(-1, 2))
    plan = FlowPlan.build(library, params, 0.0)
    if plan.values.size < 2:
        raise ValueError("flow_track needs a library whose maps are a grid of actuation pairs "
                         "and servos that ramp (actuation_ramp=True) or sticking pads")
    out = np.empty((w, p.shape[1], 2))
    held = np.empty((w, p.shape[1]), dtype=np.bool_)
    _track_kernel(*plan.kernel_args, pos, start, p, out, held)
    return out, held


@njit(cache=True)
def _ramp_kernel(start, target, max_change, out):
    """:func:`_ramp` for every entry of (N, 2) arrays."""
    for k in range(start.shape[0]):
        for f in range(2):
            out[k, f] = _ramp(start[k, f], target[k, f], max_change)


def _check_actions(library: EnergyMapLibrary, actions: ArrayLike, n: int) -> NDArray[np.int64]:
    act = np.asarray(actions)
    if act.shape != (n,) or not np.issubdtype(act.dtype, np.integer):
        raise ValueError(f"actions must be an integer array of shape ({n},), "
                         f"got {act.dtype} {act.shape}")
    if act.size and (act.min() < 0 or act.max() >= library.n_maps):
        raise ValueError(f"actions must lie in [0, {library.n_maps}), got {act.tolist()}")
    return act.astype(np.int64)


def _start_actuations(
    library: EnergyMapLibrary, actions: NDArray[np.int64], actuations: ArrayLike | None
) -> NDArray[np.float64]:
    """The (N, 2) start actuations, checked: inside the value set's range (the servos move
    between the library's pairs); ``None`` → the actions' own pairs."""
    if actuations is None:
        return np.ascontiguousarray(library.actuations[actions], dtype=np.float64)
    a = np.asarray(actuations, dtype=np.float64)
    if a.shape != (actions.size, 2) or not np.all(np.isfinite(a)):
        raise ValueError(f"actuations must be a finite ({actions.size}, 2) array of "
                         f"(a_left, a_right), got shape {a.shape}")
    lo, hi = float(library.actuations.min()), float(library.actuations.max())
    if a.size and (a.min() < lo - 1e-12 or a.max() > hi + 1e-12):
        raise ValueError(f"actuations must lie within the library's range [{lo:g}, {hi:g}], "
                         f"got {a.min():g} … {a.max():g}")
    return np.ascontiguousarray(a)


class KernelArgs(NamedTuple):
    """The leading arguments every flow kernel takes, by name (unpacked positionally into the
    numba kernels: a tuple argument would cost a typing pass on every call)."""

    grad: NDArray[np.float64]
    """(nx, ny, L, 2) γ of each map, N (0 where not caged): node-major, maps innermost."""
    caged: NDArray[np.bool_]
    """(nx, ny, L), node-major as ``grad``."""
    wall: NDArray[np.bool_]
    """(nx, ny): the palm or an open finger is there."""
    carry: NDArray[np.float64]
    """(nx, ny, L, 4) the pads' carry C₀₀, C₀₁, C₁₀, C₁₁ (m per unit actuation)."""
    gripped: NDArray[np.bool_]
    """(nx, ny, L): both pads hold the object in a stable grasp."""
    values: NDArray[np.float64]
    """The per-finger actuation values the servos ramp across (empty: no ramp)."""
    geometry: NDArray[np.float64]
    """Indexed by _X0, _Y0, _X1, _Y1, _DX, _DY, _PALM (m)."""
    phys: NDArray[np.float64]
    """Indexed by _DT, _MOBILITY, _VMAX, _FRICTION, _SIGMA, _RATE, _PERIOD, _INV_SPACING,
    _PADS, _CARRY_STEP."""
    n_substeps: int


@dataclass(frozen=True)
class FlowPlan:
    """Everything :func:`flow_step` derives from (library, params): built once by the envs."""

    table: _FlowTable
    n_substeps: int
    phys: NDArray[np.float64]  # indexed by _DT, _MOBILITY, …: the kernels' physical constants
    values: NDArray[np.float64]  # the value set the servos ramp across; empty = no ramp
    pairs: NDArray[np.float64]  # (L, 2) each map's actuation pair

    @classmethod
    def build(cls, library: EnergyMapLibrary, params: FlowParams, sigma: float) -> FlowPlan:
        """The plan for ``library``, ``params`` and process-noise level ``sigma``."""
        n_sub = params.n_substeps(library)
        table = _flow_table(library)
        grid = table.values.size >= 2
        ramp = params.actuation_ramp and grid
        pads = params.contact_model == STICKING_PADS
        # Sticking pads carry the object with the actuation's change, so they need the value
        # grid even without a ramp: an instant switch is then a ramp of infinite speed.
        keep_values = ramp or (pads and grid)
        v = table.values
        spacing = np.diff(v) if v.size >= 2 else np.ones(1)
        even = bool(np.allclose(spacing, spacing[0], rtol=0, atol=1e-12))
        phys = np.zeros(N_PHYS)
        phys[[_DT, _MOBILITY, _VMAX, _FRICTION, _SIGMA, _RATE, _PERIOD, _INV_SPACING, _PADS,
              _CARRY_STEP]] = (
            params.control_period / n_sub, params.mobility, params.max_speed,
            params.friction_force, sigma, library.hand.actuation_rate if ramp else math.inf,
            params.control_period, 1.0 / spacing[0] if even else 0.0,
            float(pads), params.substep_length(library))
        return cls(table, n_sub, phys, table.values if keep_values else np.zeros(0),
                   np.ascontiguousarray(library.actuations, dtype=np.float64))

    @property
    def kernel_args(self) -> KernelArgs:
        """The leading arguments of :func:`_flow_object` / :func:`_flow_kernel`."""
        t = self.table
        return KernelArgs(t.grad, t.caged, t.wall, t.carry, t.gripped, self.values, t.geometry,
                          self.phys, self.n_substeps)

    def run(
        self, pos: NDArray[np.float64], act: NDArray[np.int64], noise: NDArray[np.float64],
        actuations: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
        """:func:`flow_step` without input checks (the envs validate once, then call this):
        C-contiguous float64 (N, 2) ``pos``, ``noise`` and start ``actuations``, int64 (N,)
        ``act``. Returns positions, held and the end actuations."""
        out = np.empty_like(pos)
        held = np.empty(pos.shape[0], dtype=np.bool_)
        act_out = np.empty_like(actuations)
        _flow_kernel(*self.kernel_args, pos, actuations, act, noise, out, held, act_out)
        if self.values.size < 2:  # no ramp: the commanded pair holds from the start
            act_out = self.pairs[act]
        return out, held, act_out

    def samples(
        self, pos: NDArray[np.float64], act: NDArray[np.int64], noise: NDArray[np.float64],
        actuations: NDArray[np.float64], *, parallel: bool = False,
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """K noisy outcomes of each object's period at once: ``noise`` (N, K, 2) standard
        normals; returns positions (N, K, 2) and held (N, K) — outcome (k, s) is exactly
        :meth:`run` of object k with noise row s, for 1/K of the integration. ``parallel``:
        the objects split over the machine's cores on threads (same numbers; for ≳ 10³ objects)."""
        out = np.empty(noise.shape)
        held = np.empty(noise.shape[:2], dtype=np.bool_)
        n_threads = min(os.cpu_count() or 1, pos.shape[0] // 1024) if parallel else 1
        if n_threads <= 1:
            _flow_samples_kernel(*self.kernel_args, pos, actuations, act, noise, out, held)
            return out, held
        from concurrent.futures import ThreadPoolExecutor

        def piece(sl: slice) -> None:  # the kernel releases the GIL: slices run at once
            _flow_samples_kernel(*self.kernel_args, pos[sl], actuations[sl], act[sl], noise[sl],
                                 out[sl], held[sl])

        cuts = np.linspace(0, pos.shape[0], n_threads + 1).astype(int)
        with ThreadPoolExecutor(n_threads) as pool:
            list(pool.map(piece, [slice(a, b) for a, b in itertools.pairwise(cuts)]))
        return out, held

    def ramp(self, actuations: NDArray[np.float64], act: NDArray[np.int64]) -> NDArray[np.float64]:
        """End-of-period actuations (N, 2) of servos starting at ``actuations`` commanded
        ``act`` (N,) — what :meth:`run` returns, for hands that hold no object."""
        if self.values.size < 2:
            return self.pairs[act]
        out = np.empty_like(actuations)
        _ramp_kernel(actuations, self.pairs[act], self.phys[_RATE] * self.phys[_PERIOD], out)
        return out


def observe_positions(
    library: EnergyMapLibrary, positions: NDArray[np.float64], noise: NDArray[np.float64],
    params: FlowParams,
) -> NDArray[np.float64]:
    """Noisy observation of positions (N, 2), m: add σ_obs·noise, clip to the map grid (the
    workspace the observation space covers; a dropped object is seen at the grid's edge)."""
    t = _flow_table(library)
    return np.minimum(np.maximum(positions + params.observation_noise * noise, t.low), t.high)


def start_action(library: EnergyMapLibrary, position: ArrayLike) -> int:
    """The actuation the hand holds at reset: the loosest (smallest a_left + a_right, then
    lowest index) among the maps that cage the object at ``position`` (nearest node); raises
    ``ValueError`` if none does."""
    x, y = np.asarray(position, dtype=float).reshape(2).tolist()
    return _loosest_hold(_flow_table(library), x, y)


def _loosest_hold(table: _FlowTable, x: float, y: float) -> int:
    """:func:`start_action` at (x, y), m, from the library's flow table."""
    l_start = int(_start_action_at(table.start_actions, x, y, table.geometry))
    if l_start < 0:
        raise ValueError(f"position {[x, y]} m is not caged under any map")
    return l_start


def start_actions(library: EnergyMapLibrary, positions: ArrayLike) -> NDArray[np.int64]:
    """:func:`start_action` for positions (N, 2), m: −1 where no map cages (or off the grid)."""
    p = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 2)
    t = _flow_table(library)
    out = np.empty(p.shape[0], dtype=np.int64)
    _start_actions_kernel(t.start_actions, p, t.geometry, out)
    return out


class NormalStream:
    """Standard normals for N independent generators, drawn in blocks, taken row by row.

    Every (env, step) takes one row of 2 normals per draw, whatever the noise level, so the
    sequence of draws on a generator depends only on how many rows it has served: N single
    envs (N = 1 each) and one vector env (N) produce the same numbers from the same seeds.
    """

    def __init__(self, rngs: Sequence[np.random.Generator], block: int = NOISE_BLOCK) -> None:
        self.rngs = list(rngs)
        self.block = int(block)
        self.buffer = np.zeros((len(self.rngs), self.block, 2))
        self.pointer = np.full(len(self.rngs), self.block, dtype=np.int64)

    def set_rng(self, index: int, rng: np.random.Generator) -> None:
        """Replace generator ``index`` (a reseed) and discard its buffered numbers."""
        if rng is not self.rngs[index]:
            self.rngs[index] = rng
            self.pointer[index] = self.block

    def take_one(self, k: int) -> NDArray[np.float64]:
        """The next row (2,) of generator ``k`` (the single env's case: the same state machine
        as :meth:`take`, without index arrays)."""
        i = int(self.pointer[k])
        if i >= self.block:
            self.buffer[k] = self.rngs[k].standard_normal((self.block, 2))
            i = 0
        self.pointer[k] = i + 1
        return self.buffer[k, i]

    def take(self, index: NDArray[np.int64]) -> NDArray[np.float64]:
        """One row (len(index), 2) for each listed generator."""
        if index.size == 1:
            return self.take_one(int(index[0]))[None]
        stale = index[self.pointer[index] >= self.block]
        for k in stale.tolist():
            self.buffer[k] = self.rngs[k].standard_normal((self.block, 2))
            self.pointer[k] = 0
        rows = self.buffer[index, self.pointer[index]]
        self.pointer[index] += 1
        return rows


class NormalPairs:
    """One generator's standard normals, two at a time, as Python floats: the numbers
    ``NormalStream([rng])`` serves row by row (blocks of ``block`` rows of
    ``rng.standard_normal((block, 2))``), for the single object's hot path, which would
    otherwise index an array and convert the row on every draw."""

    def __init__(self, rng: np.random.Generator, block: int = NOISE_BLOCK) -> None:
        self.rng = rng
        self.block = int(block)
        self._rows: list[list[float]] = []
        self._next = self.block

    def set_rng(self, rng: np.random.Generator) -> None:
        """Replace the generator (a reseed) and discard the buffered numbers."""
        if rng is not self.rng:
            self.rng = rng
            self._next = self.block

    def take(self) -> list[float]:
        """The next row [z0, z1] (do not modify it)."""
        i = self._next
        if i >= self.block:
            self._rows = self.rng.standard_normal((self.block, 2)).tolist()
            i = 0
        self._next = i + 1
        return self._rows[i]


class EnergyFlowDynamics:
    """The simulator backend: one object moved by :func:`flow_step`, observed with noise.

    Usable on its own (hardware emulator, evaluation harness): ``reset(position, rng)`` then
    ``apply(action)`` / ``observe()``. ``position``, ``caged`` and ``actuation`` are the true
    state; ``action`` is the last command.
    """

    def __init__(self, library: EnergyMapLibrary, params: FlowParams = FlowParams()) -> None:
        self.library = library
        self.params = params
        # The true centre as two floats (m): the hot path works on floats, ``position`` makes
        # the array when asked.
        self._x = self._y = math.nan
        self.caged = False
        self.action = -1
        self._actuation = (math.nan, math.nan)
        self._stream: NormalPairs | None = None
        self._plan = FlowPlan.build(library, params, params.process_noise)
        self._kernel_args = tuple(self._plan.kernel_args)  # plain tuple: the per-step call
        self._ramping = self._plan.values.size >= 2
        self._max_change = float(self._plan.phys[_RATE] * self._plan.phys[_PERIOD])
        self._pairs = library.actuations.tolist()
        self._n_maps = library.n_maps
        # Observation clip bounds and noise level as floats: the single object's hot path.
        (self._x0, self._x1), (self._y0, self._y1) = library.bounds
        self._sigma_obs = float(params.observation_noise)
        self._period = float(params.control_period)
        self._last: Observation | None = None
        self._time = 0.0

    @property
    def control_period(self) -> float:
        """Duration of one action, s."""
        return self.params.control_period

    @property
    def actuation(self) -> NDArray[np.float64]:
        """The hand's actuation (a_left, a_right) now: where the servos have got to."""
        return np.array(self._actuation)

    @property
    def position(self) -> NDArray[np.float64]:
        """The object's true centre, m, shape (2,) (a new array on every access)."""
        return np.array([self._x, self._y])

    @position.setter
    def position(self, value: ArrayLike) -> None:
        self._x, self._y = (float(v) for v in np.asarray(value, dtype=float).reshape(2))

    @property
    def true_position(self) -> NDArray[np.float64]:
        """The object's true centre, m (:attr:`position`)."""
        return self.position

    def reset(self, position: ArrayLike, rng: np.random.Generator) -> Observation:
        """Place the object at ``position`` (m), held by the loosest caging actuation."""
        p = np.asarray(position, dtype=float)
        x, y = p.tolist() if p.shape == (2,) else (math.nan, math.nan)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"position must be a finite (2,) array in m, got {position!r}")
        self.action = _loosest_hold(self._plan.table, x, y)
        self._actuation = tuple(self._pairs[self.action])
        self._x, self._y = x, y
        self.caged = True
        self._time = 0.0
        if self._stream is None:
            self._stream = NormalPairs(rng)
        else:
            self._stream.set_rng(rng)
        return self._observe()

    def apply(self, action: int) -> Observation:
        """Command map ``action`` for one control period: the servos ramp toward its pair and
        the object follows the changing landscape (a dropped object stays dropped)."""
        if self._stream is None:
            raise RuntimeError("call reset() before apply()")
        if not ((type(action) is int or isinstance(action, np.integer))
                and 0 <= action < self._n_maps):
            raise ValueError(f"action must be an integer in [0, {self.library.n_maps}), "
                             f"got {action!r}")
        z0, z1 = self._stream.take()
        self.action = action = int(action)
        al, ar = self._actuation
        if self.caged:
            self._x, self._y, held, el, er = _flow_object(*self._kernel_args, action, self._x,
                                                          self._y, al, ar, z0, z1)
            self.caged = bool(held)
        elif self._ramping:  # nothing to push, but the servos still move
            tl, tr = self._pairs[action]
            el, er = _ramp(al, tl, self._max_change), _ramp(ar, tr, self._max_change)
        if not self._ramping:  # the commanded pair holds at once
            el, er = self._pairs[action]
        self._actuation = (el, er)
        self._time += self._period
        return self._observe()

    def _observe(self) -> Observation:
        assert self._stream is not None
        zx, zy = self._stream.take()
        # observe_positions for one object, in floats (the same operations, the same numbers;
        # comparisons rather than min/max calls, which cost more than the arithmetic).
        x = self._x + self._sigma_obs * zx
        x = self._x0 if x < self._x0 else self._x1 if x > self._x1 else x
        y = self._y + self._sigma_obs * zy
        y = self._y0 if y < self._y0 else self._y1 if y > self._y1 else y
        # Positional: a named tuple's keywords cost a dict per step.
        self._last = Observation(np.array([x, y]), self.caged, True, self._time)
        return self._last

    def observe(self) -> Observation:
        """The latest observation (observing again does not draw new noise)."""
        if self._last is None:
            raise RuntimeError("call reset() before observe()")
        return self._last

    def close(self) -> None:
        """Nothing to release in simulation."""


# ---------------------------------------------------------------------------- backends
SIM_BACKEND = "sim"
"""The energy-flow simulator's backend name (:class:`EnergyFlowDynamics`)."""

BACKENDS: dict[str, str | Callable[..., Dynamics]] = {
    "mujoco": "t42_env.twin.backend:make_mujoco_dynamics",
}
"""Non-simulated backends, ``name → factory`` or ``name → "module:factory"`` (imported only
when asked for). The factory is called as ``factory(library=..., params=..., **backend_kwargs)``
with the env's :class:`FlowParams` (control period, noise, ramp, …: everything the env knows
about the world's dynamics) and returns an object satisfying :class:`Dynamics`; it applies the
fields its world has and refuses the others set away from their defaults
(:func:`refuse_unused_fields`). A package that provides a backend adds it with
:func:`register_backend` when it is imported (the physics names no package above it)."""


def register_backend(name: str, factory: str | Callable[..., Dynamics]) -> None:
    """Make ``backend=name`` build its dynamics with ``factory`` (a callable, or the
    ``"module:attr"`` path of one, imported lazily). Registering a name again replaces it."""
    if not (isinstance(name, str) and name) or name == SIM_BACKEND:
        raise ValueError(f"a backend name must be a non-empty string other than "
                         f"{SIM_BACKEND!r}, got {name!r}")
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise ValueError(f"factory must be a callable or a 'module:attr' path, got {factory!r}")
    BACKENDS[name] = factory



def refuse_unused_fields(params: FlowParams, backend: str, used: Collection[str],
                         why: str) -> None:
    """A ``ValueError`` if a :class:`FlowParams` field other than ``used`` is set away from its
    default: ``backend`` cannot apply it (``why``), and a setting that silently did nothing
    would mislead (the defaults pass: they describe the simulator, not a demand)."""
    default = FlowParams()
    unused = [f"{f.name}={getattr(params, f.name)!r}" for f in fields(FlowParams)
              if f.name not in used and getattr(params, f.name) != getattr(default, f.name)]
    if unused:
        raise ValueError(f"backend {backend!r} cannot apply {', '.join(unused)}: {why} (it "
                         f"takes {', '.join(sorted(used))} from the env)")


def make_dynamics(
    backend: str,
    library: EnergyMapLibrary,
    params: FlowParams,
    **backend_kwargs: Any,
) -> Dynamics:
    """Build backend ``backend``: ``"sim"`` → :class:`EnergyFlowDynamics`, else from
    :data:`BACKENDS` (lazily imported)."""
    if backend == SIM_BACKEND:
        if backend_kwargs:
            raise ValueError(f"backend 'sim' takes no extra arguments, got "
                             f"{sorted(backend_kwargs)}")
        return EnergyFlowDynamics(library, params)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {[SIM_BACKEND, *sorted(BACKENDS)]}, got "
                         f"{backend!r} (a backend from another package is registered when it "
                         "is imported)")
    entry = BACKENDS[backend]
    if isinstance(entry, str):
        module_name, _, attr = entry.partition(":")
        factory: Callable[..., Dynamics] = getattr(importlib.import_module(module_name), attr)
    else:
        factory = entry
    dyn = factory(library=library, params=params, **backend_kwargs)
    if not isinstance(dyn, Dynamics):
        raise TypeError(f"backend {backend!r} returned {type(dyn).__name__}, not a Dynamics")
    return dyn
