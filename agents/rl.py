"""stable-baselines3 agents on ``T42Caging-v0``: DQN, DQN + HER and PPO.

Hyperparameters live in one file, ``agents/hyperparams.yml`` (RL Zoo style: per algorithm the
constructor keyword arguments plus the few environment settings; :data:`HYPERPARAMS` is its
table), so every run of an algorithm uses the same numbers and a reader finds them in one
place. None was tuned on the evaluation tasks; they are SB3/RL-Zoo defaults for small discrete
goal tasks, scaled to small budgets.

Training and evaluation use the same task distribution as the comparison's reachable task set:
start uniform over the caged workspace, goal reachable in the paper's energy-gradient graph,
sparse reward (1 on success, −1 on a drop). The networks see positions scaled to [−1, 1] by the
observation space's bounds (:class:`ScaledDictExtractor`): raw metres (≈0.02–0.1) are badly
conditioned inputs, and scaling inside the policy leaves the env, its rewards and HER's
relabelling untouched.

:func:`train` writes ``model.zip``, ``evaluations.npz`` (SB3's EvalCallback log, with success
rates) and ``curve.json`` (the learning curve) into one directory; :func:`load_model` reads a
model back.
"""

from __future__ import annotations

import copy
import inspect
import json
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN, PPO, HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

import t42_env  # noqa: F401  (registers T42Caging-v0)
from agents.evaluation import ReachableGoalSampler
from agents.planner import GraphPlanner
from t42_env.maps import EnergyMapLibrary
from t42_env.registration import DEFAULT_MAX_EPISODE_STEPS, ENV_ID

QUICK_TIMESTEPS = 20_000
"""Default training budget (env steps): minutes on 2 shared CPU cores."""
BIG_TIMESTEPS = 300_000
"""Budget behind ``--big``."""


class ScaledDictExtractor(BaseFeaturesExtractor):
    """Concatenate the Dict observation's Box entries, each mapped affinely from its bounds to
    [−1, 1] (the T42 boxes are bounded: the map grid)."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        keys = sorted(observation_space.spaces)
        lows, highs = [], []
        for k in keys:
            box = observation_space.spaces[k]
            if not (isinstance(box, spaces.Box) and np.all(np.isfinite(box.low))
                    and np.all(np.isfinite(box.high)) and np.all(box.high > box.low)):
                raise ValueError(f"observation entry {k!r} must be a bounded Box")
            lows.append(box.low.ravel())
            highs.append(box.high.ravel())
        low = np.concatenate(lows).astype(np.float32)
        high = np.concatenate(highs).astype(np.float32)
        super().__init__(observation_space, features_dim=int(low.size))
        self.keys = keys
        self.register_buffer("centre", th.as_tensor((high + low) / 2))
        self.register_buffer("half_range", th.as_tensor((high - low) / 2))

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        x = th.cat([th.flatten(observations[k], start_dim=1) for k in self.keys], dim=1)
        return (x - self.centre) / self.half_range


class TqdmProgress(BaseCallback):
    """A tqdm progress bar over env steps. SB3's own ``progress_bar=True`` needs ``rich``, which
    the project does not depend on; tqdm is already a dependency."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = int(total)
        self.bar: Any = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.total, unit="step", desc="training")

    def _on_step(self) -> bool:
        # PPO collects whole rollouts, so it may run past the budget: the bar stops at it.
        self.bar.update(min(self.num_timesteps, self.total) - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


HYPERPARAMS_FILE = Path(__file__).with_name("hyperparams.yml")
"""The hyperparameter file (RL-Zoo style YAML): per algorithm ``env`` and ``model``."""
_CLASSES: dict[str, type[BaseAlgorithm]] = {"dqn": DQN, "dqn-her": DQN, "ppo": PPO}
"""The SB3 class behind each algorithm name (the file's top-level keys)."""
_NAMED: dict[str, type] = {"HerReplayBuffer": HerReplayBuffer,
                           "ScaledDictExtractor": ScaledDictExtractor}
"""The classes a hyperparameter file may name (``*_class`` keys): no code runs from a file."""
_ENV_KEYS = {"n_envs": int, "reward_type": str, "max_episode_steps": int}


def load_hyperparameters(path: str | Path = HYPERPARAMS_FILE) -> dict[str, dict[str, Any]]:
    """Read a hyperparameter file: ``{algo: {"env": {...}, "model": {...}}}`` for every
    algorithm, the ``*_class`` names resolved to classes. A missing or malformed file, an
    unknown algorithm or class, or missing env settings give a ``ValueError`` naming the file."""
    import yaml

    p = Path(path)
    try:
        table = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read hyperparameter file {p}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"hyperparameter file {p} is not valid YAML: {exc}") from None
    if not isinstance(table, dict) or set(table) != set(_CLASSES):
        got = sorted(table) if isinstance(table, dict) else type(table).__name__
        raise ValueError(f"hyperparameter file {p} must have exactly the algorithms "
                         f"{sorted(_CLASSES)}, got {got}")
    out: dict[str, dict[str, Any]] = {}
    for algo, entry in table.items():
        if not (isinstance(entry, dict) and set(entry) == {"env", "model"}
                and all(isinstance(entry[k], dict) for k in entry)):
            raise ValueError(f"{p}: {algo} must have the mappings 'env' and 'model'")
        env = entry["env"]
        for key, kind in _ENV_KEYS.items():
            if not isinstance(env.get(key), kind) or isinstance(env.get(key), bool):
                raise ValueError(f"{p}: {algo}.env.{key} must be a {kind.__name__}, got "
                                 f"{env.get(key)!r}")
        if set(env) - set(_ENV_KEYS):
            raise ValueError(f"{p}: {algo}.env has unknown settings "
                             f"{sorted(set(env) - set(_ENV_KEYS))}")
        if "policy" not in entry["model"]:
            raise ValueError(f"{p}: {algo}.model must name its 'policy'")
        model = _resolve_classes(entry["model"], f"{p}: {algo}.model")
        check_model_settings(algo, model, env["n_envs"], f"{p}: {algo}")
        out[algo] = {"env": copy.deepcopy(env), "model": model}
    return out


