"""T42Caging-v0: registration, API checkers, spaces, rewards, episodes, options, rendering."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from env_fixtures import bowl_centres, bowl_library, uniform_library
from env_fixtures import real_library as real_library_
from gymnasium.utils.env_checker import check_env

import t42_env
from t42_env.env import T42CagingEnv
from t42_env.rendering import COLORS, world_to_pixel


@pytest.fixture(scope="module")
def bowl():
    return bowl_library()


@pytest.fixture(scope="module")
def real_library():
    return real_library_()


def test_registration_is_idempotent_and_uses_strings():
    spec = gym.spec("T42Caging-v0")
    assert spec.entry_point == "t42_env.env:T42CagingEnv"
    assert spec.vector_entry_point == "t42_env.vector_env:T42CagingVectorEnv"
    assert spec.max_episode_steps == 100
    t42_env.register_envs()  # a second registration is a no-op, not a warning or an error
    assert gym.spec("T42Caging-v0") is spec


@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_gymnasium_and_sb3_checkers_pass_without_warnings(bowl, reward_type):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("T42Caging-v0", library=bowl, reward_type=reward_type,
                   render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)


def test_checkers_pass_on_the_physical_library(real_library):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("T42Caging-v0", library=real_library)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    (x0, x1), (y0, y1) = real_library.bounds
    box = env.observation_space["observation"]
    np.testing.assert_allclose(box.low, [x0, y0], rtol=1e-6)
    np.testing.assert_allclose(box.high, [x1, y1], rtol=1e-6)


def test_spaces_and_info_keys(bowl):
    env = gym.make("T42Caging-v0", library=bowl)
    assert env.action_space == gym.spaces.Discrete(100)
    assert set(env.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    obs, info = env.reset(seed=1)
    assert {"is_success", "dropped", "actuation", "distance"} <= set(info)
    np.testing.assert_array_equal(obs["observation"], obs["achieved_goal"])
    before = info["actuation"]
    np.testing.assert_allclose(before, bowl.actuations[info["action"]])
    obs, _reward, _terminated, _truncated, info = env.step(37)
    # The servos ramp toward (0.4, 0.8) at the hand's rate: each finger gets there or moves
    # exactly rate × T toward it.
    reach = bowl.hand.actuation_rate * 0.2
    target = np.array([0.4, 0.8])
    expect = np.where(np.abs(target - before) <= reach, target,
                      before + np.sign(target - before) * reach)
    np.testing.assert_allclose(info["actuation"], expect, rtol=0, atol=1e-12)
    assert info["action"] == 37
    assert info["distance"] == pytest.approx(
        float(np.linalg.norm(obs["achieved_goal"].astype(float) - obs["desired_goal"])))


@pytest.mark.parametrize(("ramp", "pinned"), [(True, 349.79433807865576),
                                                (False, 358.4932708732094)])
def test_a_seeded_trajectory_is_pinned(bowl, ramp, pinned):
    """300 random steps of seed 11 give the numbers recorded before issue 9's speed-up (the
    kernel compiled without reference counting, the env's scalar paths): speed work must not
    move a trajectory by a single bit. A deliberate change of the physics updates them."""
    env = gym.make("T42Caging-v0", library=bowl, actuation_ramp=ramp)
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(5)
    rows = []
    for _ in range(300):
        obs, r, te, tr, info = env.step(int(rng.integers(100)))
        rows.append([*env.unwrapped.dynamics.true_position, *obs["observation"],
                     *info["actuation"], info["distance"], r])
        if te or tr:
            obs, _ = env.reset()
            rows.append([*env.unwrapped.dynamics.true_position, *obs["observation"],
                         *obs["desired_goal"], 0.0, 0.0])
    assert len(rows) == 303
    assert float(np.array(rows).sum()) == pinned


def test_seeded_determinism(bowl):
    def rollout(seed):
        env = gym.make("T42Caging-v0", library=bowl)
        obs, _ = env.reset(seed=seed)
        out = [obs["observation"], obs["desired_goal"]]
        rng = np.random.default_rng(0)
        for _ in range(30):
            obs, _r, te, tr, _ = env.step(int(rng.integers(100)))
            out.append(obs["observation"])
            if te or tr:
                obs, _ = env.reset()
                out.append(obs["desired_goal"])
        return np.array(out)

    np.testing.assert_array_equal(rollout(11), rollout(11))
    assert not np.array_equal(rollout(11), rollout(12))


def test_compute_reward_batched_shapes_and_values(bowl):
    for reward_type in ("sparse", "dense"):
        env = T42CagingEnv(library=bowl, reward_type=reward_type, goal_tolerance=0.003,
                           drop_penalty=2.0)
        goal = np.array([0.0, 0.04])
        ach = goal + np.array([[0.001, 0.0], [0.0, 0.004], [0.002, 0.0]])
        des = np.broadcast_to(goal, ach.shape)
        infos = np.array([{}, {"dropped": False}, {"dropped": True}])
        r = env.compute_reward(ach, des, infos)
        assert r.shape == (3,)
        if reward_type == "sparse":
            np.testing.assert_array_equal(r, [1.0, 0.0, -2.0])
        else:
            np.testing.assert_allclose(r, [-0.1, -0.4, -0.2 - 2.0])
        assert np.shape(env.compute_reward(ach[0], des[0], {})) == ()
        # HER relabels large float32 batches with empty infos.
        big = env.compute_reward(ach[[0] * 256].astype(np.float32), des[[0] * 256],
                                 [{}] * 256)
        assert big.shape == (256,)


def test_constant_action_reaches_that_maps_minimum_as_success(bowl):
    """Goal at map 44's minimum, action 44 repeated: success, and the reward says so."""
    c = bowl_centres()[44]
    env = gym.make("T42Caging-v0", library=bowl, friction_force=0.0, observation_noise=0.0)
    env.reset(seed=0, options={"start": [0.01, 0.055], "goal": c})
    for _ in range(30):
        _obs, reward, terminated, _truncated, info = env.step(44)
        if terminated:
            break
    assert terminated and info["is_success"] and not info["dropped"] and reward == 1.0
    assert info["distance"] <= 0.003


