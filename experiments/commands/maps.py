"""``t42 maps`` (build or load the library) and ``t42 plot energy-map`` (Fig. 1)."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from experiments.inputs import (
    MM_PER_M,
    actuation_value,
    check_library_size,
    grid_mm,
    output_file,
    position_mm,
    radius_mm,
)
from t42_env import EnergyMapLibrary, HandParams
from t42_env.actuators import ACTUATOR_MODELS
from t42_env.maps import DEFAULT_GRID_SPACING


def add_library_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags that choose a library; shared by every command that needs one."""
    parser.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius (mm)")
    parser.add_argument(
        "--grid-mm",
        type=grid_mm,
        default=DEFAULT_GRID_SPACING * MM_PER_M,
        help="map grid spacing (mm, 0.1–10; memory grows with 1/grid²)",
    )
    parser.add_argument(
        "--actuator-model",
        choices=tuple(ACTUATOR_MODELS),
        default=HandParams.actuator_model,
        help=f"back-driven actuator energy (default: {HandParams.actuator_model}, the "
             "identified compliant servo; torque_limited: the paper's Eq. 1–3)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _library_from_args(args: argparse.Namespace) -> tuple[EnergyMapLibrary, bool, float]:
    """Build or load the library the flags describe: (library, cache_hit, seconds). A grid too
    fine for this machine's memory is refused before any work."""
    hand = HandParams.t42().replace(actuator_model=args.actuator_model)
    check_library_size(args.radius_mm, args.grid_mm)
    t0 = time.perf_counter()
    lib, hit = EnergyMapLibrary.cached(
        hand,
        args.radius_mm / MM_PER_M,
        grid_spacing=args.grid_mm / MM_PER_M,
        progress=not args.no_progress,
    )
    return lib, hit, time.perf_counter() - t0


def _maps(args: argparse.Namespace) -> int:
    lib, hit, seconds = _library_from_args(args)
    summary = {
        "n_maps": lib.n_maps,
        "grid_shape": [int(lib.xs.size), int(lib.ys.size)],
        "grid_spacing_m": lib.grid_spacing,
        "radius_m": lib.object_radius,
        "cache_hit": hit,
        "build_seconds": round(lib.build_seconds, 3),
        "load_seconds": round(seconds, 3),
        "caged_cells": [int(c) for c in lib.caged.sum(axis=(1, 2))],
        "caged_area_mm2": float(lib.caged_any.sum() * (lib.grid_spacing * MM_PER_M) ** 2),
        "energy_range_J": [float(np.nanmin(lib.energy)), float(np.nanmax(lib.energy))],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{lib.n_maps} maps on a {summary['grid_shape'][0]}×{summary['grid_shape'][1]} grid "
            f"({args.grid_mm:g} mm) for R = {args.radius_mm:g} mm: "
            f"{'loaded from cache' if hit else 'built'} in {seconds:.2f} s; "
            f"caged area {summary['caged_area_mm2']:.0f} mm²"
        )
    return 0


def _plot_energy_map(args: argparse.Namespace) -> int:
    from experiments.energy_figures import plot_energy_map

    out = output_file(args.output, "-o", image=True)
    lib, _, _ = _library_from_args(args)
    obj = None if args.object_mm is None else position_mm(lib, args.object_mm, "--object-mm")
    print(plot_energy_map(lib, args.actuation, str(out), object_xy=obj))
    return 0


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("maps", help="build (or load from cache) the 100-map energy library")
    add_library_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_maps)

    f = plot_sub.add_parser("energy-map", help="Fig. 1: energy contours, γ arrows, the hand")
    add_library_arguments(f)
    f.add_argument("--actuation", type=actuation_value, nargs=2, default=[0.4, 0.4],
                   metavar=("AL", "AR"), help="actuation pair, each one of 0.1, 0.2, …, 1.0")
    f.add_argument(
        "--object-mm",
        type=float,
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help="object position (mm); default: a caged position near the map's centre",
    )
    f.add_argument("-o", "--output", default="energy_map.png",
                   help="image file to write (.png added when there is no suffix)")
    f.set_defaults(func=_plot_energy_map)
