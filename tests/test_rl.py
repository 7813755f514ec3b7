"""RL agents (agents/rl.py): smoke training that really trains, save/load, seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from agents.policies import GraphPlannerPolicy
from agents.rl import (
    ALGOS,
    HYPERPARAMS,
    HYPERPARAMS_FILE,
    ScaledDictExtractor,
    hyperparameters,
    load_hyperparameters,
    load_model,
    model_dir,
    train,
)

pytestmark = pytest.mark.rl

STEPS = 300


@pytest.fixture(scope="module")
def planner(lib18_coarse):
    return GraphPlannerPolicy.from_library(lib18_coarse).planner


def _observations(lib, n=16, seed=0):
    rng = np.random.default_rng(seed)
    (x0, x1), (y0, y1) = lib.bounds
    p = rng.uniform([x0, y0], [x1, y1], size=(n, 2)).astype(np.float32)
    g = rng.uniform([x0, y0], [x1, y1], size=(n, 2)).astype(np.float32)
    return {"observation": p, "achieved_goal": p.copy(), "desired_goal": g}


@pytest.mark.parametrize("algo", ALGOS)
def test_smoke_training_trains_and_round_trips(algo, lib18_coarse, planner, tmp_path):
    result = train(algo, lib18_coarse, planner, tmp_path / algo, timesteps=STEPS, seed=3,
                   eval_points=2, eval_episodes=2)
    model = result.model
    assert result.timesteps >= STEPS
    assert model._n_updates > 0  # gradient steps really happened
    curve = json.loads(result.curve_path.read_text())
    assert curve["algo"] == algo and len(curve["timesteps"]) >= 1
    assert all(0.0 <= s <= 1.0 for s in curve["success_rate"])
    assert (tmp_path / algo / "evaluations.npz").exists()
    obs = _observations(lib18_coarse)
    before, _ = model.predict(obs, deterministic=True)
    loaded = load_model(algo, result.model_path)
    after, _ = loaded.predict(obs, deterministic=True)
    assert before.shape == (16,)
    np.testing.assert_array_equal(before, after)
    single, _ = loaded.predict({k: v[0] for k, v in obs.items()}, deterministic=True)
    assert int(single) == int(before[0])


def test_same_seed_same_model(lib18_coarse, planner, tmp_path):
    a = train("dqn", lib18_coarse, planner, tmp_path / "a", timesteps=200, seed=1, eval_points=1,
              eval_episodes=1, progress_bar=True)  # the progress bar changes nothing
    b = train("dqn", lib18_coarse, planner, tmp_path / "b", timesteps=200, seed=1, eval_points=1,
              eval_episodes=1)
    for pa, pb in zip(a.model.policy.parameters(), b.model.policy.parameters(), strict=True):
        assert th.equal(pa, pb)


def test_progress_bar_stops_at_the_budget(lib18_coarse, planner, tmp_path, capsys):
    # PPO runs whole rollouts (8 envs × 32 steps here), so it goes past 300 steps; its bar
    # must not count past its total.
    result = train("ppo", lib18_coarse, planner, tmp_path, timesteps=STEPS, seed=0,
                   eval_points=1, eval_episodes=1, progress_bar=True)
    assert result.timesteps > STEPS
    bar = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert f"{STEPS}/{STEPS}" in bar and f"{result.timesteps}/" not in bar


def test_hyperparameters_in_one_place():
    assert set(HYPERPARAMS) == set(ALGOS)
    hp = hyperparameters("dqn-her")
    assert hp["model"]["replay_buffer_kwargs"]["copy_info_dict"] is True
    hp["model"]["learning_rate"] = 1.0  # a copy: the table is untouched
    assert HYPERPARAMS["dqn-her"]["model"]["learning_rate"] != 1.0
    with pytest.raises(ValueError, match="algorithm"):
        hyperparameters("sac")
    with pytest.raises(ValueError, match="algorithm"):
        model_dir("m", "a2c", 18, 0)


def test_hyperparameter_file_is_the_table():
    """The YAML (RL-Zoo style) is where the numbers live: its anchors and merge give DQN+HER
    exactly DQN's model plus the replay buffer, and class names become the classes."""
    from stable_baselines3 import HerReplayBuffer

    table = load_hyperparameters()
    assert table == HYPERPARAMS
    her, dqn = table["dqn-her"]["model"], table["dqn"]["model"]
    assert {k: v for k, v in her.items() if not k.startswith("replay_buffer")} == dqn
    assert her["replay_buffer_class"] is HerReplayBuffer
    assert dqn["policy_kwargs"]["features_extractor_class"] is ScaledDictExtractor
    assert table["ppo"]["env"]["n_envs"] == 8 and table["dqn"]["env"]["n_envs"] == 1
    assert HYPERPARAMS_FILE.read_text().count("learning_rate") == 2  # DQN's is written once