def test_pushed_out_of_the_cage_ends_as_dropped():
    lib = uniform_library(20.0, cage_everywhere=False)
    env = gym.make("T42Caging-v0", library=lib, drop_penalty=1.5)
    env.reset(seed=0, options={"start": [0.008, 0.03], "goal": [-0.02, 0.03]})
    obs, reward, terminated, truncated, info = env.step(5)
    assert terminated and not truncated
    assert info["dropped"] and not info["is_success"]
    assert reward == -1.5
    assert env.observation_space.contains(obs)


def test_truncation_by_registered_episode_length(bowl):
    env = gym.make("T42Caging-v0", library=bowl, max_episode_steps=3)
    c = bowl_centres()
    env.reset(seed=0, options={"start": c[0], "goal": c[99]})
    flags = [env.step(0)[2:4] for _ in range(3)]  # holding still at c_0, far from the goal
    assert flags == [(False, False), (False, False), (False, True)]


def test_reset_draws_caged_starts_and_distinct_goals(bowl):
    env = T42CagingEnv(library=bowl, goal_tolerance=0.003)
    for seed in range(40):
        env.reset(seed=seed)
        start = env.dynamics.position
        assert bowl.is_caged(np.arange(100), np.broadcast_to(start, (100, 2))).any()
        assert bowl.caged_any[tuple(np.rint((env.goal - [bowl.xs[0], bowl.ys[0]]) / 0.001)
                                    .astype(int))]
        assert np.linalg.norm(env.goal - start) > 0.003


