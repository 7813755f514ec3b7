"""``t42 demo``: the main job on its embedded default (simulation, no hardware).

Builds (or loads) the 18 mm energy-map library and writes the paper's Fig. 1 into ``out/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from t42_env import EnergyMapLibrary, HandParams


def _demo(args: argparse.Namespace) -> int:
    from experiments.energy_figures import plot_energy_map

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    lib, hit = EnergyMapLibrary.cached(
        HandParams.t42(), args.radius_mm / 1000.0, progress=not args.no_progress
    )
    fig1 = plot_energy_map(lib, (0.4, 0.4), str(out / "fig1_energy_map.png"))
    summary = {
        "radius_m": lib.object_radius,
        "n_maps": lib.n_maps,
        "grid_shape": [int(lib.xs.size), int(lib.ys.size)],
        "cache_hit": hit,
        "build_seconds": round(lib.build_seconds, 3),
        "figures": [fig1],
    }
    print(json.dumps(summary, indent=1))
    return 0


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job: library + figures for the 18 mm object")
    p.add_argument("--radius-mm", type=float, default=18.0, help="object radius (mm)")
    p.add_argument("-o", "--output", default="out", help="directory for the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_demo)