@pytest.mark.parametrize(("edit", "message"), [
    (lambda t: t.replace("ppo:", "sac:", 1), "exactly the algorithms"),
    (lambda t: t.replace("HerReplayBuffer", "os.system"), "unknown class 'os.system'"),
    (lambda t: t.replace("    max_episode_steps: 50     #", "    #"),
     "dqn.env.max_episode_steps must be a int"),
    (lambda t: t.replace("n_envs: 8", "n_envs: eight"), "ppo.env.n_envs must be a int"),
    (lambda t: t + "\n  [unclosed", "not valid YAML"),
    (lambda t: "", "exactly the algorithms"),
])
def test_bad_hyperparameter_files_are_named(tmp_path, edit, message):
    bad = tmp_path / "hp.yml"
    bad.write_text(edit(HYPERPARAMS_FILE.read_text()))
    with pytest.raises(ValueError) as err:
        load_hyperparameters(bad)
    assert str(bad) in str(err.value) and message in str(err.value)
    with pytest.raises(ValueError, match="cannot read hyperparameter file"):
        load_hyperparameters(tmp_path / "missing.yml")


def test_training_from_another_file(lib18_coarse, planner, tmp_path):
    """``train(hyperparams=...)`` uses the given settings: the network and the episode length
    of another file, recorded in curve.json."""
    other = tmp_path / "hp.yml"
    other.write_text(HYPERPARAMS_FILE.read_text().replace("net_arch: [128, 128]",
                                                          "net_arch: [16]")
                     .replace("max_episode_steps: 50     #", "max_episode_steps: 7     #"))
    hp = load_hyperparameters(other)["dqn"]
    result = train("dqn", lib18_coarse, planner, tmp_path / "m", timesteps=100, seed=0,
                   eval_points=1, eval_episodes=1, hyperparams=hp)
    shapes = [tuple(p.shape) for p in result.model.q_net.parameters()]
    # position, achieved and desired goal (6 inputs) → 16 → 100 actions
    assert shapes == [(16, 6), (16,), (100, 16), (100,)]
    assert result.model.get_env().envs[0].spec.max_episode_steps == 7
    assert result.curve["hyperparameters"]["model"]["policy_kwargs"]["net_arch"] == [16]
    assert HYPERPARAMS["dqn"]["model"]["policy_kwargs"]["net_arch"] == [128, 128]


def test_bad_inputs(lib18_coarse, planner, tmp_path):
    with pytest.raises(ValueError, match="timesteps"):
        train("dqn", lib18_coarse, planner, tmp_path, timesteps=0)
    with pytest.raises(ValueError, match="no model file"):
        load_model("ppo", tmp_path / "missing.zip")


def test_scaled_extractor_maps_bounds_to_unit_box():
    box = spaces.Box(np.array([-0.05, 0.018], np.float32), np.array([0.05, 0.11], np.float32))
    space = spaces.Dict({"observation": box, "desired_goal": box})
    ext = ScaledDictExtractor(space)
    low = {k: th.as_tensor(box.low)[None] for k in space.spaces}
    high = {k: th.as_tensor(box.high)[None] for k in space.spaces}
    assert th.allclose(ext(low), -th.ones(1, 4)) and th.allclose(ext(high), th.ones(1, 4))
    with pytest.raises(ValueError, match="bounded"):
        ScaledDictExtractor(spaces.Dict({"x": spaces.Box(-np.inf, np.inf, (2,))}))