REPLAY_BYTES_PER_TRANSITION = 200
"""Memory of one replay-buffer transition, bytes: an upper estimate (observation and next
observation dicts of ≤ 8 float32, action, reward, flags: ≈ 90 B; HER adds episode indices and a
reference to the info dict)."""
ROLLOUT_BYTES_PER_STEP = 100
"""Memory of one PPO rollout-buffer entry (per step and sub-env), bytes: an upper estimate
(observation dict, action, reward, value, log-probability, advantage, return: ≈ 55 B)."""


def check_model_settings(algo: str, model: dict[str, Any], n_envs: int, where: str) -> None:
    """The cheap checks of one algorithm's ``model`` keyword arguments, before any work: each
    key is an argument of its SB3 constructor (else ``ValueError`` naming it and the closest
    one), and its buffers fit this machine's memory (:func:`t42_env.memory.check_memory`)."""
    import difflib

    from t42_env.env import BYTES_PER_ENV
    from t42_env.memory import check_memory
    from t42_env.vector_env import BYTES_PER_SUB_ENV

    cls = _CLASSES[algo]
    known = [n for n in inspect.signature(cls.__init__).parameters if n not in ("self", "env")]
    for key in model:
        if key not in known:
            near = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ValueError(f"{where}.model.{key}: not an argument of stable-baselines3's "
                             f"{cls.__name__}{hint}")
    if not (isinstance(n_envs, int) and not isinstance(n_envs, bool) and n_envs >= 1):
        raise ValueError(f"{where}.env.n_envs must be a positive integer, got {n_envs!r}")
    # PPO steps the batched vector env, the others one full env each (make_train_env).
    per_env = BYTES_PER_SUB_ENV if algo == "ppo" else BYTES_PER_ENV
    check_memory(n_envs * per_env, f"{where}.env.n_envs {n_envs}",
                 advice="use fewer envs")
    for key, per in (("buffer_size", REPLAY_BYTES_PER_TRANSITION),
                     ("n_steps", ROLLOUT_BYTES_PER_STEP * n_envs)):
        size = model.get(key)
        if isinstance(size, int) and not isinstance(size, bool):
            check_memory(size * per, f"{where}.model.{key} {size}: its buffer",
                         advice=f"use a smaller {key}")


