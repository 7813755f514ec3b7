"""Dynamics backends: what happens to the object when the hand applies an action.

The environment talks to its backend only through :class:`Dynamics`, so the energy-flow
simulator (:class:`EnergyFlowDynamics`, ``backend="sim"``) and the real hand (``"hardware"``,
resolved lazily through :data:`BACKENDS`) are interchangeable.

The simulator's physics lives in one batched function, :func:`flow_step`: the single env, the
vector env, the graph's flow edges and the hardware emulator all move objects with it.

Physics of one control period (quasi-static, DESIGN §6). Commanding actuation l makes the
fingers push the object with the net force γ_l = −∇M_l (N). The object slides on its support
plane, resisted by Coulomb friction f (N), overdamped (no inertia at these speeds), so

    v = μ · max(|γ| − f, 0) · γ/|γ|,   capped at |v| ≤ v_max,

with mobility μ (m/(N·s)). Below the friction threshold (|γ| ≤ f) the object does not move at
all. The flow is integrated with the explicit midpoint rule over ``n_substeps`` equal sub-steps
of at most ``max_substep`` (m) of travel each (default half a map cell), so no sub-step jumps
over a cell of the interpolated field; a sub-step in which the object reaches the palm is split
at the contact. The object is *dropped* the moment its centre leaves the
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
import math
import numbers
import warnings
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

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
        if self.max_substep is not None and not (
            _is_real(self.max_substep) and math.isfinite(self.max_substep) and self.max_substep > 0
        ):
            raise ValueError(f"max_substep must be a positive length (m) or None, "
                             f"got {self.max_substep!r}")

    def n_substeps(self, library: EnergyMapLibrary) -> int:
        """Sub-steps per control period: travel at v_max split into pieces ≤ max_substep
        (``ValueError`` above :data:`MAX_SUBSTEPS`: one action would take minutes)."""
        h = self.max_substep if self.max_substep is not None else 0.5 * library.grid_spacing
        n = max(1, math.ceil(self.max_speed * self.control_period / h - 1e-9))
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

    grad: NDArray[np.float64]  # (L, nx, ny, 2) γ, N; 0 where not caged (weight 0 there anyway)
    caged: NDArray[np.bool_]  # (L, nx, ny)
    wall: NDArray[np.bool_]  # (nx, ny) the object cannot be there: palm or an open finger
    geometry: NDArray[np.float64]  # x0, y0, x1, y1, dx, dy, palm wall y = R (m)
    low: NDArray[np.float64]  # (x0, y0), m
    high: NDArray[np.float64]  # (x1, y1), m
    start_actions: NDArray[np.int64]  # (nx, ny) loosest caging map per node, −1 if none
    caged_nodes: NDArray[np.int64]  # flat indices of the nodes caged under ≥ 1 map


_TABLES: weakref.WeakKeyDictionary[EnergyMapLibrary, _FlowTable] = weakref.WeakKeyDictionary()


def _flow_table(library: EnergyMapLibrary) -> _FlowTable:
    table = _TABLES.get(library)
    if table is None:
        caged = np.ascontiguousarray(library.caged, dtype=np.bool_)
        # Uncaged nodes get weight 0 in the interpolation, so their value is irrelevant: 0 keeps
        # the kernel free of NaN tests.
        g = np.where(caged[:, None], np.nan_to_num(library.gradient), 0.0)
        grad = np.ascontiguousarray(np.moveaxis(g, 1, -1))
        (x0, x1), (y0, y1) = library.bounds
        dx = float(library.xs[1] - library.xs[0])
        dy = float(library.ys[1] - library.ys[0])
        # The loosest hold: smallest a_left + a_right among the caging maps, then lowest index.
        total = np.where(caged, library.actuations.sum(axis=1)[:, None, None], np.inf)
        start = np.where(caged.any(axis=0), np.argmin(total, axis=0), -1).astype(np.int64)
        # Palm wall at y = R; never below the grid's first row (which is R up to rounding).
        geometry = np.array([x0, y0, x1, y1, dx, dy, max(library.object_radius, y0)])
        wall = np.ascontiguousarray(~library.feasible)
        table = _FlowTable(grad, caged, wall, geometry, geometry[0:2].copy(),
                           geometry[2:4].copy(), start, np.flatnonzero(caged.any(axis=0).ravel()))
        _TABLES[library] = table
    return table


@njit(cache=True)
def _held(caged, m, x, y, geo):
    """Inside the grid and the nearest node is caged under map m (as EnergyMapLibrary.is_caged)."""
    if not (geo[0] <= x <= geo[2] and geo[1] <= y <= geo[3]):
        return False
    # np.rint rounds half to even, exactly as the library's nearest-node look-up.
    i = min(max(int(np.rint((x - geo[0]) / geo[4])), 0), caged.shape[1] - 1)
    j = min(max(int(np.rint((y - geo[1]) / geo[5])), 0), caged.shape[2] - 1)
    return caged[m, i, j]


@njit(cache=True)
def _walled(wall, x, y, geo):
    """Inside the grid and the nearest node is a wall: a place the object cannot be because the
    palm or a finger at its open joint limit is there (EnergyMapLibrary.feasible is False)."""
    if not (geo[0] <= x <= geo[2] and geo[1] <= y <= geo[3]):
        return False
    i = min(max(int(np.rint((x - geo[0]) / geo[4])), 0), wall.shape[0] - 1)
    j = min(max(int(np.rint((y - geo[1]) / geo[5])), 0), wall.shape[1] - 1)
    return wall[i, j]


@njit(cache=True)
def _slide(caged, wall, m, x, y, h, geo, vx, vy):
    """The object is pushed into a wall: keep the velocity component that the wall allows
    (the larger one first), or stay where it is. Returns the new (x, y)."""
    palm = geo[6]
    for first_x in (abs(vx) >= abs(vy), abs(vx) < abs(vy)):
        xn = x + h * vx if first_x else x
        yn = y if first_x else max(y + h * vy, palm)
        if _held(caged, m, xn, yn, geo) and not _walled(wall, xn, yn, geo):
            return xn, yn
    return x, y


@njit(cache=True)
def _velocity(grad, caged, m, x, y, geo, mobility, vmax, friction):
    """Object velocity (m/s) at (x, y) under map m: bilinear γ (uncaged corners skipped, weights
    renormalised, as EnergyMapLibrary.gamma), the palm's reaction, Coulomb friction, speed cap."""
    fx = (x - geo[0]) / geo[4]
    fy = (y - geo[1]) / geo[5]
    i0 = min(max(math.floor(fx), 0), caged.shape[1] - 2)
    j0 = min(max(math.floor(fy), 0), caged.shape[2] - 2)
    tx = fx - i0
    ty = fy - j0
    sx = 0.0
    sy = 0.0
    ws = 0.0
    for di in range(2):
        wx = tx if di == 1 else 1.0 - tx
        for dj in range(2):
            if caged[m, i0 + di, j0 + dj]:
                w = wx * (ty if dj == 1 else 1.0 - ty)
                sx += w * grad[m, i0 + di, j0 + dj, 0]
                sy += w * grad[m, i0 + di, j0 + dj, 1]
                ws += w
    if ws <= 1e-12:
        return 0.0, 0.0
    sx /= ws
    sy /= ws
    if y <= geo[6] and sy < 0.0:
        sy = 0.0  # touching the palm: its reaction cancels the push into it; the object slides
    g = math.hypot(sx, sy)
    if g <= friction:
        return 0.0, 0.0
    speed = min(mobility * (g - friction), vmax)
    return speed * sx / g, speed * sy / g


