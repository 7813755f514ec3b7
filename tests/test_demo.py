"""``t42 demo``: one object, its graph and two planners on a few tasks, on a coarse grid here."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

import experiments.demo
from agents.evaluation import make_task_set
from agents.policies import GraphPlannerPolicy
from experiments.cli import build_parser, main
from experiments.demo import NEXT_STEPS, DemoConfig, run_demo

# The demo's own agents and steps; a 4 mm grid keeps the maps and the servo MDP small.
SMALL = DemoConfig(grid_mm=4.0, tasks=3)


@pytest.mark.slow
def test_demo_writes_its_figures_table_and_rows(tmp_path):
    result = run_demo(tmp_path, SMALL, progress=False)
    assert [row["agent"] for row in result["rows"]] == list(SMALL.agents)
    for row in result["rows"]:
        assert row["episodes"] == SMALL.tasks and 0.0 <= row["success_rate"] <= 1.0
    assert set(result["figures"]) == {"energy_map", "components", "trajectories"}
    for path in map(Path, result["figures"].values()):
        assert path.parent == tmp_path and path.stat().st_size > 1000, path
    # The graph numbers are the paper's graph of this library, and the tasks are the seeded
    # reachable set every other command draws for the same seed.
    from experiments.inputs import load_library

    lib = load_library(SMALL.radius_mm, SMALL.grid_mm)
    policy = GraphPlannerPolicy.from_library(lib, node_step=max(0.002, lib.grid_spacing))
    stats = policy.planner.graph.statistics()
    assert result["graph"]["n_nodes"] == stats["n_nodes"]
    assert result["graph"]["n_scc"] == stats["n_scc"]
    tasks = make_task_set(lib, SMALL.tasks, seed=SMALL.task_seed, planner=policy.planner)
    assert json.loads((tmp_path / "demo.json").read_text())["rows"] == result["rows"]
    assert result["config"]["tasks"] == len(tasks)
    md = (tmp_path / "demo.md").read_text()
    for row in result["rows"]:
        assert f"| {row['agent']} | {row['success_rate']:.3f} |" in md


def test_cli_demo_ends_with_where_its_files_are_and_what_to_run_next(tmp_path, monkeypatch,
                                                                     capsys):
    monkeypatch.setattr(experiments.demo, "DEMO", SMALL)
    assert main(["demo", "-o", str(tmp_path / "d"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    for name in ("fig1_energy_map.png", "fig4_components.png", "trajectories.png", "demo.md"):
        assert str(tmp_path / "d" / name) in out
    assert out.index("Next:") > out.index("trajectories.png")
    for cmd, _ in NEXT_STEPS:
        assert cmd in out


def test_every_next_step_is_a_real_command():
    parser = build_parser()
    for cmd, _ in NEXT_STEPS:
        words = shlex.split(cmd)
        assert words[0] == "t42"
        if words[1:] == ["-h"]:
            continue
        args, extra = parser.parse_known_args(words[1:])
        assert extra == [] and callable(args.func), cmd