def check_hyperparameters(algo: str, hyperparams: dict[str, dict[str, Any]],
                          where: str = "hyperparameters") -> None:
    """``hyperparams`` (``{"env", "model"}`` of ``algo``) checked against the SB3 constructor
    itself, before any work or file: :func:`check_model_settings`, then the model built on a
    small synthetic library's training env (its own checks run: a negative learning rate, a
    bad ``policy_kwargs``). ``ValueError`` naming ``where`` and the constructor's reason."""
    from agents.policies import GraphPlannerPolicy
    from t42_env.testing import attractor_library

    _check_algo(algo)
    env, model = hyperparams["env"], dict(hyperparams["model"])
    check_model_settings(algo, model, env.get("n_envs", 1), where)
    library = attractor_library(spacing=0.004)
    planner = GraphPlannerPolicy.from_library(library, node_step=0.004).planner
    _build_model(algo, model, make_train_env(algo, library, planner, seed=0, settings=env),
                 where, seed=0)


def _build_model(algo: str, model_kwargs: dict[str, Any], venv: VecEnv, where: str, *,
                 seed: int, verbose: int = 0) -> BaseAlgorithm:
    """``algo``'s SB3 model on ``venv``; whatever its constructor refuses as a ``ValueError``
    naming ``where`` (a file's settings reach SB3 and torch unchecked otherwise)."""
    kwargs = dict(model_kwargs)
    policy = kwargs.pop("policy")
    try:
        return ALGORITHMS[algo].cls(policy, venv, seed=seed, verbose=verbose, device="cpu",
                                    **kwargs)
    except Exception as exc:  # any refusal of the settings, whatever its type: name them
        venv.close()
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise ValueError(f"{where}.model: stable-baselines3's {ALGORITHMS[algo].cls.__name__} "
                         f"refuses these settings ({type(exc).__name__}: {text})") from exc


def _resolve_classes(node: Any, where: str) -> Any:
    """``node`` with every ``*_class`` value looked up in :data:`_NAMED` (recursively)."""
    if not isinstance(node, dict):
        return copy.deepcopy(node)
    out: dict[str, Any] = {}
    for key, value in node.items():
        if key.endswith("_class"):
            if value not in _NAMED:
                raise ValueError(f"{where}.{key}: unknown class {value!r} (one of "
                                 f"{sorted(_NAMED)})")
            out[key] = _NAMED[value]
        else:
            out[key] = _resolve_classes(value, f"{where}.{key}")
    return out


@dataclass(frozen=True)
class Algorithm:
    """One row of the algorithm table: the SB3 class, its constructor keyword arguments
    (``model``) and the env settings (``env``: ``n_envs``, ``reward_type``,
    ``max_episode_steps``)."""

    cls: type[BaseAlgorithm]
    env: dict[str, Any]
    model: dict[str, Any]

    @property
    def hyperparameters(self) -> dict[str, dict[str, Any]]:
        """``{"env": ..., "model": ...}`` (what ``curve.json`` records)."""
        return {"env": self.env, "model": self.model}


ALGORITHMS: dict[str, Algorithm] = {
    name: Algorithm(_CLASSES[name], hp["env"], hp["model"])
    for name, hp in load_hyperparameters().items()}
"""The RL algorithms, by the names ``t42 train`` takes and result rows carry, with the
settings of :data:`HYPERPARAMS_FILE`."""

ALGOS = tuple(_CLASSES)
"""Their names, in table order."""
HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    name: algo.hyperparameters for name, algo in ALGORITHMS.items()}
"""Each algorithm's ``{"env", "model"}`` settings (a view of :data:`ALGORITHMS`)."""


def _check_algo(algo: str) -> None:
    if algo not in ALGOS:
        raise ValueError(f"algorithm must be one of {list(ALGOS)}, got {algo!r}")


def hyperparameters(algo: str) -> dict[str, dict[str, Any]]:
    """A deep copy of :data:`HYPERPARAMS` for ``algo`` (safe to modify)."""
    _check_algo(algo)
    return copy.deepcopy(HYPERPARAMS[algo])