@njit(cache=True)
def _midpoint(grad, caged, m, x, y, h, geo, mobility, vmax, friction, vx, vy):
    """One explicit-midpoint step of length h (s) from (x, y), whose velocity is (vx, vy);
    positions projected onto the palm wall. Returns (x, y, still held)."""
    xm = x + 0.5 * h * vx
    ym = max(y + 0.5 * h * vy, geo[6])  # the palm is a wall: centre y ≥ R
    if not _held(caged, m, xm, ym, geo):
        return xm, ym, False
    vx, vy = _velocity(grad, caged, m, xm, ym, geo, mobility, vmax, friction)
    x += h * vx
    y = max(y + h * vy, geo[6])
    return x, y, _held(caged, m, x, y, geo)


@njit(cache=True)
def _flow_object(grad, caged, wall, geo, phys, n_sub, m, xs, ys, z0, z1):
    """Integrate one object from (xs, ys) under map m for one control period; (z0, z1) are its
    standard-normal process-noise draws. ``phys`` = (dt, μ, v_max, f, process noise).
    Returns (x, y, still held)."""
    dt, mobility, vmax, friction, sigma = phys[0], phys[1], phys[2], phys[3], phys[4]
    palm = geo[6]
    x = xs
    y = ys
    ok = _held(caged, m, x, y, geo)
    if not ok:
        return x, y, ok
    for _ in range(n_sub):
        vx, vy = _velocity(grad, caged, m, x, y, geo, mobility, vmax, friction)
        if vx == 0.0 and vy == 0.0:
            break  # the field is static: an object at rest stays at rest
        h = dt
        if vy < 0.0 and y > palm and y + dt * vy < palm:
            # It lands on the palm within this sub-step: fly straight to the contact
            # (an event, not an overshoot clipped back), then go on along the palm.
            tau = (y - palm) / -vy
            x += tau * vx
            y = palm
            ok = _held(caged, m, x, y, geo)
            if not ok:
                break
            h = dt - tau
            vx, vy = _velocity(grad, caged, m, x, y, geo, mobility, vmax, friction)
            if vx == 0.0 and vy == 0.0:
                break
        xn, yn, ok = _midpoint(grad, caged, m, x, y, h, geo, mobility, vmax, friction, vx, vy)
        if not ok and _walled(wall, xn, yn, geo):
            # Pressed against the palm or an open finger: not an escape. The wall's
            # reaction cancels the push into it; the object slides along it or stays.
            ok = True
            xn, yn = _slide(caged, wall, m, x, y, h, geo, vx, vy)
            if xn == x and yn == y:
                break
        x, y = xn, yn
        if not ok:
            break
    if ok and sigma > 0.0:
        travel = math.hypot(x - xs, y - ys)
        xn = x + sigma * travel * z0
        yn = max(y + sigma * travel * z1, palm)
        if not _walled(wall, xn, yn, geo):  # noise does not push through a wall
            x, y = xn, yn
            ok = _held(caged, m, x, y, geo)
    return x, y, ok


