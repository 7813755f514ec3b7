"""``t42 demo``: the main job on its embedded default (simulation, no hardware).

Builds (or loads) the energy-map libraries and writes the quick version of ``t42 report`` into
``out/``: every figure of the paper (Figs. 1, 4, 5, 6, 7), the comparison of the graph planner
with the baselines and the RL agents for 18, 22 and 27 mm, and the sensitivity tables — a few
minutes on two cores (status lines and progress bars on stderr say where it is). It ends with
the headline numbers: each radius's comparison on reachable goals. ``t42 report --big`` is the
full-size run.
"""

from __future__ import annotations

import argparse
import json

from experiments.inputs import output_dir


def results_tables(results: dict) -> str:
    """The reachable-goal comparison of every radius in a report's ``results.json``."""
    from agents.evaluation import format_table

    parts = []
    for r, res in results["radii"].items():
        rows = res["comparison"]["reachable"]
        parts.append(f"R = {r} mm, {rows[0]['episodes']} reachable goals:\n{format_table(rows)}")
    return "\n\n".join(parts)


def _demo(args: argparse.Namespace) -> int:
    from experiments.report import QUICK, write_report

    out = output_dir(args.output, "-o")  # before minutes of work
    report = write_report(out, QUICK, progress_bar=not args.no_progress)
    results = json.loads((report.parent / "results.json").read_text())
    print(results_tables(results))
    print(f"\n{report} ({len(list(report.parent.glob('*.png')))} figures, results.json) "
          f"in {results['seconds'] / 60:.1f} min")
    return 0


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job: the quick report (all figures and tables)")
    p.add_argument("-o", "--output", default="out", help="directory for the report and figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_demo)
