"""RL over several seeds: rows aggregated across seeds, runs trained once (resumable)."""

from __future__ import annotations

import json

import pytest
from scipy import stats

from agents.evaluation import format_table
from agents.rl import model_dir
from experiments.cli import main
from experiments.report import across_seeds, seed_rows, train_seeds

pytestmark = pytest.mark.rl


def _row(agent: str, success: float, steps: float | None = 5.0) -> dict:
    return {"agent": agent, "success_rate": success, "mean_steps": steps, "drop_rate": 0.1,
            "decision_ms": 0.2, "episodes": 10, "success_ci95": [0.0, 1.0],
            "no_path_rate": 0.0, "timeout_rate": 0.0, "median_steps": steps,
            "path_ratio_median": 1.0}


def test_across_seeds_is_the_mean_with_a_t_interval():
    rows = [_row("ppo-s0", 0.3), _row("ppo-s1", 0.4), _row("ppo-s2", 0.5, None)]
    out = across_seeds(rows, "ppo", [0, 1, 2])
    half = stats.t.ppf(0.975, 2) * 0.1 / 3**0.5  # sample sd of (0.3, 0.4, 0.5) is 0.1
    assert out["agent"] == "ppo" and out["success_rate"] == pytest.approx(0.4)
    assert out["success_ci95"] == pytest.approx([0.4 - half, 0.4 + half])  # inside [0, 1]
    assert out["mean_steps"] == pytest.approx(5.0)  # the seeds that succeeded at all
    assert out["success_per_seed"] == pytest.approx([0.3, 0.4, 0.5])
    assert out["seeds"] == [0, 1, 2] and out["episodes"] == 10


def test_seed_rows_groups_each_algorithm_in_place():
    rows = [_row("graph", 0.6), _row("graph-flow", 0.7), _row("dqn-s0", 0.1),
            _row("dqn-her-s0", 0.2), _row("dqn-s1", 0.3), _row("dqn-her-s1", 0.4)]
    out = seed_rows(rows, [0, 1])
    assert [r["agent"] for r in out] == ["graph", "graph-flow", "dqn", "dqn-her"]
    assert out[2]["success_rate"] == pytest.approx(0.2)
    assert out[3]["success_rate"] == pytest.approx(0.3)
    assert "dqn (2 seeds)" in format_table(out)


@pytest.mark.slow
def test_train_seeds_trains_each_seed_once(tmp_path, capsys):
    kwargs = {"timesteps": 64, "grid_mm": 3.0, "eval_points": 1, "eval_episodes": 1,
              "workers": 1}
    runs = train_seeds(["ppo"], [18.0], [0, 1], tmp_path, **kwargs)
    assert sorted(r["seed"] for r in runs) == [0, 1]
    curves = [model_dir(tmp_path, "ppo", 18.0, s) / "curve.json" for s in (0, 1)]
    stamps = [c.stat().st_mtime_ns for c in curves]
    assert [json.loads(c.read_text())["seed"] for c in curves] == [0, 1]
    # Seed 1 exists with this budget: only seed 2 is trained; another budget retrains.
    assert [r["seed"] for r in train_seeds(["ppo"], [18.0], [1, 2], tmp_path, **kwargs)] == [2]
    assert [c.stat().st_mtime_ns for c in curves] == stamps
    # The CLI: -o names one model, so it is refused with several seeds, before any work.
    assert main(["train", "ppo", "--seeds", "2", "-o", str(tmp_path / "x")]) == 2
    assert "--seeds" in capsys.readouterr().err and not (tmp_path / "x").exists()
