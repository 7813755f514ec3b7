"""``t42 graph``, ``t42 graph-analysis`` and the figures ``t42 plot components``,
``t42 plot path-lengths``, ``t42 plot path``."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from agents.graph import (
    DEFAULT_EPSILON,
    DEFAULT_MIN_GRADIENT,
    DEFAULT_NODE_STEP,
    EnergyGradientGraph,
)
from experiments.inputs import float_range, nonnegative, output_file, position_mm, radius_mm

if TYPE_CHECKING:
    from t42_env.maps import EnergyMapLibrary


def _graph_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--radius-mm", type=radius_mm, default=18.0, help="object radius, mm (18)")
    p.add_argument("--epsilon-deg", type=float_range(0.0, 180.0, unit="degrees"),
                   default=math.degrees(DEFAULT_EPSILON), help="ε, degrees (22.5)")
    p.add_argument("--node-mm", type=float_range(1.0, 10.0, unit="mm", low_open=False),
                   default=DEFAULT_NODE_STEP * 1e3,
                   help="node spacing, mm (2; 1–10, no finer than the 1 mm map grid)")
    p.add_argument("--min-gradient", type=nonnegative("N"), default=DEFAULT_MIN_GRADIENT,
                   help="|γ| threshold, N (0.001)")
    p.add_argument("--flow", action="store_true",
                   help="the flow graph (one control period of the env's dynamics per edge)")


def _build(args: argparse.Namespace, check: Callable[[EnergyMapLibrary], object] | None = None
           ) -> tuple[EnergyGradientGraph, EnergyMapLibrary]:
    """The graph and library the flags describe: a figure's ``-o`` is checked first, then
    ``check(library)`` (e.g. positions typed by the user) before the graph is built."""
    from experiments.inputs import load_library

    if getattr(args, "output", None) is not None:
        args.output = str(output_file(args.output, "-o", image=True))
    lib = load_library(args.radius_mm)
    if check is not None:
        check(lib)
    if args.flow:
        g = EnergyGradientGraph.from_flow(lib, node_step=args.node_mm * 1e-3,
                                          min_gradient=args.min_gradient)
    else:
        g = EnergyGradientGraph.from_library(
            lib, node_step=args.node_mm * 1e-3, epsilon=math.radians(args.epsilon_deg),
            min_gradient=args.min_gradient,
        )
    return g, lib


def _cmd_graph(args: argparse.Namespace) -> int:
    g, _ = _build(args)
    stats = g.statistics()
    if args.json:
        print(json.dumps(stats))
    else:
        for k, v in stats.items():
            print(f"{k:>26}: {v}")
    return 0


def _cmd_analysis(args: argparse.Namespace) -> int:
    from experiments.graph_analysis import analyse

    print(json.dumps(analyse(full=args.full, progress=not args.no_progress),
                     indent=1 if args.pretty else None))
    return 0


def _cmd_components(args: argparse.Namespace) -> int:
    from experiments.graph_figures import plot_components

    g, lib = _build(args)
    print(plot_components(g, lib, args.output))
    return 0


def _cmd_path_lengths(args: argparse.Namespace) -> int:
    from experiments.graph_figures import plot_path_lengths

    g, lib = _build(args)
    print(plot_path_lengths(g, lib, args.output))
    return 0


def _cmd_path(args: argparse.Namespace) -> int:
    from experiments.graph_figures import plot_path

    points = []  # start, goal (m), checked against the library before the graph is built

    def positions(lib: EnergyMapLibrary) -> None:
        points.extend(position_mm(lib, xy, flag) for xy, flag in ((args.start, "--start"),
                                                                   (args.goal, "--goal")))

    g, lib = _build(args, check=positions)
    print(plot_path(g, lib, *points, args.output))
    return 0


def register(subparsers: argparse._SubParsersAction, plot_subparsers: argparse._SubParsersAction
             ) -> None:
    """Add the graph commands and figures."""
    p = subparsers.add_parser("graph", help="build the energy-gradient graph, print statistics")
    _graph_options(p)
    p.add_argument("--json", action="store_true", help="one JSON line")
    p.set_defaults(func=_cmd_graph)

    p = subparsers.add_parser(
        "graph-analysis", help="SCC statistics for 18/22/27 mm, ε and spacing sweeps, evidence"
    )
    p.add_argument("--full", action="store_true", help="sensitivity sweeps for every radius")
    p.add_argument("--pretty", action="store_true", help="indented JSON")
    p.add_argument("--no-progress", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=_cmd_analysis)

    figures = (
        ("components", "the three largest SCCs shaded by edge count (Fig. 4)", _cmd_components,
         "components.png"),
        ("path-lengths", "normalized summed shortest-path length per start node (Fig. 6)",
         _cmd_path_lengths, "path_lengths.png"),
        ("path", "a planned path over the workspace (Fig. 7 style)", _cmd_path, "path.png"),
    )
    for name, help_, func, default in figures:
        p = plot_subparsers.add_parser(name, help=help_)
        _graph_options(p)
        p.add_argument("-o", "--output", default=default, help=f"PNG path ({default})")
        if name == "path":
            p.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), required=True,
                           help="start, mm")
            p.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"), required=True,
                           help="goal, mm")
        p.set_defaults(func=func)
