"""A stable-baselines3 ``VecEnv`` over the native :class:`T42CagingVectorEnv`.

SB3 does not accept Gymnasium vector envs. This adapter runs the native env in SAME_STEP
autoreset mode, which is SB3's convention: a finished sub-env is reset inside the step that
ends it, the returned observation is the new episode's first one, and the final observation
goes to ``infos[i]["terminal_observation"]``. ``env_method("compute_reward", ...)`` reaches
the env's vectorised reward, so ``HerReplayBuffer`` works; ``episode`` infos (return, length,
time) are added as SB3's ``VecMonitor`` would, so training logs show ``ep_rew_mean``.

Checking the single env with SB3's (or Gymnasium's) ``check_env``: pass ``env.unwrapped``.
``gym.make`` wraps the env in ``TimeLimit``, which does not forward ``compute_reward``; SB3's
checker sees a goal env and then fails on the wrapper, not on the env.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from t42_env.vector_env import T42CagingVectorEnv


class T42SB3VecEnv(VecEnv):
    """SB3 view of ``T42CagingVectorEnv(num_envs, **kwargs)`` (or of a given one, which must
    use ``AutoresetMode.SAME_STEP``)."""

    def __init__(
        self, num_envs: int = 1, *, vector_env: T42CagingVectorEnv | None = None, **kwargs: Any
    ) -> None:
        if vector_env is None:
            vector_env = T42CagingVectorEnv(num_envs=num_envs,
                                            autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
        elif kwargs:
            raise ValueError(f"pass either vector_env or constructor arguments, not both "
                             f"({sorted(kwargs)})")
        if vector_env.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError("the wrapped vector env must use AutoresetMode.SAME_STEP, got "
                             f"{vector_env.autoreset_mode}")
        self.venv = vector_env  # before super().__init__, which reads render_mode via get_attr
        super().__init__(vector_env.num_envs, vector_env.single_observation_space,
                         vector_env.single_action_space)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._t0 = time.perf_counter()

    # ------------------------------------------------------------------ stepping
    def reset(self) -> dict[str, np.ndarray]:
        """Reset all sub-envs (seeded by the last :meth:`seed` call, if any)."""
        seed = self._seeds[0]
        if seed is not None and any(s != seed + i for i, s in enumerate(self._seeds)):
            seeds: int | list[int | None] | None = list(self._seeds)
        else:
            seeds = seed
        opts = self._options[0] if self._options and self._options[0] else None
        obs, info = self.venv.reset(seed=seeds, options=opts)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = self._split(info, np.ones(self.num_envs, dtype=bool))
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`: one per sub-env, passed on unconverted, so
        the native env rejects what the plain env rejects (1.5 or −0.5 is an error, never
        truncated to 1 or 0)."""
        a = np.asarray(actions)
        if a.size != self.num_envs:
            raise ValueError(f"need one action per sub-env ({self.num_envs}), got shape "
                             f"{a.shape}")
        self._actions = a.reshape(self.num_envs)

    def step_wait(self) -> VecEnvStepReturn:
        """Step the native env and convert its outputs to SB3's format."""
        if self._actions is None:
            raise RuntimeError("step_async() must be called before step_wait()")
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        self._returns += rewards
        self._lengths += 1
        infos = self._split(info.get("final_info", info) if dones.any() else info, dones)
        if dones.any():
            final = info["final_obs"]
            now = time.perf_counter() - self._t0
            for i in np.flatnonzero(dones).tolist():
                infos[i]["terminal_observation"] = {k: v[i] for k, v in final.items()}
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i]["episode"] = {"r": float(self._returns[i]), "l": int(self._lengths[i]),
                                       "t": round(now, 6)}
                self._returns[i] = 0.0
                self._lengths[i] = 0
        for i in np.flatnonzero(~dones).tolist():
            infos[i]["TimeLimit.truncated"] = False
        return obs, rewards.astype(np.float32), dones, infos

    @staticmethod
    def _split(info: dict[str, Any], finished: np.ndarray) -> list[dict[str, Any]]:
        """Batched info (final info for finished sub-envs) → one dict per sub-env."""
        n = finished.shape[0]
        keys = [k for k in info if not k.startswith("_") and not k.startswith("final")]
        return [{k: (info[k][i].item() if np.ndim(info[k][i]) == 0 else info[k][i])
                 for k in keys} for i in range(n)]

    # ------------------------------------------------------------------ the rest of VecEnv
    def close(self) -> None:
        """Close the native env."""
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One RGB frame per sub-env (render_mode must be ``"rgb_array"``)."""
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def _targets(self, indices: VecEnvIndices) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of the (shared) native env, once per requested index."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute on the native env; all sub-envs share it, so indices must be all."""
        if len(self._targets(indices)) != self.num_envs:
            raise ValueError("sub-envs share one native env: set_attr applies to all of them")
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the native env once per requested index (HER calls
        ``compute_reward`` with ``indices=[0]`` on a whole batch)."""
        method = getattr(self.venv, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._targets(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No Gymnasium wrappers are involved."""
        return [False for _ in self._targets(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        idx = list(super()._get_indices(indices))
        bad = [i for i in idx if not 0 <= i < self.num_envs]
        if bad:
            raise ValueError(f"indices must lie in [0, {self.num_envs}), got {bad}")
        return idx