# ---------------------------------------------------------------------------- envs
def make_train_env(
    algo: str,
    library: EnergyMapLibrary,
    planner: GraphPlanner,
    *,
    seed: int,
    n_envs: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    settings: dict[str, Any] | None = None,
) -> VecEnv:
    """The training VecEnv of ``algo``: PPO on the native vector env (SB3 adapter), DQN on one
    Monitor-wrapped ``T42Caging-v0``; reachable goals via ``planner``'s graph. ``settings``:
    the env settings (``n_envs``, ``reward_type``, ``max_episode_steps``; default the
    algorithm's in :data:`HYPERPARAMS`)."""
    hp = hyperparameters(algo)["env"] if settings is None else settings
    n = int(n_envs if n_envs is not None else hp["n_envs"])
    kwargs = {"library": library, "reward_type": hp["reward_type"],
              "goal_sampler": ReachableGoalSampler(planner), **(env_kwargs or {})}
    if algo == "ppo":
        from agents.sb3_vec_env import T42SB3VecEnv

        venv: VecEnv = T42SB3VecEnv(n, max_episode_steps=hp["max_episode_steps"], **kwargs)
    else:
        def make() -> gym.Env:
            return Monitor(gym.make(ENV_ID, max_episode_steps=hp["max_episode_steps"], **kwargs))

        venv = DummyVecEnv([make] * n)
    venv.seed(seed)
    return venv


def make_eval_vec_env(
    library: EnergyMapLibrary, planner: GraphPlanner, *, seed: int,
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS, env_kwargs: dict[str, Any] | None = None,
) -> VecEnv:
    """One Monitor-wrapped ``T42Caging-v0`` with reachable goals, for EvalCallback."""
    kwargs = {"library": library, "goal_sampler": ReachableGoalSampler(planner),
              "max_episode_steps": max_episode_steps,
              **(env_kwargs or {})}
    venv = DummyVecEnv([lambda: Monitor(gym.make(ENV_ID, **kwargs))])
    venv.seed(seed)
    return venv


# ---------------------------------------------------------------------------- training
@dataclass(frozen=True)
class TrainResult:
    """The trained ``model``, where it and its learning curve were written, and how long the
    training took (s)."""

    model: BaseAlgorithm
    model_path: Path
    curve_path: Path
    timesteps: int
    seconds: float
    curve: dict[str, Any]


