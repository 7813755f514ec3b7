"""``t42 demo``: the first result in minutes (:mod:`experiments.demo`): one object, its library,
the paper's graph and its components, the deployable planner and the paper's planner on a
handful of tasks, a table and the figures; it ends with where they are and what to run next.
"""

from __future__ import annotations

import argparse

from experiments.inputs import output_dir


def _demo(args: argparse.Namespace) -> int:
    from agents.evaluation import format_table
    from experiments.demo import DEMO, NEXT_STEPS, run_demo

    out = output_dir(args.output, "-o")  # before any work
    result = run_demo(out, DEMO, progress=not args.no_progress)
    c = result["config"]
    print(f"R = {c['radius_mm']:g} mm, {c['tasks']} reachable tasks (seed {c['task_seed']}):")
    print(format_table(result["rows"]))
    print(f"\nFigures and tables in {out}/ ({result['seconds']:.0f} s):")
    for path in (*result["figures"].values(), out / "demo.md", out / "demo.json"):
        print(f"  {path}")
    print("\nNext:")
    width = max(len(cmd) for cmd, _ in NEXT_STEPS)
    for cmd, what in NEXT_STEPS:
        print(f"  {cmd.ljust(width)}  {what}")
    return 0


def register(sub: argparse._SubParsersAction, plot_sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the first result in minutes: one object, its graph, the "
                                    "deployable and the paper's planner on a few tasks")
    p.add_argument("-o", "--output", default="out/demo", help="directory (out/demo)")
    p.add_argument("--no-progress", action="store_true", help="no status lines or bars")
    p.set_defaults(func=_demo)
