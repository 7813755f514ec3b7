"""``t42 demo``: the main job on its embedded default (simulation, no hardware).

Builds (or loads) the energy-map libraries and writes the quick version of ``t42 report`` into
``out/``: every figure of the paper (Figs. 1, 4, 5, 6, 7), the comparison of the graph planner
with the baselines and the RL agents for 18, 22 and 27 mm, and the sensitivity tables — a few
minutes on two cores. ``t42 report --big`` is the full-size run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _demo(args: argparse.Namespace) -> int:
    from experiments.report import QUICK, write_report

    report = write_report(Path(args.output), QUICK, progress_bar=not args.no_progress)
    figures = sorted(str(p) for p in report.parent.glob("*.png"))
    print(json.dumps({"report": str(report), "results": str(report.parent / "results.json"),
                      "figures": figures}, indent=1))
    return 0


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job: the quick report (all figures and tables)")
    p.add_argument("-o", "--output", default="out", help="directory for the report and figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_demo)
