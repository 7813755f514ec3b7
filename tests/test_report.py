"""`t42 report` on a tiny configuration, and the `t42 compare` / `t42 plot trajectory` CLI."""

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
from env_fixtures import bowl_library, lattice_tasks

from agents.registry import BASELINES
from experiments.cli import main
from experiments.report import (
    RESULTS_BEGIN,
    RESULTS_END,
    TINY,
    ReportConfig,
    evaluation_runs,
    publish,
    readme_block,
    results_tables,
    rl_agents,
    setup_radius,
    update_readme,
    write_report,
)


def test_twin_rows_are_keyed_by_the_twins_defaults(tmp_path, monkeypatch):
    """A stored twin row is not reused once the twin's defaults change (e.g. re-identified);
    the energy world's rows keep their keys."""
    import dataclasses

    import t42_env.twin.model as model

    config = ReportConfig(radii_mm=(18.0,), rl_radii_mm=())
    before = evaluation_runs(config, tmp_path)
    twin_keys = {k for k, run in before.items() if run.get("world") == "mujoco"}
    assert twin_keys

    @dataclasses.dataclass(frozen=True)
    class Retuned(model.TwinParams):
        finger_friction: float = 0.5

    monkeypatch.setattr(model, "TwinParams", Retuned)
    after = evaluation_runs(config, tmp_path)
    assert twin_keys.isdisjoint(after)
    assert {k for k, run in before.items() if "world" not in run} <= set(after)


def test_every_row_is_keyed_by_the_worlds_defaults(tmp_path, monkeypatch):
    """Re-identifying the hand (a default of HandParams.t42) or changing the env's dynamics
    defaults gives every report task a new key: no stored row of the old world is reused."""
    import dataclasses

    import experiments.report as report
    import t42_env.dynamics as dynamics
    import t42_env.hand as hand

    config = ReportConfig(radii_mm=(18.0,), rl_radii_mm=())
    before = set(evaluation_runs(config, tmp_path))
    t42 = hand.HandParams.t42()
    monkeypatch.setattr(hand.HandParams, "t42", classmethod(
        lambda cls: dataclasses.replace(t42, actuator_torque=1.2)))
    assert before.isdisjoint(evaluation_runs(config, tmp_path))
    monkeypatch.undo()

    @dataclasses.dataclass(frozen=True)
    class Slower(dynamics.FlowParams):
        control_period: float = 0.4

    monkeypatch.setattr(report, "FlowParams", Slower)  # the name the report's keys use
    assert before.isdisjoint(evaluation_runs(config, tmp_path))


