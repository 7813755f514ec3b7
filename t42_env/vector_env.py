"""``T42CagingVectorEnv``: N copies of ``T42Caging-v0`` stepped together in numpy.

The same task (:class:`~t42_env.task.T42Task`: its ``sample``, ``reward`` and ``is_success``) and
the same physics (:func:`t42_env.dynamics.flow_step`'s kernel) as the single env, with one
generator per sub-env seeded ``seed + i`` and noise drawn through the same
:class:`~t42_env.dynamics.NormalStream` protocol, so sub-env i follows exactly the trajectory
of a single env reset with ``seed + i`` and given the same actions.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from t42_env.dynamics import FlowParams, FlowPlan, NormalStream, observe_positions, start_action
from t42_env.env import EnvSetup, _SetupAttributes, as_positions, goal_observation_space
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary
from t42_env.memory import check_memory
from t42_env.registration import DEFAULT_MAX_EPISODE_STEPS
from t42_env.task import REWARD_TERMS, T42Task, goal_distance

# Peak RSS per sub-env after a reset and a few steps: ≈ 2.5 kB at 10⁵ and 3·10⁵ sub-envs.
BYTES_PER_SUB_ENV = 3000
"""Memory of one sub-env, bytes, for the memory guard (its random generator dominates; the
library is shared)."""


class T42CagingVectorEnv(_SetupAttributes, VectorEnv):
    """``num_envs`` simulated T42 caging tasks, batched (``gym.make_vec("T42Caging-v0", N)``).

    Arguments are those of :class:`t42_env.env.T42CagingEnv` (simulation only) plus
    ``num_envs``, ``max_episode_steps`` (truncation, as the single env's TimeLimit) and
    ``autoreset_mode``: ``AutoresetMode.NEXT_STEP`` (default, Gymnasium's) resets a finished
    sub-env on the following ``step`` call, which then returns its first observation with
    reward 0; ``AutoresetMode.SAME_STEP`` resets at once and returns the final observation in
    ``info["final_obs"]`` (with mask ``info["_final_obs"]``). ``info`` holds one value per
    sub-env for every key: ``is_success``, ``dropped``, ``distance``, ``actuation`` (where the
    servos are), ``action`` (the last command) and, after a step, the reward's terms
    ``reward_goal`` and ``reward_drop``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 5,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        object_radius: float | None = None,
        *,
        max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        library: EnergyMapLibrary | None = None,
        hand: HandParams | None = None,
        task: T42Task | None = None,
        params: FlowParams | None = None,
        backend: str = "sim",
        observe_actuation: bool = False,
        render_mode: str | None = None,
        render_size: int = 320,
        **kwargs: Any,
    ) -> None:
        if backend != "sim":
            raise ValueError(f"the vector env simulates only: backend must be 'sim', got "
                             f"{backend!r}; use gym.make_vec(..., vectorization_mode='sync') "
                             "for other backends")
        if not (isinstance(num_envs, int | np.integer) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        check_memory(int(num_envs) * BYTES_PER_SUB_ENV,
                     f"a vector env of num_envs={int(num_envs)} sub-envs",
                     advice="use fewer sub-envs")
        if not (isinstance(max_episode_steps, int | np.integer) and max_episode_steps >= 1):
            raise ValueError(f"max_episode_steps must be a positive integer, got "
                             f"{max_episode_steps!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError as exc:
            raise ValueError(f"autoreset_mode must be one of "
                             f"{[AutoresetMode.NEXT_STEP.value, AutoresetMode.SAME_STEP.value]}, "
                             f"got {autoreset_mode!r}") from exc
        if mode == AutoresetMode.DISABLED:
            raise ValueError("autoreset_mode 'Disabled' is not supported; use NextStep or "
                             "SameStep")
        rest = dict(kwargs)
        self._adopt(EnvSetup.build(
            self.metadata["render_modes"], object_radius=object_radius, library=library,
            hand=hand, task=task, params=params, observe_actuation=observe_actuation,
            render_mode=render_mode, render_size=render_size, fields=rest))
        if rest:
            raise TypeError(f"T42CagingVectorEnv got unexpected keyword arguments {sorted(rest)}")
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}

        self.single_action_space = spaces.Discrete(self.library.n_maps)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = goal_observation_space(self.library,
                                                               self.observe_actuation)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n = self.num_envs
        self.positions = np.zeros((n, 2))  # true object centres, m
        self.caged = np.zeros(n, dtype=bool)
        self.goals = np.zeros((n, 2))
        self.actions = np.zeros(n, dtype=np.int64)  # last commanded actuation index
        self.actuations = np.zeros((n, 2))  # where each hand's servos are now
        self.steps = np.zeros(n, dtype=np.int64)
        self._obs = np.zeros((n, 2), dtype=np.float32)
        self._needs_reset = np.zeros(n, dtype=bool)
        self._rngs: list[np.random.Generator] | None = None
        self._stream: NormalStream | None = None
        self._all = np.arange(n)
        self._plan = FlowPlan.build(self.library, self.params, self.params.process_noise)

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, Any]]:
        """Reset every sub-env; sub-env i uses seed ``seed + i`` (or ``seed[i]``).

        ``options``: ``"start"``/``"goal"`` as (2,) or (N, 2) m, ``"require_reachable_goal"``.
        """
        n = self.num_envs
        if seed is None or isinstance(seed, int | np.integer):
            seeds: list[int | None] = [None if seed is None else int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int, None or a list of {n} seeds, got {seed!r}")
        super().reset(seed=seeds[0])
        if self._rngs is None:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
            self._stream = NormalStream(self._rngs)
        else:
            for i, s in enumerate(seeds):
                if s is not None:
                    self._rngs[i] = seeding.np_random(s)[0]
                    self._stream.set_rng(i, self._rngs[i])  # type: ignore[union-attr]
        opts = self.setup.reset_options(options)
        starts = as_positions(opts.get("start"), n, "start")
        goals = as_positions(opts.get("goal"), n, "goal")
        reachable = opts.get("require_reachable_goal")
        self._reset_envs(self._all, starts, goals, reachable)
        self._needs_reset[:] = False
        obs = self._observation()
        return obs, self._info(self._all)

    def step(
        self, actions: ArrayLike
    ) -> tuple[dict[str, NDArray[np.float32]], NDArray[np.float64], NDArray[np.bool_],
               NDArray[np.bool_], dict[str, Any]]:
        """Step every sub-env with its action (NEXT_STEP: finished ones are reset instead)."""
        if self._stream is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        n_maps = self.library.n_maps
        if (a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer)
                or a.min() < 0 or a.max() >= n_maps):
            raise ValueError(f"actions must be integers in the action space "
                             f"MultiDiscrete([{n_maps}] * {self.num_envs}), i.e. shape "
                             f"({self.num_envs},) in 0…{n_maps - 1}, got {a.dtype} {a.shape}")
        n = self.num_envs
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        resetting = self._needs_reset
        idx = np.flatnonzero(~resetting)
        if resetting.any():
            r_idx = np.flatnonzero(resetting)
            self._reset_envs(r_idx, [None] * r_idx.size, [None] * r_idx.size, None)
        if idx.size:
            z = self._stream.take(idx)  # process noise, then observation noise, as the single env
            self.actions[idx] = a[idx]
            start = self.actuations[idx]
            moving = idx[self.caged[idx]]
            if moving.size:
                out, held, _ = self._plan.run(self.positions[moving], a[moving].astype(np.int64),
                                              np.ascontiguousarray(z[self.caged[idx]]),
                                              self.actuations[moving])
                self.positions[moving] = out
                self.caged[moving] = held
            # The servos' own law, held object or not (the kernel's end actuations are these).
            self.actuations[idx] = self._plan.ramp(start, a[idx].astype(np.int64))
            self._observe(idx)
            self.steps[idx] += 1
        obs = self._observation()
        info = self._info(self._all)
        success = info["is_success"]
        dropped = info["dropped"]
        terms = self.task.reward_terms(info["distance"][idx], dropped[idx])
        for name in REWARD_TERMS:
            info[f"reward_{name}"] = np.zeros(n)
            info[f"reward_{name}"][idx] = terms[name]
        rewards[idx] = terms["goal"] + terms["drop"]
        terminated[idx] = success[idx] | dropped[idx]
        truncated[idx] = self.steps[idx] >= self.max_episode_steps
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._needs_reset = done
        elif done.any():
            finished = np.flatnonzero(done)
            info["final_obs"] = {k: v.copy() for k, v in obs.items()}
            info["_final_obs"] = done.copy()
            info["final_info"] = {k: np.copy(v) for k, v in info.items()
                                  if not k.startswith("final") and not k.startswith("_final")}
            info["_final_info"] = done.copy()
            self._reset_envs(finished, [None] * finished.size, [None] * finished.size, None)
            obs = self._observation()
            fresh = self._info(self._all)
            for k in ("is_success", "dropped", "distance", "actuation", "action"):
                info[k] = fresh[k]
        return obs, rewards, terminated, truncated, info

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        """One frame per sub-env (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        from t42_env.rendering import render_frame

        return tuple(
            render_frame(self.library, self.positions[i], self.goals[i], int(self.actions[i]),
                         size=self.render_size, dropped=not self.caged[i],
                         goal_tolerance=self.task.goal_tolerance)
            for i in range(self.num_envs)
        )

    # ------------------------------------------------------------------ internals
    def _reset_envs(self, idx: NDArray[np.int64], starts: list[Any], goals: list[Any],
                    reachable: bool | None) -> None:
        """Draw and place sub-envs ``idx`` (``reachable``: ``None`` = the task's own)."""
        assert self._rngs is not None
        for k, i in enumerate(idx.tolist()):
            s, g = self.task.sample(self.library, self._rngs[i], start=starts[k], goal=goals[k],
                                    require_reachable_goal=reachable)
            self.positions[i] = s
            self.goals[i] = g
            self.actions[i] = start_action(self.library, s)
            self.actuations[i] = self.library.actuations[self.actions[i]]
        self.caged[idx] = True
        self.steps[idx] = 0
        self._observe(idx)

    def _observe(self, idx: NDArray[np.int64]) -> None:
        assert self._stream is not None
        z = self._stream.take(idx)
        self._obs[idx] = observe_positions(self.library, self.positions[idx], z, self.params)

    def _observation(self) -> dict[str, NDArray[np.float32]]:
        observation = (np.concatenate([self._obs, self.actuations.astype(np.float32)], axis=1)
                       if self.observe_actuation else self._obs.copy())
        return {"observation": observation, "achieved_goal": self._obs.copy(),
                "desired_goal": self.goals.astype(np.float32)}

    def _info(self, idx: NDArray[np.int64]) -> dict[str, Any]:
        dist = goal_distance(self._obs[idx], self.goals[idx].astype(np.float32))
        return {
            "is_success": self.task.is_success(dist, self.caged[idx]),
            "dropped": ~self.caged[idx],
            "distance": dist,
            "actuation": self.actuations[idx].copy(),
            "action": self.actions[idx].copy(),
        }
