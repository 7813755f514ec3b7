"""Small synthetic energy-map libraries with closed-form flows, shared by the env tests."""

from __future__ import annotations

import functools

import numpy as np

from t42_env import EnergyMapLibrary, HandParams, actuation_pairs, testing

SPACING = 0.001
"""Grid spacing of the synthetic libraries, m."""
XS = np.round(np.arange(-30, 31) * SPACING, 12)
RADIUS = 0.010
"""Object radius of the synthetic libraries, m: the palm wall (centre y ≥ R) is the grid bottom."""
YS = np.round(RADIUS + np.arange(0, 61) * SPACING, 12)
CENTRE = np.array([0.0, 0.040])
"""Centre of the caged disk, m."""
CAGE_RADIUS = 0.025
"""m."""
STIFFNESS = 1000.0
"""k of the bowls, N/m: γ = −k (p − c_l), 10 N at 1 cm."""


def bowl_centres(n: int = 100) -> np.ndarray:
    """Minimum c_l (m) of bowl l: a 10 × 10 lattice inside the cage (±12 mm about CENTRE)."""
    side = round(np.sqrt(n))
    u = np.linspace(-0.012, 0.012, side)
    cx, cy = np.meshgrid(u, u, indexing="ij")
    return CENTRE + np.stack([cx.ravel(), cy.ravel()], axis=-1)


def bowl_library(stiffness: float = STIFFNESS) -> EnergyMapLibrary:
    """Map l: E = ½k|p − c_l|², caged inside the disk |p − CENTRE| ≤ CAGE_RADIUS."""
    return testing.bowl_library(bowl_centres(), xs=XS, ys=YS, actuations=actuation_pairs(),
                                stiffness=stiffness, cage=(tuple(CENTRE), CAGE_RADIUS),
                                object_radius=RADIUS)


def uniform_library(
    force_x: float, *, force_y: float = 0.0, cage_everywhere: bool = True
) -> EnergyMapLibrary:
    """Every map: E = −F·p, so γ = (F_x, F_y) N everywhere; caged on the whole grid (or, with
    ``cage_everywhere=False``, only for x ≤ 10 mm, so a rightward push drops the object)."""

    def field(idx, X, Y):
        energy = np.broadcast_to(-force_x * X - force_y * Y, (idx.shape[0], *X.shape[1:]))
        caged = np.ones_like(energy, dtype=bool) if cage_everywhere else np.broadcast_to(
            X <= 0.010 + 1e-12, energy.shape)
        return energy, caged

    return EnergyMapLibrary.from_field(field, xs=XS, ys=YS, actuations=actuation_pairs(),
                                     object_radius=RADIUS)


@functools.lru_cache(maxsize=1)
def real_library() -> EnergyMapLibrary:
    """The physical 18 mm T42 library on its default 1 mm grid, loaded once per test process
    from the session cache (``$T42_CACHE_DIR``: conftest), where the first worker of the first
    session built it."""
    lib, _ = EnergyMapLibrary.cached(HandParams.t42(), 0.018)
    return lib


def lattice_tasks(library: EnergyMapLibrary, *, n: int = 12, seed: int = 1):
    """A seeded task set on the bowl world whose goals sit at bowl minima (reachable by
    construction): starts within 1 mm, goals within 0.5 mm of a lattice point, > 4 mm apart."""
    from agents.evaluation import TaskSet

    rng = np.random.default_rng(seed)
    c = bowl_centres()
    starts = c[rng.integers(100, size=n)] + rng.uniform(-0.001, 0.001, (n, 2))
    goals = c[rng.integers(100, size=n)] + rng.uniform(-0.0005, 0.0005, (n, 2))
    far = np.linalg.norm(goals - starts, axis=1) > 0.004
    return TaskSet(object_radius=library.object_radius, starts=starts[far], goals=goals[far],
                   seeds=np.arange(int(far.sum())), reachable=True, seed=seed)