@pytest.mark.slow
@pytest.mark.rl
@pytest.mark.twin
def test_tiny_report_has_every_table_and_figure(tmp_path):
    report = write_report(tmp_path / "rep", TINY)
    text = report.read_text()
    results = json.loads((tmp_path / "rep" / "results.json").read_text())
    res = results["radii"]["18"]
    agents = [row["agent"] for row in res["comparison"]["reachable"]]
    assert agents == [*BASELINES, "dqn", "dqn-her", "ppo"]
    assert list(res["comparison"]) == ["reachable", "unrestricted", "world-reachable"]
    for table in res["comparison"]:
        assert len(res["comparison"][table]) == len(agents)
        for row in res["comparison"][table]:
            assert 0.0 <= row["success_rate"] <= 1.0
            assert f"| {row['agent']} |" in text
    # The twin tables: every agent in the MuJoCo twin, on the first reachable tasks.
    twin = res["twin"]["mujoco"]
    assert [row["agent"] for row in twin] == agents
    assert all(row["world"] == "mujoco" and 0.0 <= row["success_rate"] <= 1.0 for row in twin)
    assert "The MuJoCo twin: `mujoco`" in text
    assert set(res["sensitivity"]) == {"process_noise", "observation_noise_mm",
                                       "control_period_s", "epsilon_deg", "m", "eta_mm"}
    assert set(res["learning_curves"]) == {"dqn", "dqn-her", "ppo"}
    for line in text.splitlines():
        if line.startswith("!["):
            name = re.search(r"\]\(([^()]+\.png)\)$", line).group(1)
            assert (tmp_path / "rep" / name).stat().st_size > 1000, name
    for fig in ("Fig. 1", "Fig. 4", "Fig. 6", "Learning curves"):
        assert fig in text
    # `t42 demo` ends with these numbers: the reachable-goal table of every radius.
    table = results_tables(results)
    assert table.startswith(f"R = 18 mm, {TINY.episodes} reachable goals:")
    for row in res["comparison"]["reachable"]:
        assert f"{row['agent']} " in table and f"{row['success_rate']:.3f}" in table
    # The trained models are found again (same budget and seed): nothing is retrained.
    setup = setup_radius(18.0, 2, grid_mm=TINY.grid_mm)
    models, curves = rl_agents(setup, tmp_path / "rep" / "models",
                               timesteps=TINY.rl_timesteps, train_missing=False)
    assert set(models) == {"dqn", "dqn-her", "ppo"}
    assert curves["dqn"] == res["learning_curves"]["dqn"][0]
    missing, _ = rl_agents(setup, tmp_path / "rep" / "models",
                           timesteps=TINY.rl_timesteps + 1, train_missing=False)
    assert missing == {}
    # Every evaluation is a stored task: the rerun (a resumed report) recomputes none and
    # gives the same tables.
    assert set(res["robustness"]) == set(TINY.robustness_worlds)
    for world, rows in res["robustness"].items():
        assert [row["agent"] for row in rows] == agents
        assert all(row["world"] == world and row["episodes"] <= TINY.robustness_episodes
                   for row in rows)
        assert f"Robustness: `{world}`" in text
    assert "World-reachable goals" in text
    # Every part of the report is a stored task: evaluations (three task sets, then the other
    # worlds), sensitivity settings, the radius's graph summary and plan following, and the
    # figures (Fig. 1, 4, 6, 7, 5, then the learning curves).
    n_tasks = {"evaluation": (3 + len(TINY.worlds)) * len(agents),
               "sensitivity": len(TINY.process_noise) + 5, "radius": 1, "figure": 6}
    assert results["tasks"] == {part: {"tasks": n, "computed": n} for part, n in n_tasks.items()}
    figures = {f: f.stat().st_mtime_ns for f in (tmp_path / "rep").glob("*.png")}
    assert len(figures) >= 5
    # The rerun (a resumed report) recomputes none, draws no figure again and gives the same
    # report.
    write_report(tmp_path / "rep", TINY)
    again = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert again["tasks"] == {part: {"tasks": n, "computed": 0} for part, n in n_tasks.items()}
    assert {f: f.stat().st_mtime_ns for f in (tmp_path / "rep").glob("*.png")} == figures
    for key in ("comparison", "twin", "sensitivity", "plan_following", "graph"):
        assert again["radii"]["18"][key] == res[key], key
    # The same report, but for its run line (date, load, 0 tasks computed).
    def body(t: str) -> list[str]:
        return [line for line in t.splitlines() if not line.startswith("Run: commit")]

    assert body(report.read_text()) == body(text)
    assert again["stamp"]["computed"] == 0 and results["stamp"]["computed"] > 0
    # The record of the runs the numbers come from: the computing one, then this one.
    assert [r["computed"] for r in again["runs"]] == [results["stamp"]["computed"], 0]
    # A figure whose file is gone is drawn again, alone.
    fig4 = tmp_path / "rep" / "fig4_r18.png"
    fig4.unlink()
    write_report(tmp_path / "rep", TINY)
    third = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert third["tasks"]["figure"] == {"tasks": 6, "computed": 1}
    assert sum(t["computed"] for t in third["tasks"].values()) == 1 and fig4.is_file()
    assert [r["computed"] for r in third["runs"]] == [results["stamp"]["computed"], 1]
    # Publishing: the report, its results and figures into docs/results, a stamped summary
    # table, and the README's block between the markers rewritten from it.
    docs = publish(tmp_path / "rep", tmp_path / "docs" / "results")
    (docs / "stale.png").write_bytes(b"x")
    publish(tmp_path / "rep", docs)
    assert not (docs / "stale.png").exists()
    names = {f.name for f in (tmp_path / "rep").glob("*.png")}
    assert {f.name for f in docs.glob("*.png")} == names
    assert json.loads((docs / "results.json").read_text()) == third
    summary = (docs / "summary.md").read_text()
    stamp = third["stamp"]
    assert stamp["date"] in summary and f"{stamp['machine']['cores']} ×" in summary
    assert stamp["commit"] is None or stamp["commit"] in summary
    for row in res["comparison"]["reachable"]:
        assert f"| {row['agent']} | {row['success_rate']:.2f} |" in summary
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{RESULTS_BEGIN}\nold table\n{RESULTS_END}\n\nrest\n")
    assert update_readme(readme, docs / "summary.md")
    assert readme_block(readme) == summary.strip()
    assert readme.read_text().endswith(f"{RESULTS_END}\n\nrest\n")
    plain = tmp_path / "PLAIN.md"
    plain.write_text("no markers\n")
    assert not update_readme(plain, docs / "summary.md") and readme_block(plain) is None


