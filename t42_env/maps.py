"""The energy-map library: one energy map per actuation pair over a grid of object positions.

``EnergyMapLibrary`` holds, for an object of radius R, the maps M_l(x, y) (J, NaN where the
object is not caged under actuation l), the gradient fields γ_l = −∇M_l (N) and the
equilibrium finger configurations. It is built by :func:`t42_env.energy.compute_maps` and cached
on disk, keyed by a hash of every parameter that changes the result.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import numbers
import os
import sys
import time
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.actions import (
    DEFAULT_ACTUATION_VALUES,
    actuation_pairs,
    mirror_action,
    validate_actuation_values,
)
from t42_env.files import (
    array_checksum,
    atomic_write,
    exclusive_lock,
    file_id,
    sweep_stale_temporaries,
)
from t42_env.geometry import node_index
from t42_env.hand import HandParams
from t42_env.memory import check_memory
from t42_env.objects import Disk

MODEL_VERSION = "t42-energy-7"
"""Bumped whenever the energy model changes its numbers, so old cache files are not reused."""

DEFAULT_GRID_SPACING = 0.001
"""Map grid spacing, m (1 mm: the issue's resolution target)."""

# Peak RSS above a 5 mm build, 18 mm object, before the pads' carry joined the library: 152 B
# per map and node at 1 mm, 178 B at 0.5 mm; the carry and gripped arrays add 33 B.
BYTES_PER_MAP_CELL = 240
"""Peak memory of a library build per map and grid node, bytes, for the memory guard (the
stored arrays alone are 90 B: energy, γ, caged, two finger configurations, the carry and the
gripped flag)."""

_ARRAYS = ("xs", "ys", "actuations", "energy", "gradient", "caged", "q_left", "q_right",
           "finger_contact", "carry", "gripped")


def default_cache_dir() -> Path:
    """``$T42_CACHE_DIR`` if set, else the user's cache directory for ``t42``."""
    env = os.environ.get("T42_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("t42"))


def workspace_axes(
    hand: HandParams, object_radius: float, grid_spacing: float = DEFAULT_GRID_SPACING
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Grid axes (m) covering every position where the object can be caged.

    x spans [−w, w] with w = b + (L1 + L2)·sin(max(0, −q1_min)): a caged centre lies between
    the fingers, which open at most to their outward limit q1_min (w = b for fingers that never
    open past parallel).
    It is symmetric about 0 so that the mirror of a grid point is a grid point; y spans
    [R, L1 + L2] (the palm below, R being the disk's ``palm_height``; the fingertips' reach
    above).
    """
    disk = validate_radius(hand, object_radius)
    if not (np.isfinite(grid_spacing) and 1e-4 <= grid_spacing <= 0.01):
        raise ValueError(f"grid_spacing must be in [0.1 mm, 10 mm], got {grid_spacing} m")
    splay = max(0.0, -np.sin(hand.proximal_min_angle)) * hand.finger_length
    half = int(np.floor((hand.base_half_separation + splay) / grid_spacing + 1e-9))
    xs = np.arange(-half, half + 1) * grid_spacing
    y0 = disk.palm_height
    ny = int(np.floor((hand.finger_length - y0) / grid_spacing + 1e-9)) + 1
    ys = y0 + np.arange(ny) * grid_spacing
    return xs, ys


def library_memory(hand: HandParams, object_radius: float, grid_spacing: float,
                   n_maps: int) -> int:
    """Estimated peak memory (bytes) of building (or loading) the library of ``n_maps`` maps on
    this grid (m): :data:`BYTES_PER_MAP_CELL` per map and node."""
    xs, ys = workspace_axes(hand, object_radius, grid_spacing)
    return n_maps * xs.size * ys.size * BYTES_PER_MAP_CELL


def check_library_memory(hand: HandParams, object_radius: float, grid_spacing: float,
                         n_maps: int = len(DEFAULT_ACTUATION_VALUES) ** 2, *,
                         what: str | None = None, advice: str | None = None,
                         announce: Callable[[str], None] | None = None) -> int:
    """:func:`t42_env.memory.check_memory` for this library (:func:`library_memory`; default
    the 100 maps of the default value set): ``MemoryBudgetError`` before anything is allocated
    if the machine cannot afford it. ``what``/``advice``: the request in the caller's terms (a
    CLI names its flag)."""
    return check_memory(
        library_memory(hand, object_radius, grid_spacing, n_maps),
        what or f"an energy-map library on a {grid_spacing * 1e3:g} mm grid (grid_spacing "
                f"{grid_spacing:g} m)",
        advice=advice or "use a coarser grid (memory grows with 1/spacing²)", announce=announce)


def validate_radius(hand: HandParams, object_radius: float) -> Disk:
    """The object of radius R (m) as a :class:`~t42_env.objects.Disk`; ``ValueError`` unless
    0 < R < :meth:`HandParams.max_object_radius` (it fits between the fingers opened as far as
    they go, :meth:`Disk.fitting <t42_env.objects.Disk.fitting>`)."""
    return Disk.fitting(hand, object_radius)


def energy_gradient(
    energy: NDArray[np.float64], xs: NDArray[np.float64], ys: NDArray[np.float64]
) -> NDArray[np.float64]:
    """γ = −∇M on the grid, shape (..., 2, nx, ny), N.

    Central differences where both neighbours are defined (caged), one-sided where only one is,
    0 along an axis where neither is; NaN where M is NaN.
    """
    grad = np.empty((*energy.shape[:-2], 2, *energy.shape[-2:]))
    for axis, coords in ((-2, xs), (-1, ys)):
        h = coords[1] - coords[0]
        m = np.moveaxis(energy, axis, -1)
        fwd = np.full_like(m, np.nan)
        bwd = np.full_like(m, np.nan)
        fwd[..., :-1] = (m[..., 1:] - m[..., :-1]) / h
        bwd[..., 1:] = fwd[..., :-1]
        central = 0.5 * (fwd + bwd)
        d = np.where(np.isfinite(central), central, np.where(np.isfinite(fwd), fwd, bwd))
        d = np.where(np.isfinite(d), d, 0.0)
        d = np.where(np.isfinite(m), d, np.nan)
        grad[..., 0 if axis == -2 else 1, :, :] = -np.moveaxis(d, -1, axis)
    return grad


@dataclass(eq=False)
class EnergyMapLibrary:
    """Energy maps of one hand and one object, for every actuation pair.

    Attributes (SI): ``xs`` (nx,), ``ys`` (ny,) grid axes, m; ``actuations`` (L, 2);
    ``energy`` (L, nx, ny), J, NaN where not caged; ``gradient`` (L, 2, nx, ny), γ = −∇M, N;
    ``caged`` (L, nx, ny) bool; ``q_left``, ``q_right`` (L, nx, ny, 2) equilibrium joint angles,
    rad (NaN where the object cannot be placed) — never inside each other; ``finger_contact``
    (L, nx, ny) bool: the fingers touch each other there (their own equilibria would
    interpenetrate; the coupled equilibrium of :mod:`t42_env.contact` is stored); ``carry``
    (L, nx, ny, 2, 2), m per unit actuation: how the object moves with sticking pads when the
    actuation changes (column f: ∂centre/∂a_f; :mod:`t42_env.grip`), 0 where not ``gripped``
    (L, nx, ny) bool: both pads touch the object in a stable stuck grasp; ``hand``;
    ``object_radius``, m.
    """

    hand: HandParams
    object_radius: float
    xs: NDArray[np.float64]
    ys: NDArray[np.float64]
    actuations: NDArray[np.float64]
    energy: NDArray[np.float64]
    gradient: NDArray[np.float64]
    caged: NDArray[np.bool_]
    q_left: NDArray[np.float64]
    q_right: NDArray[np.float64]
    finger_contact: NDArray[np.bool_]
    carry: NDArray[np.float64]
    gripped: NDArray[np.bool_]
    build_seconds: float = 0.0

    def __post_init__(self) -> None:
        n_maps, nx, ny = self.energy.shape
        expect = {
            "xs": (nx,),
            "ys": (ny,),
            "actuations": (n_maps, 2),
            "gradient": (n_maps, 2, nx, ny),
            "caged": (n_maps, nx, ny),
            "q_left": (n_maps, nx, ny, 2),
            "q_right": (n_maps, nx, ny, 2),
            "finger_contact": (n_maps, nx, ny),
            "carry": (n_maps, nx, ny, 2, 2),
            "gripped": (n_maps, nx, ny),
        }
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, expected {shape}")
        self._x0, self._y0 = float(self.xs[0]), float(self.ys[0])
        self._dx = round(float(self.xs[1] - self.xs[0]), 12)
        self._dy = round(float(self.ys[1] - self.ys[0]), 12)

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(
        cls,
        hand: HandParams,
        object_radius: float,
        *,
        grid_spacing: float = DEFAULT_GRID_SPACING,
        actuation_values: ArrayLike = DEFAULT_ACTUATION_VALUES,
        progress: bool = False,
    ) -> EnergyMapLibrary:
        """Compute all maps for ``hand`` and an object of radius ``object_radius`` (m)."""
        from t42_env.energy import compute_maps
        from t42_env.grip import carry_maps

        object_radius, grid_spacing, values = normalize_inputs(object_radius, grid_spacing,
                                                               actuation_values)
        check_library_memory(hand, object_radius, grid_spacing, len(values) ** 2)
        xs, ys = workspace_axes(hand, object_radius, grid_spacing)
        t0 = time.perf_counter()
        result = compute_maps(hand, object_radius, xs, ys, values, progress=progress)
        if not result.caged.any():
            # It fits between the open fingers, but no actuation closes them around it.
            raise ValueError(f"the hand cages an object of radius {object_radius * 1e3:g} mm "
                             f"nowhere, under any of the {len(values) ** 2} actuations")
        grad = energy_gradient(result.energy, xs, ys)
        pairs = actuation_pairs(values)
        carry, gripped = carry_maps(hand, object_radius, xs, ys, pairs, result.caged,
                                    result.q_left, result.q_right)
        return cls(
            hand=hand,
            object_radius=object_radius,
            xs=xs,
            ys=ys,
            actuations=pairs,
            energy=result.energy,
            gradient=grad,
            caged=result.caged,
            q_left=result.q_left,
            q_right=result.q_right,
            finger_contact=result.finger_contact,
            carry=carry,
            gripped=gripped,
            build_seconds=time.perf_counter() - t0,
        )

    @classmethod
    def cached(
        cls,
        hand: HandParams,
        object_radius: float,
        *,
        grid_spacing: float = DEFAULT_GRID_SPACING,
        actuation_values: ArrayLike = DEFAULT_ACTUATION_VALUES,
        cache_dir: str | os.PathLike[str] | None = None,
        progress: bool = False,
    ) -> tuple[EnergyMapLibrary, bool]:
        """Load the library from the cache, or build and store it. Returns (library, cache_hit).

        A cache file that is truncated, corrupt or was written for other parameters is
        reported with a warning and rebuilt, never used. One process builds while others wait
        on a lock file next to the cache file, then load. A cache directory that cannot be
        written fails before the build (``OSError``); a build whose save fails is returned
        with a warning. Temporary files of dead writers are removed.
        """
        object_radius, grid_spacing, values = normalize_inputs(object_radius, grid_spacing,
                                                               actuation_values)
        validate_radius(hand, object_radius)
        # Refused before the cache is touched: no lock file, no load of a file this large.
        check_library_memory(hand, object_radius, grid_spacing, len(values) ** 2)
        key = cache_key(hand, object_radius, grid_spacing, values)
        if cache_dir is not None and not str(cache_dir).strip():
            raise ValueError(f"cache_dir must name a directory, got {cache_dir!r}")
        path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        file = path / f"maps-{key[:16]}.npz"
        sweep_stale_temporaries(path, "maps-*.npz")
        seen = file_id(file)
        lib = cls._load_cached(file, key)
        if lib is not None:
            return lib, True

        def waiting() -> None:
            if progress:
                print(f"waiting for another process to build {file} …", file=sys.stderr)

        with contextlib.ExitStack() as stack:
            try:
                stack.enter_context(exclusive_lock(file.with_suffix(".lock"), on_wait=waiting))
            except OSError as exc:
                # Named as the caller gave it: the argument, the variable, or the default.
                fix = ("pass cache_dir= a writable one" if cache_dir is not None
                       else "set T42_CACHE_DIR to a writable one")
                given = ("cache_dir" if cache_dir is not None else "T42_CACHE_DIR"
                         if os.environ.get("T42_CACHE_DIR") else "default")
                raise OSError(f"energy-map cache directory ({given}) {path} is not a "
                              f"writable directory ({exc.strerror or exc}); {fix}") from exc
            if file_id(file) != seen:  # another process built it while we waited
                lib = cls._load_cached(file, key)
                if lib is not None:
                    return lib, True
            lib = cls.build(hand, object_radius, grid_spacing=grid_spacing,
                            actuation_values=values, progress=progress)
            try:
                lib.save(file)
            except OSError as exc:
                warnings.warn(f"energy maps built but not cached: cannot write {file} ({exc})",
                              stacklevel=2)
        return lib, False

    @classmethod
    def _load_cached(cls, file: Path, key: str) -> EnergyMapLibrary | None:
        """The library in ``file``, or ``None`` (missing; unusable ones with a warning)."""
        if not file.exists():
            return None
        try:
            return cls.load(file, expected_key=key)
        except (ValueError, OSError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            warnings.warn(f"rebuilding energy maps: cache file {file} unusable ({exc})",
                          stacklevel=3)
            return None

    # ------------------------------------------------------------------ persistence
    @property
    def actuation_values(self) -> NDArray[np.float64]:
        """The per-finger value set the actuation pairs were formed from."""
        return np.unique(self.actuations[:, 0])

    @property
    def grid_spacing(self) -> float:
        """Map grid spacing, m."""
        return self._dx

    @property
    def key(self) -> str:
        """Hash of every parameter that determines the maps."""
        return cache_key(self.hand, self.object_radius, self._dx, self.actuation_values)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the library to ``path`` (``.npz``), atomically (:func:`t42_env.files.
        atomic_write`: nothing is left behind if writing fails or is interrupted)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "key": self.key,
            "model_version": MODEL_VERSION,
            "hand": dataclasses.asdict(self.hand),
            "object_radius": self.object_radius,
            "build_seconds": self.build_seconds,
            "checksum": self._checksum(),
        }
        with atomic_write(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), **{k: getattr(self, k) for k in _ARRAYS})
        return path

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], *, expected_key: str | None = None
    ) -> EnergyMapLibrary:
        """Read a library written by :meth:`save`; raises ``ValueError`` if it is corrupt or (with
        ``expected_key``) was built for other parameters."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no energy-map library at {path}")
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("meta", *_ARRAYS) if k not in data.files]
            if missing:
                raise ValueError(f"{path} lacks arrays {missing}")
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in _ARRAYS}
        if meta.get("model_version") != MODEL_VERSION:
            raise ValueError(f"{path} was built by model {meta.get('model_version')!r}")
        if expected_key is not None and meta.get("key") != expected_key:
            raise ValueError(f"{path} was built for other parameters")
        lib = cls(
            hand=HandParams(**meta["hand"]),
            object_radius=float(meta["object_radius"]),
            build_seconds=float(meta.get("build_seconds", 0.0)),
            **arrays,
        )
        if lib._checksum() != meta.get("checksum") or lib.key != meta.get("key"):
            raise ValueError(f"{path} fails its checksum")
        return lib

    def _checksum(self) -> str:
        return array_checksum(*(getattr(self, k) for k in _ARRAYS))

    # ------------------------------------------------------------------ queries
    @property
    def n_maps(self) -> int:
        """Number of maps (actuation pairs)."""
        return int(self.energy.shape[0])

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((x_min, x_max), (y_min, y_max)) of the grid, m."""
        return (float(self.xs[0]), float(self.xs[-1])), (float(self.ys[0]), float(self.ys[-1]))

    @property
    def feasible(self) -> NDArray[np.bool_]:
        """(nx, ny): the object can physically be there (it overlaps neither the palm nor an open
        finger). The same for every map.

        Two different boundaries end the caged region, and dynamics must tell them apart: where
        a position is *infeasible* the object is pressed against a wall (the palm, or a finger at
        its open joint limit) and stays; where it is feasible but not caged, the object escapes.
        """
        return np.isfinite(self.q_left[0, ..., 0]) & np.isfinite(self.q_right[0, ..., 0])

    def is_feasible(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether the object can be at ``xy`` (..., 2), m (nearest node; see :attr:`feasible`)."""
        _, p = self._check_inputs(0, xy)
        i, j = self.node_index(p)
        return self.feasible[i, j]

    @property
    def caged_any(self) -> NDArray[np.bool_]:
        """(nx, ny): caged under at least one actuation."""
        return self.caged.any(axis=0)

    @cached_property
    def caged_nodes(self) -> NDArray[np.int64]:
        """Flat indices (into (nx, ny)) of the nodes of :attr:`caged_any`, computed once (the
        envs draw starts from them at every reset)."""
        return np.flatnonzero(self.caged_any.ravel())

    def contains(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether positions (..., 2), m, lie inside the grid."""
        p = np.asarray(xy, dtype=float)
        (x0, x1), (y0, y1) = self.bounds
        return (p[..., 0] >= x0) & (p[..., 0] <= x1) & (p[..., 1] >= y0) & (p[..., 1] <= y1)

    def _check_inputs(self, l: ArrayLike, xy: ArrayLike) -> tuple[NDArray, NDArray]:
        p = np.asarray(xy, dtype=float)
        if p.shape[-1:] != (2,):
            raise ValueError(f"positions must have a trailing dimension of 2, got {p.shape}")
        inside = self.contains(p)
        if not np.all(inside):
            (x0, x1), (y0, y1) = self.bounds
            bad = p[~inside].reshape(-1, 2)[0]
            raise ValueError(
                f"position {bad.tolist()} m is outside the map grid x ∈ [{x0:.4f}, {x1:.4f}], "
                f"y ∈ [{y0:.4f}, {y1:.4f}] m"
            )
        li = np.asarray(l)
        if not np.issubdtype(li.dtype, np.integer) or np.any((li < 0) | (li >= self.n_maps)):
            raise ValueError(f"map index must be an integer in [0, {self.n_maps}), got {l!r}")
        return np.broadcast_to(li, p.shape[:-1]), p

    def node_index(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(i, j) of the grid node nearest to positions ``xy`` (..., 2), m, clamped to the grid
        (:func:`t42_env.geometry.node_index` per axis)."""
        p = np.asarray(xy, dtype=float)
        return (node_index(p[..., 0], self._x0, self._dx, self.xs.size),
                node_index(p[..., 1], self._y0, self._dy, self.ys.size))

    def is_caged(self, l: ArrayLike, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether the object at ``xy`` (..., 2), m, is caged under map ``l`` (nearest node)."""
        li, p = self._check_inputs(l, xy)
        i, j = self.node_index(p)
        return self.caged[li, i, j]

    def energy_at(self, l: ArrayLike, xy: ArrayLike) -> NDArray[np.float64]:
        """Bilinearly interpolated energy (J) at ``xy``; NaN where not caged."""
        return self._bilinear(self.energy, l, xy)

    def gamma(self, l: ArrayLike, xy: ArrayLike) -> NDArray[np.float64]:
        """Interpolated γ_l = −∇M_l (N) at continuous positions ``xy`` (..., 2) → (..., 2).

        Bilinear over the four surrounding nodes, skipping nodes that are not caged (weights
        renormalised); NaN where none of the four is caged. ``l`` broadcasts against ``xy``.
        """
        gx = self._bilinear(self.gradient[:, 0], l, xy)
        gy = self._bilinear(self.gradient[:, 1], l, xy)
        return np.stack([gx, gy], axis=-1)

    def _corners(self, p: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Lower-left node (i0, j0) of the cell around positions p (..., 2) and the bilinear
        weights of its four corners, shape (..., 2, 2) indexed [di, dj]."""
        fx = (p[..., 0] - self._x0) / self._dx
        fy = (p[..., 1] - self._y0) / self._dy
        i0 = np.clip(np.floor(fx).astype(int), 0, self.xs.size - 2)
        j0 = np.clip(np.floor(fy).astype(int), 0, self.ys.size - 2)
        tx, ty = (fx - i0)[..., None], (fy - j0)[..., None]
        w = np.stack(
            [
                (1.0 - tx) * np.concatenate([1.0 - ty, ty], -1),
                tx * np.concatenate([1.0 - ty, ty], -1),
            ],
            axis=-2,
        )
        return i0, j0, w

    @staticmethod
    def _blend(values: NDArray, w: NDArray) -> NDArray[np.float64]:
        """Weighted mean over the trailing (2, 2) corners (:func:`blend_defined`)."""
        return blend_defined(values, w)

    _DI = np.array([[0, 0], [1, 1]])
    _DJ = np.array([[0, 1], [0, 1]])

    def _bilinear(self, field: NDArray, l: ArrayLike, xy: ArrayLike) -> NDArray[np.float64]:
        li, p = self._check_inputs(l, xy)
        i0, j0, w = self._corners(p)
        values = field[
            li[..., None, None], i0[..., None, None] + self._DI, j0[..., None, None] + self._DJ
        ]
        return self._blend(values, w)

    def gamma_all(self, xy: ArrayLike) -> NDArray[np.float64]:
        """γ of every map at one position ``xy`` (2,), m → (L, 2), N.

        The same interpolation as :meth:`gamma`, specialised to one point so that a controller
        choosing among all maps slices the four corner nodes once instead of gathering per map.
        """
        p = np.asarray(xy, dtype=float)
        if p.shape != (2,):
            raise ValueError(f"position must be one (x, y) pair, got shape {p.shape}")
        self._check_inputs(0, p)
        i0, j0, w = self._corners(p)
        corners = self.gradient[:, :, i0 : i0 + 2, j0 : j0 + 2]  # (L, 2, 2, 2)
        return self._blend(corners, w)

    @cached_property
    def mirror_maps(self) -> NDArray[np.int64] | None:
        """Map index of each map's mirror image, (a, b) → (b, a), where the library is mirror
        symmetric — M_(a,b)(x, y) = M_(b,a)(−x, y) on the stored grid: x axis symmetric about 0,
        caged sets and walls equal under the mirror, gradients mirrored (γ_x negated) to 10⁻⁹
        relative, the pads' carry mirrored too — else ``None``. Every library built from a
        :class:`HandParams` is (the right finger is the left one mirrored); a synthetic one may
        not be. Consumers may then compute half of a symmetric problem and mirror the rest."""
        if not np.allclose(self.xs, -self.xs[::-1], rtol=0.0, atol=1e-12):
            return None
        values = self.actuation_values
        if self.n_maps != values.size**2:  # not the pairs of one value set
            return None
        mirror = mirror_action(np.arange(self.n_maps), values)
        if not np.allclose(self.actuations[mirror], self.actuations[:, ::-1], rtol=0, atol=1e-12):
            return None
        feasible = self.feasible
        if not (np.array_equal(self.caged, self.caged[mirror, ::-1])
                and np.array_equal(feasible, feasible[::-1])):
            return None
        flipped = self.gradient[mirror, :, ::-1] * np.array([-1.0, 1.0])[None, :, None, None]
        scale = float(np.nanmax(np.abs(self.gradient), initial=0.0))
        if not np.allclose(self.gradient, flipped, rtol=1e-9, atol=1e-9 * scale, equal_nan=True):
            return None
        # The pads' carry: x negated, the fingers' columns swapped.
        carried = self.carry[mirror, ::-1][..., ::-1] * np.array([[-1.0], [1.0]])
        if not (np.array_equal(self.gripped, self.gripped[mirror, ::-1])
                and np.allclose(self.carry, carried, rtol=1e-9, atol=1e-12)):
            return None
        return mirror

    def map_index(self, actuation: ArrayLike) -> int:
        """Index of the map whose actuation pair equals ``actuation`` (2,)."""
        a = np.asarray(actuation, dtype=float)
        hits = np.flatnonzero(np.all(np.isclose(self.actuations, a), axis=1))
        if hits.size == 0:
            raise ValueError(f"actuation {a.tolist()} is not in the library")
        return int(hits[0])

    # ------------------------------------------------------------------ synthetic libraries
    @classmethod
    def from_field(
        cls,
        field: Callable[[NDArray, NDArray, NDArray], tuple[NDArray, NDArray]],
        *,
        xs: ArrayLike,
        ys: ArrayLike,
        actuations: ArrayLike,
        hand: HandParams | None = None,
        object_radius: float = 0.018,
    ) -> EnergyMapLibrary:
        """A library from an analytic energy, for tests and examples.

        ``field(l, X, Y)`` returns (energy, caged) arrays of shape (L, nx, ny) for map indices
        ``l`` (L, 1, 1) and grid coordinates ``X``, ``Y`` (1, nx, ny); γ comes from the same
        finite differences as a physical library. Finger configurations are 0 (open) and every
        node is feasible, and no pads grip (no carry): the object only slides.
        """
        xs = np.asarray(xs, dtype=float)
        ys = np.asarray(ys, dtype=float)
        act = np.asarray(actuations, dtype=float)
        idx = np.arange(act.shape[0])[:, None, None]
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        energy, caged = field(idx, X[None], Y[None])
        energy = np.broadcast_to(np.asarray(energy, dtype=float), (act.shape[0], xs.size, ys.size))
        caged = np.broadcast_to(np.asarray(caged, dtype=bool), energy.shape).copy()
        energy = np.where(caged, energy, np.nan)
        # Synthetic libraries have no fingers: mark every node feasible with q = 0 so that
        # dynamics treat the caged boundary as an escape, not a wall.
        q_open = np.zeros((*energy.shape, 2))
        return cls(
            hand=hand if hand is not None else HandParams.t42(),
            object_radius=float(object_radius),
            xs=xs,
            ys=ys,
            actuations=act,
            energy=energy,
            gradient=energy_gradient(energy, xs, ys),
            caged=caged,
            q_left=q_open,
            q_right=q_open.copy(),
            finger_contact=np.zeros(energy.shape, dtype=bool),
            carry=np.zeros((*energy.shape, 2, 2)),
            gripped=np.zeros(energy.shape, dtype=bool),
        )


def blend_defined(
    values: NDArray, weights: NDArray, *, corner_axes: int = 2, value_axes: int = 0
) -> NDArray[np.float64]:
    """Weighted mean of interpolation corners, skipping undefined (NaN) ones; NaN where all are.

    ``values`` (..., *C, *V): C = ``corner_axes`` axes of size 2 (one per interpolated
    dimension), then ``value_axes`` trailing axes V (a vector or a configuration per corner);
    ``weights`` broadcast against (..., *C).
    """
    w = np.asarray(weights)
    w = w.reshape(*w.shape, *([1] * value_axes))
    corners = tuple(range(-corner_axes - value_axes, -value_axes if value_axes else 0))
    ok = np.isfinite(values)
    wl = np.where(ok, w, 0.0)
    total = np.sum(wl * np.where(ok, values, 0.0), axis=corners)
    wsum = np.sum(wl, axis=corners)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wsum > 1e-12, total / wsum, np.nan)


def cache_key(
    hand: HandParams, object_radius: float, grid_spacing: float, actuation_values: ArrayLike
) -> str:
    """SHA-256 over the model version, every hand parameter, R, the grid and the value set, in
    the form :func:`normalize_inputs` gives them (the form the build uses)."""
    radius, spacing, values = normalize_inputs(object_radius, grid_spacing, actuation_values)
    payload = {
        "model_version": MODEL_VERSION,
        "hand": dataclasses.asdict(hand),
        "object_radius": radius,
        "grid_spacing": spacing,
        "actuation_values": values.tolist(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def normalize_inputs(
    object_radius: float, grid_spacing: float, actuation_values: ArrayLike
) -> tuple[float, float, NDArray[np.float64]]:
    """The one form of a library's parameters that both the cache key and the build use: R and
    the grid spacing (m) rounded to 1e-12 m, each actuation value to 12 decimals — so
    ``18 * 1e-3`` (0.018000000000000002) and ``0.018`` are one key *and* one set of maps.
    Raises ``ValueError`` for a non-number or a bad value set."""
    for name, value in (("object_radius", object_radius), ("grid_spacing", grid_spacing)):
        if not isinstance(value, numbers.Real) or isinstance(value, bool):
            raise ValueError(f"{name} must be a number (m), got {value!r}")
    values = validate_actuation_values(actuation_values)
    return (round(float(object_radius), 12), round(float(grid_spacing), 12),
            np.array([round(float(v), 12) for v in values]))
