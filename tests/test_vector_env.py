"""T42CagingVectorEnv: make_vec, autoreset modes, and step-by-step equality with N single envs."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from env_fixtures import bowl_library, real_library, uniform_library
from gymnasium.vector import AutoresetMode

from t42_env.vector_env import T42CagingVectorEnv


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


@pytest.fixture(scope="module")
def leaky():
    """A push toward an open side: drops happen within a few steps."""
    return uniform_library(3.0, cage_everywhere=False)


def test_make_vec_uses_the_native_entry_point(bowl):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. a missing autoreset_mode would warn
        envs = gym.make_vec("T42Caging-v0", num_envs=5, library=bowl)
    assert isinstance(envs, T42CagingVectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert envs.max_episode_steps == 100  # from the registration
    assert envs.action_space == gym.spaces.MultiDiscrete([100] * 5)
    obs, info = envs.reset(seed=0)
    assert envs.observation_space.contains(obs)
    assert info["is_success"].shape == (5,)
    obs, r, te, tr, info = envs.step(envs.action_space.sample())
    assert r.shape == te.shape == tr.shape == (5,)
    assert envs.observation_space.contains(obs)
    assert gym.make_vec("T42Caging-v0", num_envs=2, library=bowl,
                        max_episode_steps=7).max_episode_steps == 7


@pytest.mark.parametrize("which", ["bowl", "leaky", "physical"])
def test_vector_env_equals_n_single_envs_step_by_step(which, bowl, leaky):
    """Seeds s + i, the same actions: identical observations, rewards, ends and infos, through
    successes, drops, truncations and NEXT_STEP autoresets."""
    lib = {"bowl": bowl, "leaky": leaky}.get(which) or real_library()
    n, seed, horizon = 6, 123, 4
    kwargs = {"library": lib, "goal_tolerance": 0.006, "process_noise": 0.3}
    venv = gym.make_vec("T42Caging-v0", num_envs=n, max_episode_steps=horizon, **kwargs)
    singles = [gym.make("T42Caging-v0", max_episode_steps=horizon, **kwargs) for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    sobs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    needs_reset = [False] * n
    rng = np.random.default_rng(0)
    ends = {"success": 0, "dropped": 0, "truncated": 0}
    for _ in range(40):
        for i in range(n):
            for key in sobs[i]:
                np.testing.assert_array_equal(vobs[key][i], sobs[i][key])
        actions = rng.integers(0, 100, n)
        vobs, vr, vte, vtr, vinfo = venv.step(actions)
        for i, env in enumerate(singles):
            if needs_reset[i]:
                sobs[i], _ = env.reset()
                assert vr[i] == 0.0 and not vte[i] and not vtr[i]
                needs_reset[i] = False
                continue
            sobs[i], r, te, tr, info = env.step(int(actions[i]))
            assert (vr[i], vte[i], vtr[i]) == (r, te, tr)
            for key in ("is_success", "dropped", "distance", "action"):
                assert vinfo[key][i] == info[key]
            np.testing.assert_array_equal(vinfo["actuation"][i], info["actuation"])
            ends["success"] += info["is_success"]
            ends["dropped"] += info["dropped"]
            ends["truncated"] += tr
            needs_reset[i] = te or tr
    exercised = [k for k, v in ends.items() if v]
    assert "truncated" in exercised and len(exercised) >= 2, ends


def test_same_step_autoreset_matches_single_envs(leaky):
    n, seed = 4, 7
    venv = T42CagingVectorEnv(n, library=leaky, max_episode_steps=5,
                              autoreset_mode=AutoresetMode.SAME_STEP)
    singles = [gym.make("T42Caging-v0", library=leaky, max_episode_steps=5) for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(vobs["observation"][i],
                                      e.reset(seed=seed + i)[0]["observation"])
    rng = np.random.default_rng(1)
    finished = 0
    for _ in range(25):
        actions = rng.integers(0, 100, n)
        vobs, vr, vte, vtr, vinfo = venv.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(int(actions[i]))
            assert (vr[i], vte[i], vtr[i]) == (r, te, tr)
            if te or tr:
                finished += 1
                assert vinfo["_final_obs"][i]
                np.testing.assert_array_equal(vinfo["final_obs"]["observation"][i],
                                              o["observation"])
                assert vinfo["final_info"]["dropped"][i] == info["dropped"]
                o, _ = env.reset()
            np.testing.assert_array_equal(vobs["observation"][i], o["observation"])
            np.testing.assert_array_equal(vobs["desired_goal"][i], o["desired_goal"])
    assert finished > 0


def test_compute_reward_matches_the_single_env(bowl):
    venv = T42CagingVectorEnv(3, library=bowl, reward_type="dense")
    single = gym.make("T42Caging-v0", library=bowl, reward_type="dense").unwrapped
    a = np.random.default_rng(0).uniform(-0.01, 0.01, (50, 2)) + np.array([0.0, 0.04])
    d = np.broadcast_to([0.0, 0.04], a.shape)
    np.testing.assert_array_equal(venv.compute_reward(a, d, [{}] * 50),
                                  single.compute_reward(a, d, [{}] * 50))


def test_reset_options_and_render(bowl):
    venv = T42CagingVectorEnv(3, library=bowl, render_mode="rgb_array", observation_noise=0.0)
    starts = np.array([[0.0, 0.04], [0.005, 0.03], [-0.01, 0.05]])
    obs, _ = venv.reset(seed=0, options={"start": starts, "goal": [0.0, 0.05]})
    np.testing.assert_allclose(obs["observation"], starts, rtol=1e-6)
    np.testing.assert_allclose(obs["desired_goal"], np.tile([0.0, 0.05], (3, 1)), rtol=1e-6)
    frames = venv.render()
    assert len(frames) == 3 and frames[0].dtype == np.uint8 and frames[0].shape[2] == 3


def test_bad_arguments_raise(bowl):
    with pytest.raises(ValueError, match="num_envs"):
        T42CagingVectorEnv(0, library=bowl)
    with pytest.raises(ValueError, match="max_episode_steps"):
        T42CagingVectorEnv(2, library=bowl, max_episode_steps=0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        T42CagingVectorEnv(2, library=bowl, autoreset_mode="Sometimes")
    with pytest.raises(ValueError, match="backend must be 'sim'"):
        T42CagingVectorEnv(2, library=bowl, backend="hardware")
    venv = T42CagingVectorEnv(2, library=bowl)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros(2, dtype=int))
    venv.reset(seed=0)
    for bad in (np.array([0, 100]), np.zeros(3, dtype=int), np.array([0.0, 1.0])):
        with pytest.raises(ValueError, match="MultiDiscrete"):
            venv.step(bad)
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        venv.reset(options={"start": np.zeros((3, 2))})