def test_reachable_goals_need_a_checker_or_a_sampler(bowl):
    env = T42CagingEnv(library=bowl)
    with pytest.raises(ValueError, match="goal_sampler or a reachable_goal_fn"):
        env.reset(seed=0, options={"require_reachable_goal": True})
    # A checker: only goals to the right of the start count as reachable.
    calls = []

    def right_of(start, goal):
        calls.append(1)
        return bool(goal[0] > start[0])

    env = T42CagingEnv(library=bowl, reachable_goal_fn=right_of)
    for seed in range(10):
        env.reset(seed=seed, options={"require_reachable_goal": True,
                                      "start": [-0.01, 0.04]})
        assert env.goal[0] > -0.01
    assert calls
    with pytest.raises(ValueError, match="not reachable"):
        env.reset(options={"require_reachable_goal": True, "start": [0.0, 0.04],
                           "goal": [-0.01, 0.04]})
    # A sampler is used as is.
    env = T42CagingEnv(library=bowl, goal_sampler=lambda rng, start: start + np.array([0.0, 0.005]),
                       require_reachable_goal=True)
    env.reset(seed=0, options={"start": [0.0, 0.04]})
    np.testing.assert_allclose(env.goal, [0.0, 0.045])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"reward_type": "shaped"}, "reward_type"),
        ({"goal_tolerance": 0.0}, "goal_tolerance"),
        ({"drop_penalty": -1.0}, "drop_penalty"),
        ({"control_period": -0.1}, "control_period"),
        ({"render_mode": "human"}, "render_mode"),
        ({"backend": "robot"}, "backend must be one of"),
        ({"library": "maps.npz"}, "EnergyMapLibrary"),
        # Meaningless for a T42: bounded, not accepted (nor left to hang the flow).
        ({"process_noise": 5}, r"process_noise must be ≤ 1 "),
        ({"observation_noise": 1.0}, r"observation_noise must be ≤ 0.01 m"),
        ({"control_period": 1e6}, r"control_period must be ≤ 10 s"),
        ({"max_speed": 1e3}, "integration sub-steps"),
        ({"process_noise": "0.1"}, "process_noise must be a finite number"),
    ],
)
def test_bad_arguments_raise(bowl, kwargs, match):
    kwargs = {"library": bowl, **kwargs}
    with pytest.raises(ValueError, match=match):
        T42CagingEnv(**kwargs)
    if "backend" not in kwargs:  # the vector env simulates only (its own error)
        with pytest.raises(ValueError, match=match):
            gym.make_vec("T42Caging-v0", num_envs=2, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"hand": "x"}, "hand must be a HandParams"),
     ({"object_radius": "0.018"}, "object_radius must be a number in m"),
     ({"object_radius": True}, "object_radius must be a number in m")],
)
def test_bad_hand_or_radius_raise_before_any_build(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("T42Caging-v0", **kwargs)


def test_goal_option_must_be_caged(bowl):
    env = T42CagingEnv(library=bowl)
    # Inside the grid (x ±30 mm, y 10–70 mm) but outside the caged disk (25 mm about (0, 40)).
    with pytest.raises(ValueError, match=r"options\['goal'\].*not caged under any map"):
        env.reset(seed=0, options={"goal": [0.029, 0.069]})
    venv = gym.make_vec("T42Caging-v0", num_envs=2, library=bowl)
    with pytest.raises(ValueError, match="not caged under any map"):
        venv.reset(seed=0, options={"goal": [0.029, 0.069]})
    obs, _ = env.reset(seed=0, options={"goal": [0.0, 0.05]})
    np.testing.assert_allclose(obs["desired_goal"], [0.0, 0.05], atol=1e-7)


def test_bad_actions_and_options_raise(bowl):
    env = T42CagingEnv(library=bowl)
    env.reset(seed=0)
    for bad in (100, -1, 2.0, "3", True, np.array([1, 2])):
        with pytest.raises(ValueError, match=r"Discrete\(100\)"):
            env.step(bad)
    env.step(np.int32(5))
    env.step(np.array(7))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"goal_xy": [0, 0.04]})
    with pytest.raises(ValueError, match="not caged"):
        env.reset(options={"start": [0.029, 0.011]})
    with pytest.raises(ValueError, match="inside"):
        env.reset(options={"goal": [0.5, 0.04]})


def test_render_draws_object_goal_fingers_and_map(bowl, real_library):
    for lib in (bowl, real_library):  # synthetic: NaN finger angles → free-finger fallback
        env = gym.make("T42Caging-v0", library=lib, render_mode="rgb_array",
                       observation_noise=0.0)
        env.reset(seed=3)
        img = env.render()
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        u = env.unwrapped
        r, c = world_to_pixel(lib, u.render_size, u.dynamics.position)
        assert tuple(img[r, c]) == COLORS["object"]
        r, c = world_to_pixel(lib, u.render_size, u.goal)
        assert tuple(img[r, c]) == COLORS["goal"]
        assert (img == COLORS["finger"]).all(axis=-1).sum() > 100
        assert (img == COLORS["contour"]).all(axis=-1).sum() > 50
        assert env.metadata["render_fps"] == 5
    # Another action shows another map.
    env = gym.make("T42Caging-v0", library=bowl, render_mode="rgb_array")
    env.reset(seed=3)
    a = env.render()
    env.unwrapped._action = 99
    assert not np.array_equal(a, env.render())


def test_start_without_reachable_goal_is_redrawn(bowl):
    """A drawn start from which nothing is reachable is replaced, not an error; the same seed
    gives the same task."""
    from t42_env.task import T42Task

    def reachable(s, g):  # only starts left of x = 0 have reachable goals (to their right)
        return s[0] < 0.0 and g[0] > s[0]

    tasks = []
    for _ in range(2):
        rng = np.random.default_rng(11)
        task = T42Task(goal_tolerance=0.003, require_reachable_goal=True,
                       reachable_goal_fn=reachable)
        tasks.append([task.sample(bowl, rng) for _ in range(20)])
    assert all(s[0] < 0.0 and g[0] > s[0] for s, g in tasks[0])
    np.testing.assert_array_equal(np.array(tasks[0]), np.array(tasks[1]))

    def never(rng, s):
        return None

    with pytest.raises(ValueError, match="no goal satisfying the constraints"):
        T42Task(goal_tolerance=0.003, goal_sampler=never).sample(bowl, np.random.default_rng(0))
