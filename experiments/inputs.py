"""What a user types, checked before any work: argparse types and output-path checks.

Every ``type=`` below raises ``argparse.ArgumentTypeError``, which argparse reports as
``t42 CMD: error: argument --flag: …`` — the flag named, the value in the unit the user typed
(mm for ``--…-mm`` flags). The output checks prove a path writable (or say why not) before a
command starts minutes of work whose result would then be lost.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

MM_PER_M = 1000.0

def error_text(exc: BaseException) -> str:
    """One line for an error: an ``OSError`` as "PATH: reason", anything else its message."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return " ".join(str(exc).split()) or type(exc).__name__


def _fail(message: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(message)


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _fail(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise _fail(f"expected a finite number, got {text!r}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise _fail(f"expected an integer, got {text!r}") from None


def int_range(low: int, high: int | None = None) -> Callable[[str], int]:
    """An integer in [low, high] (``high=None``: no upper bound)."""

    def parse(text: str) -> int:
        value = _integer(text)
        if value < low or (high is not None and value > high):
            bound = f"≥ {low}" if high is None else f"in [{low}, {high}]"
            raise _fail(f"must be an integer {bound}, got {text}")
        return value

    parse.__name__ = "integer"
    return parse


positive_int = int_range(1)
"""An integer ≥ 1 (episodes, steps, budgets)."""
random_seed = int_range(0, 2**32 - 1)
"""A random seed: numpy and Gymnasium take integers in [0, 2³² − 1]."""


def float_range(low: float, high: float, *, unit: str = "", low_open: bool = True,
                high_open: bool = False) -> Callable[[str], float]:
    """A finite number in the interval from ``low`` to ``high`` (open or closed ends), in
    ``unit`` (the unit of the flag, e.g. "mm"); the message states the interval."""
    lo, hi = "(" if low_open else "[", ")" if high_open else "]"
    suffix = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        value = _number(text)
        if (value <= low if low_open else value < low) or (
            value >= high if high_open else value > high
        ):
            raise _fail(f"must be in {lo}{low:g}, {high:g}{hi}{suffix}, got {text}{suffix}")
        return value

    parse.__name__ = "number"
    return parse


def nonnegative(unit: str = "") -> Callable[[str], float]:
    """A finite number ≥ 0 in ``unit``."""
    return float_range(0.0, math.inf, unit=unit, low_open=False)


def radius_mm(text: str) -> float:
    """Object radius, mm: it must fit between the open fingers of the T42 (R < b − h)."""
    from t42_env.hand import HandParams

    r_max = HandParams.t42().max_object_radius() * MM_PER_M
    return float_range(0.0, r_max, unit="mm", high_open=True)(text)


def grid_mm(text: str) -> float:
    """Energy-map grid spacing, mm ([0.1, 10]); see :func:`check_library_size` for memory."""
    return float_range(0.1, 10.0, unit="mm", low_open=False)(text)


def actuation_value(text: str) -> float:
    """One finger's actuation, one of the library's value set (0.1, 0.2, …, 1.0)."""
    from t42_env.actions import DEFAULT_ACTUATION_VALUES

    value = _number(text)
    if not np.isclose(DEFAULT_ACTUATION_VALUES, value).any():
        allowed = ", ".join(str(round(float(v), 10)) for v in DEFAULT_ACTUATION_VALUES)
        raise _fail(f"must be one of {allowed}, got {text}")
    return value


def camera(text: str) -> int | str:
    """A camera: a device index ≥ 0, or a device path, video file or stream URL. Negative
    indices are refused here: OpenCV 5.1's ``VideoCapture(-1)`` crashes the process."""
    stripped = text.strip()
    if stripped.lstrip("+-").isdigit():
        index = int(stripped)
        if index < 0:
            raise _fail(f"a camera index must be ≥ 0, got {text}")
        return index
    return text


def position_mm(library: object, xy_mm: Sequence[float], flag: str) -> NDArray[np.float64]:
    """An (x, y) position typed in mm, as m, checked to lie on ``library``'s map grid
    (``ValueError`` naming ``flag`` and the grid's extent in mm)."""
    xy = np.asarray(xy_mm, dtype=float) / MM_PER_M
    if not bool(library.contains(xy)):  # type: ignore[attr-defined]
        (x0, x1), (y0, y1) = library.bounds  # type: ignore[attr-defined]
        raise ValueError(f"{flag} {' '.join(f'{v:g}' for v in xy_mm)}: must lie in "
                         f"x ∈ [{x0 * MM_PER_M:g}, {x1 * MM_PER_M:g}] mm, "
                         f"y ∈ [{y0 * MM_PER_M:g}, {y1 * MM_PER_M:g}] mm")
    return xy


# ---------------------------------------------------------------------------- memory
def check_library_size(radius_mm_: float, grid_mm_: float, *, flag: str = "--grid-mm",
                       hand: object = None, warn: Callable[[str], None] | None = None) -> int:
    """The library's estimated peak memory (bytes), through the library's own guard
    (:func:`t42_env.maps.check_library_memory`), in the flag's terms: refused (``ValueError``
    naming ``flag`` and the estimate) above half the physical memory, announced through
    ``warn`` (default: a line on stderr) above 2 GB."""
    from t42_env.hand import HandParams
    from t42_env.maps import check_library_memory

    return check_library_memory(
        hand if hand is not None else HandParams.t42(), radius_mm_ / MM_PER_M,
        grid_mm_ / MM_PER_M, what=f"{flag} {grid_mm_:g}: building this library",
        advice="use a coarser grid (memory grows with 1/grid²)",
        announce=warn or (lambda m: print(m, file=sys.stderr)))


# ---------------------------------------------------------------------------- outputs
def _probe(directory: Path) -> None:
    """Create and remove a file in ``directory`` (raises ``OSError`` if that is impossible)."""
    with tempfile.NamedTemporaryFile(dir=directory, prefix=".t42-write-test-"):
        pass


CREATED_DIRS: list[Path] = []
"""The directories :func:`output_dir` created in this process (innermost first): a command
that then fails removes those still empty (:func:`remove_empty_created_dirs`)."""


def remove_empty_created_dirs() -> None:
    """Remove the directories :func:`output_dir` created that are still empty: a refused or
    interrupted command leaves no empty directory behind."""
    while CREATED_DIRS:
        with contextlib.suppress(OSError):  # not empty (it holds a result), or gone
            CREATED_DIRS.pop(0).rmdir()


def output_dir(path: str | os.PathLike[str], flag: str, *, create: bool = True) -> Path:
    """The output directory ``path``, created if needed and proven writable; ``ValueError``
    naming ``flag`` if it cannot be. ``create=False``: only proven creatable (its nearest
    existing ancestor is a writable directory), for a command that creates it once its other
    inputs are checked, so a refused run leaves no empty directory."""
    p = Path(path)
    try:
        if not create:
            existing = next(a for a in (p, *p.parents) if a.exists() or a == Path(a.anchor))
            if not existing.is_dir():
                raise NotADirectoryError(20, "Not a directory", str(existing))
            _probe(existing)
            return p
        missing = [a for a in (p, *p.parents) if not a.exists()]
        p.mkdir(parents=True, exist_ok=True)
        CREATED_DIRS.extend(missing)  # innermost first
        _probe(p)
    except OSError as exc:
        raise ValueError(f"{flag} {path}: cannot write to this directory "
                         f"({exc.strerror or exc})") from exc
    return p


def image_path(path: str | os.PathLike[str]) -> Path:
    """The file a figure saved to ``path`` lands in: ``.png`` is added when there is no
    suffix (as Matplotlib does), so the path printed is the path written."""
    p = Path(path)
    return p if p.suffix else p.with_name(p.name + ".png")


def output_file(path: str | os.PathLike[str], flag: str, *, image: bool = False) -> Path:
    """The output file ``path`` (an image: with the suffix Matplotlib will use, which must be
    a format it writes), checked writable — its directory must exist — before any work."""
    if Path(path).is_dir():
        raise ValueError(f"{flag} {path} is a directory; give a file name")
    p = image_path(path) if image else Path(path)
    if image:
        from matplotlib.backend_bases import FigureCanvasBase

        formats = FigureCanvasBase.get_supported_filetypes()
        if p.suffix[1:].lower() not in formats:
            raise ValueError(f"{flag} {path}: {p.suffix!r} is not an image format Matplotlib "
                             f"writes ({', '.join(sorted(formats))})")
    parent = p.parent
    if not parent.is_dir():
        raise ValueError(f"{flag} {path}: directory {parent} does not exist")
    try:
        _probe(parent)
    except OSError as exc:
        raise ValueError(f"{flag} {path}: cannot write to {parent} "
                         f"({exc.strerror or exc})") from exc
    return p


def load_library(radius_mm: float, grid_mm: float | None = None, *, hand: object = None,
                 progress: bool = False) -> object:
    """The physical library for an object of ``radius_mm`` on a ``grid_mm`` grid (default: the
    library's default spacing) of ``hand`` (default: the identified T42), built once and then
    loaded from the disk cache (``progress``: bars on stderr while it is built). The one
    loader of the experiments, the CLI and the benchmarks."""
    from t42_env.hand import HandParams
    from t42_env.maps import DEFAULT_GRID_SPACING, EnergyMapLibrary

    if not (math.isfinite(radius_mm) and radius_mm > 0):
        raise ValueError(f"--radius-mm must be a positive number of mm, got {radius_mm!r}")
    spacing = DEFAULT_GRID_SPACING if grid_mm is None else grid_mm * 1e-3
    lib, _ = EnergyMapLibrary.cached(hand if hand is not None else HandParams.t42(),
                                     radius_mm * 1e-3, grid_spacing=spacing, progress=progress)
    return lib
