"""stable-baselines3 on T42Caging-v0: the VecEnv adapter, PPO and DQN + HER smoke runs."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from env_fixtures import bowl_library, uniform_library
from stable_baselines3 import DQN, PPO, HerReplayBuffer

from agents.sb3_vec_env import T42SB3VecEnv

pytestmark = pytest.mark.rl


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


def test_adapter_follows_sb3_conventions_and_matches_single_envs():
    """Autoreset inside the step, terminal_observation, TimeLimit.truncated, episode stats;
    trajectories equal to single envs seeded seed + i."""
    lib = uniform_library(3.0, cage_everywhere=False)
    n = 3
    venv = T42SB3VecEnv(n, library=lib, max_episode_steps=4)
    singles = [gym.make("T42Caging-v0", library=lib, max_episode_steps=4) for _ in range(n)]
    venv.seed(5)
    obs = venv.reset()
    sobs = [e.reset(seed=5 + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    returns = np.zeros(n)
    episodes = 0
    for _ in range(20):
        for i in range(n):
            np.testing.assert_array_equal(obs["observation"][i], sobs[i]["observation"])
        actions = rng.integers(0, 100, n)
        obs, rewards, dones, infos = venv.step(actions)
        assert rewards.dtype == np.float32 and dones.dtype == bool and len(infos) == n
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(int(actions[i]))
            returns[i] += r
            assert rewards[i] == np.float32(r) and dones[i] == (te or tr)
            assert infos[i]["TimeLimit.truncated"] == (tr and not te)
            assert infos[i]["dropped"] == info["dropped"]
            if dones[i]:
                episodes += 1
                np.testing.assert_array_equal(infos[i]["terminal_observation"]["observation"],
                                              o["observation"])
                assert infos[i]["episode"]["r"] == pytest.approx(returns[i])
                returns[i] = 0.0
                o, _ = env.reset()
            sobs[i] = o
    assert episodes > 0
    # env_method reaches the vectorised reward, once per requested index (as HER calls it).
    ag = np.zeros((7, 2)) + np.array([0.0, 0.03])
    out = venv.env_method("compute_reward", ag, ag, [{}] * 7, indices=[0])
    assert len(out) == 1 and out[0].shape == (7,)
    assert venv.get_attr("goal_tolerance") == [0.003] * n
    assert venv.env_is_wrapped(gym.Wrapper) == [False] * n
    with pytest.raises(ValueError, match="indices"):
        venv.env_method("compute_reward", ag, ag, [{}] * 7, indices=[n])


def test_adapter_renders_and_validates(bowl):
    venv = T42SB3VecEnv(2, library=bowl, render_mode="rgb_array")
    venv.reset()
    frames = venv.get_images()
    assert len(frames) == 2 and frames[0].dtype == np.uint8
    tiled = venv.render("rgb_array")
    assert tiled.ndim == 3 and tiled.shape[2] == 3 and tiled.size >= 2 * frames[0].size
    with pytest.raises(ValueError, match="SAME_STEP"):
        from t42_env.vector_env import T42CagingVectorEnv

        T42SB3VecEnv(vector_env=T42CagingVectorEnv(2, library=bowl))
    with pytest.raises(ValueError, match="set_attr"):
        venv.set_attr("drop_penalty", 2.0, indices=[0])
    venv.set_attr("drop_penalty", 2.0)
    assert venv.get_attr("drop_penalty", indices=[1]) == [2.0]


@pytest.mark.parametrize("bad", [[1.5, 2.7], [-0.5, 0.0], [0, 100], [True, False], [1, 2, 3]])
def test_adapter_rejects_what_the_plain_env_rejects(bowl, bad):
    """Fractional, negative or boolean actions are errors, never truncated to a valid index
    (1.5 → 1, −0.5 → 0), just as the plain env refuses each of them."""
    venv = T42SB3VecEnv(2, library=bowl)
    venv.reset()
    with pytest.raises(ValueError, match="action"):
        venv.step(np.array(bad))
    env = gym.make("T42Caging-v0", library=bowl)
    env.reset(seed=0)
    for value in bad:
        if not (isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 100):
            with pytest.raises(ValueError, match="action"):
                env.step(value)
    venv.step(np.array([1, 2]))  # still usable


def test_ppo_trains_saves_and_loads_on_the_adapter(bowl, tmp_path):
    venv = T42SB3VecEnv(4, library=bowl, max_episode_steps=20)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = PPO("MultiInputPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0,
                    device="cpu")
        model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    obs = venv.reset()
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "ppo")
    loaded = PPO.load(tmp_path / "ppo", env=venv, device="cpu")
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert venv.action_space.contains(after[0])


@pytest.mark.parametrize("vectorised", [False, True])
def test_dqn_with_her_trains_saves_and_loads(bowl, tmp_path, vectorised):
    """HER relabels through compute_reward: via DummyVecEnv (gym.make) and via the adapter."""
    if vectorised:
        env = T42SB3VecEnv(2, library=bowl, max_episode_steps=20)
    else:
        env = gym.make("T42Caging-v0", library=bowl, max_episode_steps=20)
    kwargs = {"replay_buffer_class": HerReplayBuffer,
              "replay_buffer_kwargs": {"n_sampled_goal": 4, "goal_selection_strategy": "future"},
              "learning_starts": 100, "buffer_size": 2000, "batch_size": 32, "seed": 0,
              "device": "cpu", "policy_kwargs": {"net_arch": [32]}}
    model = DQN("MultiInputPolicy", env, **kwargs)
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    buffer = model.replay_buffer
    assert isinstance(buffer, HerReplayBuffer) and buffer.size() > 0
    # Relabelled rewards agree with the env's own reward for the relabelled goals.
    samples = buffer.sample(64)
    unwrapped = env.venv if vectorised else env.unwrapped
    expect = unwrapped.compute_reward(samples.next_observations["achieved_goal"].numpy(),
                                      samples.observations["desired_goal"].numpy(), [{}] * 64)
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), expect.astype(np.float32))
    model.save(tmp_path / "dqn")
    loaded = DQN.load(tmp_path / "dqn", env=env, device="cpu")
    obs = env.reset() if vectorised else env.reset(seed=0)[0]
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0],
                                  loaded.predict(obs, deterministic=True)[0])