@njit(cache=True)
def _flow_kernel(grad, caged, wall, geo, phys, n_sub, pos, actions, noise, out, held):
    """:func:`_flow_object` for each of N objects."""
    for k in range(pos.shape[0]):
        x, y, ok = _flow_object(grad, caged, wall, geo, phys, n_sub, actions[k], pos[k, 0],
                                pos[k, 1], noise[k, 0], noise[k, 1])
        out[k, 0] = x
        out[k, 1] = y
        held[k] = ok


def flow_step(
    library: EnergyMapLibrary,
    positions: ArrayLike,
    actions: ArrayLike,
    params: FlowParams = FlowParams(),
    rng: np.random.Generator | ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Move N objects for one control period, each under its own map. Batched core physics.

    ``positions`` (N, 2) m, ``actions`` (N,) map indices. ``rng``: a Generator to draw the
    process noise from, an (N, 2) array of standard normals to use instead (so callers control
    the order of draws), or ``None`` for no process noise. An object that is not caged at its
    start counts as dropped and does not move. Returns the new positions (N, 2), m (for a
    dropped object, where it left the cage) and ``caged`` (N,) bool (False = dropped).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or not np.all(np.isfinite(pos)):
        raise ValueError(f"positions must be a finite (N, 2) array in m, got shape {pos.shape}")
    act = np.asarray(actions)
    if act.shape != (pos.shape[0],) or not np.issubdtype(act.dtype, np.integer):
        raise ValueError(f"actions must be an integer array of shape ({pos.shape[0]},), "
                         f"got {act.dtype} {act.shape}")
    if act.size and (act.min() < 0 or act.max() >= library.n_maps):
        raise ValueError(f"actions must lie in [0, {library.n_maps}), got {act.tolist()}")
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
    return FlowPlan.build(library, params, sigma).run(
        np.ascontiguousarray(pos), act.astype(np.int64), np.ascontiguousarray(noise))


@dataclass(frozen=True)
class FlowPlan:
    """Everything :func:`flow_step` derives from (library, params): built once by the envs."""

    table: _FlowTable
    n_substeps: int
    phys: NDArray[np.float64]  # dt (s), μ, v_max, f, process noise

    @classmethod
    def build(cls, library: EnergyMapLibrary, params: FlowParams, sigma: float) -> FlowPlan:
        """The plan for ``library``, ``params`` and process-noise level ``sigma``."""
        n_sub = params.n_substeps(library)
        phys = np.array([params.control_period / n_sub, params.mobility, params.max_speed,
                         params.friction_force, sigma])
        return cls(_flow_table(library), n_sub, phys)

    def run(
        self, pos: NDArray[np.float64], act: NDArray[np.int64], noise: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """:func:`flow_step` without input checks (the envs validate once, then call this):
        C-contiguous float64 (N, 2) ``pos`` and ``noise``, int64 (N,) ``act``."""
        out = np.empty_like(pos)
        held = np.empty(pos.shape[0], dtype=np.bool_)
        t = self.table
        _flow_kernel(t.grad, t.caged, t.wall, t.geometry, self.phys, self.n_substeps, pos, act,
                     noise, out, held)
        return out, held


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
    x, y = (float(v) for v in np.asarray(position, dtype=float).reshape(2))
    t = _flow_table(library)
    x0, y0, x1, y1, dx, dy = t.geometry[:6].tolist()
    l_start = -1
    if x0 <= x <= x1 and y0 <= y <= y1:
        i = min(max(int(np.rint((x - x0) / dx)), 0), t.start_actions.shape[0] - 1)
        j = min(max(int(np.rint((y - y0) / dy)), 0), t.start_actions.shape[1] - 1)
        l_start = int(t.start_actions[i, j])
    if l_start < 0:
        raise ValueError(f"position {[x, y]} m is not caged under any map")
    return l_start


def caged_nodes(library: EnergyMapLibrary) -> NDArray[np.int64]:
    """Flat indices (into (nx, ny)) of the grid nodes caged under at least one map."""
    return _flow_table(library).caged_nodes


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


class EnergyFlowDynamics:
    """The simulator backend: one object moved by :func:`flow_step`, observed with noise.

    Usable on its own (hardware emulator, evaluation harness): ``reset(position, rng)`` then
    ``apply(action)`` / ``observe()``. ``position`` and ``caged`` are the true state.
    """

    def __init__(self, library: EnergyMapLibrary, params: FlowParams = FlowParams()) -> None:
        self.library = library
        self.params = params
        self.position = np.full(2, np.nan)
        self.caged = False
        self.action = -1
        self._stream: NormalStream | None = None
        self._plan = FlowPlan.build(library, params, params.process_noise)
        t = self._plan.table
        self._kernel_args = (t.grad, t.caged, t.wall, t.geometry, self._plan.phys,
                             self._plan.n_substeps)
        self._n_maps = library.n_maps
        # Observation clip bounds and noise level as floats: the single object's hot path.
        (self._x0, self._x1), (self._y0, self._y1) = library.bounds
        self._sigma_obs = float(params.observation_noise)
        self._last: Observation | None = None
        self._time = 0.0

    @property
    def control_period(self) -> float:
        """Duration of one action, s."""
        return self.params.control_period

    def reset(self, position: ArrayLike, rng: np.random.Generator) -> Observation:
        """Place the object at ``position`` (m), held by the loosest caging actuation."""
        p = np.asarray(position, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position must be a finite (2,) array in m, got {position!r}")
        self.action = start_action(self.library, p)
        self.position = p.copy()
        self.caged = True
        self._time = 0.0
        if self._stream is None:
            self._stream = NormalStream([rng])
        else:
            self._stream.set_rng(0, rng)
        return self._observe()

    def apply(self, action: int) -> Observation:
        """Command map ``action`` for one control period (a dropped object stays dropped)."""
        if self._stream is None:
            raise RuntimeError("call reset() before apply()")
        if not ((type(action) is int or isinstance(action, np.integer))
                and 0 <= action < self._n_maps):
            raise ValueError(f"action must be an integer in [0, {self.library.n_maps}), "
                             f"got {action!r}")
        z0, z1 = self._stream.take_one(0).tolist()
        self.action = int(action)
        if self.caged:
            px, py = self.position.tolist()
            x, y, held = _flow_object(*self._kernel_args, self.action, px, py, z0, z1)
            self.position = np.array([x, y])
            self.caged = bool(held)
        self._time += self.params.control_period
        return self._observe()

    def _observe(self) -> Observation:
        assert self._stream is not None
        zx, zy = self._stream.take_one(0).tolist()
        px, py = self.position.tolist()
        # observe_positions for one object, in floats (the same operations, the same numbers).
        x = min(max(px + self._sigma_obs * zx, self._x0), self._x1)
        y = min(max(py + self._sigma_obs * zy, self._y0), self._y1)
        self._last = Observation(position=np.array([x, y]), caged=self.caged, valid=True,
                                 timestamp=self._time)
        return self._last

    def observe(self) -> Observation:
        """The latest observation (observing again does not draw new noise)."""
        if self._last is None:
            raise RuntimeError("call reset() before observe()")
        return self._last

    def close(self) -> None:
        """Nothing to release in simulation."""


# ---------------------------------------------------------------------------- backends
BACKENDS: dict[str, str] = {
    "hardware": "hardware.backend:make_hardware_dynamics",
    "mujoco": "t42_env.twin.backend:make_mujoco_dynamics",
}
"""Non-simulated backends, ``name → "module:factory"``, imported only when asked for. The
factory is called as ``factory(library=..., control_period=..., **backend_kwargs)`` and returns
an object satisfying :class:`Dynamics`."""

SIM_BACKEND = "sim"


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
        raise ValueError(f"backend must be one of {[SIM_BACKEND, *BACKENDS]}, got {backend!r}")
    module_name, _, attr = BACKENDS[backend].partition(":")
    factory: Callable[..., Dynamics] = getattr(importlib.import_module(module_name), attr)
    dyn = factory(library=library, control_period=params.control_period, **backend_kwargs)
    if not isinstance(dyn, Dynamics):
        raise TypeError(f"backend {backend!r} returned {type(dyn).__name__}, not a Dynamics")
    return dyn
