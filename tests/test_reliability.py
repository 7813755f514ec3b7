"""The library-side guards behind the bad-input table: the one memory guard, the lock that leaves
no file, the sealed (keyed, checksummed) cache files, hyperparameters checked against SB3's
constructor before anything is written, and an episode's start and goal."""

from __future__ import annotations

import json
import pickle
import threading
import warnings

import gymnasium as gym
import numpy as np
import pytest

import t42_env  # registers T42Caging-v0 (and t42_env.memory below)
import t42_env.memory
from experiments.parallel import ResultStore
from t42_env.files import exclusive_lock, seal, unseal
from t42_env.memory import MemoryBudgetError, check_memory
from t42_env.testing import attractor_library
from t42_env.vector_env import BYTES_PER_SUB_ENV, T42CagingVectorEnv


# ---------------------------------------------------------------------------- memory guard
def test_memory_guard_refuses_with_the_estimate_and_survives_pickling(monkeypatch):
    monkeypatch.setattr(t42_env.memory, "physical_memory", lambda: 8 * 2**30)
    assert check_memory(3 * 2**30, "a thing") == 3 * 2**30
    with pytest.raises(MemoryBudgetError) as info:
        check_memory(5 * 2**30, "--size 5", advice="ask for less")
    assert str(info.value) == ("--size 5 needs ≈ 5.0 GB of memory, more than half of this "
                               "machine's 8.0 GB; ask for less")
    assert isinstance(info.value, ValueError)  # the CLI's one-line error
    again = pickle.loads(pickle.dumps(info.value))  # crosses a Ray worker's boundary
    assert (str(again), again.need, again.have) == (str(info.value), 5 * 2**30, 8 * 2**30)
    said: list[str] = []
    check_memory(3 * 2**30, "a big thing", announce=said.append)
    assert said == ["a big thing needs ≈ 3.0 GB of memory"]


def test_vector_env_refuses_sub_envs_before_allocating(monkeypatch):
    # 1 MB of "memory": 1000 sub-envs (3 MB) must be refused, 100 (0.3 MB) allowed.
    monkeypatch.setattr(t42_env.memory, "physical_memory", lambda: 2**20)
    lib = attractor_library(spacing=0.004)
    with pytest.raises(MemoryBudgetError, match="a vector env of num_envs=1000 sub-envs needs"):
        T42CagingVectorEnv(1000, library=lib)
    assert T42CagingVectorEnv(100, library=lib).num_envs == 100
    assert 100 * BYTES_PER_SUB_ENV < 2**19 < 1000 * BYTES_PER_SUB_ENV


# ---------------------------------------------------------------------------- the lock
def test_lock_file_is_removed_and_holders_never_overlap(tmp_path):
    lock = tmp_path / "x.lock"
    inside, most, rounds = [0], [0], 25
    guard = threading.Lock()

    def worker() -> None:
        for _ in range(rounds):
            with exclusive_lock(lock):
                with guard:
                    inside[0] += 1
                    most[0] = max(most[0], inside[0])
                assert lock.exists()  # held: the path names the held file
                with guard:
                    inside[0] -= 1

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1
    assert not lock.exists()


def test_a_refused_build_leaves_no_lock(tmp_path, hand):
    from t42_env import EnergyMapLibrary

    with pytest.raises(ValueError, match="nowhere"):
        EnergyMapLibrary.cached(hand, 0.1, grid_spacing=0.004, cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- sealed files
def test_seal_round_trips_and_names_what_is_wrong():
    doc = json.loads(json.dumps(seal("k" * 64, {"a": (1, 2.5), 3: float("nan")})))
    assert unseal(doc, "k" * 64)["a"] == [1, 2.5]
    with pytest.raises(ValueError, match="stored for key"):
        unseal(doc, "j" * 64)
    doc["payload"]["a"][1] = 2.6
    with pytest.raises(ValueError, match="fails its checksum"):
        unseal(doc, "k" * 64)
    with pytest.raises(ValueError, match="not a checksummed cache file"):
        unseal({"a": 1}, "k" * 64)


def test_result_store_reports_a_damaged_file_and_recomputes(tmp_path):
    store = ResultStore(tmp_path, what="a test result")
    assert store.get("k1") is None  # missing: silently none
    store.put("k1", {"y": 1.5})
    assert store.get("k1") == {"y": 1.5}
    path = store.path("k1")
    edited = json.loads(path.read_text())
    edited["payload"]["y"] = 9.0
    for text, reason in ((json.dumps(edited), "fails its checksum"),
                         (path.read_text()[:20], "unusable"),
                         (json.dumps({"y": 1.5}), "not a checksummed"),
                         (json.dumps(seal("k2", {"y": 1.5})), "stored for key")):
        path.write_text(text)
        with pytest.warns(UserWarning, match=f"recomputing a test result: stored file {path}"
                                             f".*{reason}"):
            assert store.get("k1") is None


# ---------------------------------------------------------------------------- hyperparameters
def test_hyperparameter_typo_names_the_key_and_the_closest_argument(tmp_path):
    from agents.rl import HYPERPARAMS_FILE, load_hyperparameters

    bad = tmp_path / "hp.yml"
    bad.write_text(HYPERPARAMS_FILE.read_text().replace("gae_lambda:", "gae_lamda:"))
    with pytest.raises(ValueError, match=r"hp.yml: ppo.model.gae_lamda: not an argument of "
                                         r"stable-baselines3's PPO \(did you mean 'gae_lambda'"):
        load_hyperparameters(bad)


def test_bad_settings_are_refused_by_the_constructor_before_a_model_dir(tmp_path):
    from agents.policies import GraphPlannerPolicy
    from agents.rl import check_hyperparameters, hyperparameters, train

    hp = hyperparameters("ppo")
    hp["model"]["learning_rate"] = -1
    with pytest.raises(ValueError, match=r"f.yml: ppo.model: stable-baselines3's PPO refuses "
                                         r"these settings \(ValueError: Invalid learning rate"):
        check_hyperparameters("ppo", hp, where="f.yml: ppo")
    lib = attractor_library(spacing=0.004)
    planner = GraphPlannerPolicy.from_library(lib, node_step=0.004).planner
    with pytest.raises(ValueError, match="Invalid learning rate"):
        train("ppo", lib, planner, tmp_path / "model", timesteps=16, hyperparams=hp)
    assert not (tmp_path / "model").exists()


# ---------------------------------------------------------------------------- start and goal
def test_a_given_goal_gets_a_start_farther_than_eta():
    lib = attractor_library(spacing=0.004)
    env = gym.make("T42Caging-v0", library=lib, goal_tolerance=0.03, observation_noise=0.0)
    goal = np.array([0.0, 0.06])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for seed in range(20):
            _, info = env.reset(seed=seed, options={"goal": goal})
            assert info["distance"] > 0.03 and not info["is_success"]