def train(
    algo: str,
    library: EnergyMapLibrary,
    planner: GraphPlanner,
    out_dir: str | Path,
    *,
    timesteps: int = QUICK_TIMESTEPS,
    seed: int = 0,
    eval_points: int = 10,
    eval_episodes: int = 20,
    progress_bar: bool = False,
    verbose: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    torch_threads: int | None = 1,
    hyperparams: dict[str, dict[str, Any]] | None = None,
) -> TrainResult:
    """Train ``algo`` ("dqn", "dqn-her", "ppo") for ``timesteps`` env steps with ``seed``.

    An EvalCallback measures the deterministic policy's success rate on ``eval_episodes``
    reachable-goal episodes at ``eval_points`` evenly spaced moments; the curve and the model go
    to ``out_dir`` (``curve.json``, ``evaluations.npz``, ``model.zip``). ``torch_threads``:
    1 by default — for 128-unit MLPs on a few shared cores thread synchronisation costs more
    than it gains (measured ≈2× faster per gradient step here); ``None`` leaves torch's choice.
    ``hyperparams``: ``{"env", "model"}`` for ``algo`` (e.g. one entry of
    :func:`load_hyperparameters` of another file); default the algorithm's in :data:`HYPERPARAMS`.
    """
    _check_algo(algo)
    if not (isinstance(timesteps, int | np.integer) and timesteps >= 1):
        raise ValueError(f"timesteps must be a positive integer, got {timesteps!r}")
    if not (isinstance(eval_points, int) and eval_points >= 1):
        raise ValueError(f"eval_points must be a positive integer, got {eval_points!r}")
    out = Path(out_dir)
    if torch_threads is not None:
        th.set_num_threads(int(torch_threads))
    hp = hyperparameters(algo) if hyperparams is None else copy.deepcopy(hyperparams)
    check_model_settings(algo, hp["model"], hp["env"]["n_envs"], algo)
    venv = make_train_env(algo, library, planner, seed=seed, env_kwargs=env_kwargs,
                          settings=hp["env"])
    # Evaluate on the training episode length: an untrained policy times out, and 50 steps
    # already cover every reachable task the graph policy solves (median ≈ 4 steps).
    eval_env = make_eval_vec_env(library, planner, seed=seed + 10_000,
                                 max_episode_steps=hp["env"]["max_episode_steps"],
                                 env_kwargs=env_kwargs)
    model_kwargs = dict(hp["model"])
    defaults = {k: v.default for k, v in
                inspect.signature(ALGORITHMS[algo].cls.__init__).parameters.items()}
    setting = {k: model_kwargs.get(k, defaults.get(k))
               for k in ("n_steps", "batch_size", "learning_starts")}
    if algo == "ppo" and all(isinstance(setting[k], int) for k in ("n_steps", "batch_size")):
        # A rollout must fit the budget, or a smoke run would never update.
        # (a multiple of 8, so the rollout splits into whole mini-batches).
        n_steps = max(8, min(setting["n_steps"], timesteps // venv.num_envs) // 8 * 8)
        model_kwargs["n_steps"] = n_steps
        model_kwargs["batch_size"] = min(setting["batch_size"], n_steps * venv.num_envs)
    elif algo != "ppo" and isinstance(setting["learning_starts"], int):
        model_kwargs["learning_starts"] = min(setting["learning_starts"],
                                              max(timesteps // 4, 1))
    model = _build_model(algo, model_kwargs, venv, algo, seed=seed, verbose=verbose)
    out.mkdir(parents=True, exist_ok=True)  # once the settings are known to be good
    # SB3's default logger makes an empty SB3-<date> directory in the system temp dir on every
    # learn(); this one writes only to stdout (verbose) or nowhere.
    model.set_logger(Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)]
                            if verbose else []))
    # eval_freq counts calls of env.step, i.e. timesteps / n_envs.
    freq = max(1, timesteps // (eval_points * venv.num_envs))
    callback = EvalCallback(eval_env, n_eval_episodes=eval_episodes, eval_freq=freq,
                            log_path=str(out), best_model_save_path=None, deterministic=True,
                            verbose=0)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # PPO trains on the native vector env and is evaluated on one ordinary env on purpose;
        # SB3 warns about the differing VecEnv classes.
        warnings.filterwarnings("ignore", message="Training and eval env are not of the same")
        callbacks = CallbackList([callback, TqdmProgress(timesteps)] if progress_bar
                                 else [callback])
        model.learn(total_timesteps=int(timesteps), callback=callbacks)
    seconds = time.perf_counter() - t0
    model_path = out / "model.zip"
    model.save(model_path)
    curve = {
        "algo": algo, "seed": seed, "timesteps_budget": int(timesteps),
        "object_radius_m": library.object_radius, "train_seconds": seconds,
        "timesteps": [int(t) for t in callback.evaluations_timesteps],
        "success_rate": [float(np.mean(s)) if len(s) else float("nan")
                         for s in callback.evaluations_successes],
        "mean_reward": [float(np.mean(r)) for r in callback.evaluations_results],
        "eval_episodes": eval_episodes,
        "hyperparameters": _jsonable(hp),
    }
    curve_path = out / "curve.json"
    curve_path.write_text(json.dumps(curve, indent=1))
    venv.close()
    eval_env.close()
    return TrainResult(model, model_path, curve_path, int(model.num_timesteps), seconds, curve)


def load_model(algo: str, path: str | Path) -> BaseAlgorithm:
    """Load a model saved by :func:`train` (no env attached: ``predict`` only)."""
    _check_algo(algo)
    p = Path(path)
    if not p.exists():
        raise ValueError(f"no model file at {p}")
    try:
        if algo == "dqn-her":
            # HerReplayBuffer needs an env to rebuild; prediction does not use the buffer.
            return DQN.load(p, device="cpu", custom_objects={"replay_buffer_class": None,
                                                             "replay_buffer_kwargs": {}})
        return ALGORITHMS[algo].cls.load(p, device="cpu")
    except Exception as exc:  # a damaged or foreign file, whatever SB3 or zipfile raise
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise ValueError(f"{p}: not a {algo} model stable-baselines3 can load "
                         f"({type(exc).__name__}: {text}); delete it to train it again") from exc


def model_dir(root: str | Path, algo: str, radius_mm: float, seed: int) -> Path:
    """Conventional location of a trained model: ``root/r{R}mm/{algo}/seed{S}``."""
    _check_algo(algo)
    return Path(root) / f"r{radius_mm:g}mm" / algo / f"seed{seed}"


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, type):
        return obj.__name__
    return obj