@pytest.mark.slow
def test_compare_world_reachable_and_robustness_worlds(capsys):
    """``--world-reachable`` draws the honest task set; ``--backend`` takes the robustness
    worlds, one row per agent and world, the radius worlds on the tasks their object cages."""
    assert main(["compare", "--radius-mm", "18", "--grid-mm", "4", "--episodes", "2",
                 "--no-rl", "--json", "--world-reachable",
                 "--backend", "sim", "noise-x2", "radius-2mm"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task_set"] == "world-reachable" and out["worlds"] == ["sim", "noise-x2",
                                                                     "radius-2mm"]
    assert [r["agent"] for r in out["rows"]] == [f"{a} @ {w}" for w in out["worlds"]
                                                 for a in BASELINES]
    assert all(r["episodes"] <= 2 for r in out["rows"])


def test_compare_json(capsys):
    assert main(["compare", "--radius-mm", "18", "--grid-mm", "4", "--episodes", "3",
                 "--no-rl", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task_set"] == "reachable" and out["episodes"] == 3
    assert [r["agent"] for r in out["rows"]] == list(BASELINES)
    for row in out["rows"]:
        assert {"agent", "success_rate", "mean_steps", "drop_rate", "decision_ms"} <= set(row)
    # Bad input for these commands: tests/test_cli_errors.py.


def test_world_reachable_tasks_are_cached_and_a_damaged_cache_is_redrawn(tmp_path,
                                                                         monkeypatch):
    """The confirmed task set is drawn once and read back exactly (JSON keeps each float);
    a damaged file is reported and redrawn to the same tasks, never used; other arguments are
    another file."""
    import experiments.report as report
    from agents.evaluation import TaskSet
    from agents.policies import GraphPlannerPolicy

    monkeypatch.setenv("T42_CACHE_DIR", str(tmp_path))
    bowl = bowl_library()
    tasks = lattice_tasks(bowl)
    setup = report.RadiusSetup(12.0, bowl, GraphPlannerPolicy.from_library(bowl, node_step=0.004),
                               tasks, tasks)
    first = report.world_reachable_tasks(setup, 3, seed=4)
    files = list((tmp_path / "tasks").glob("world-reachable-*.json"))
    assert len(files) == 1
    draws = []
    real = report.make_task_set
    monkeypatch.setattr(report, "make_task_set", lambda *a, **k: draws.append(1) or real(*a, **k))
    again = report.world_reachable_tasks(setup, 3, seed=4)
    assert draws == []
    for name in ("starts", "goals", "seeds"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    files[0].write_text('{"tasks": {"starts": [[0.0, 0.01]]}}')
    with pytest.warns(UserWarning, match="recomputing world-reachable tasks.*not a checksummed"):
        third = report.world_reachable_tasks(setup, 3, seed=4)
    assert draws == [1]
    np.testing.assert_array_equal(third.goals, first.goals)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report.world_reachable_tasks(setup, 3, seed=4)  # the redrawn file is whole again
    report.world_reachable_tasks(setup, 2, seed=4)
    assert len(list((tmp_path / "tasks").glob("world-reachable-*.json"))) == 2
    with pytest.raises(ValueError, match="differ in length"):
        TaskSet.from_json({**first.to_json(), "seeds": [1]})
