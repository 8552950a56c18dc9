"""A Stable-Baselines3 ``VecEnv`` over the native vector env, so SB3's algorithms step huauv in
Rust directly (no ``DummyVecEnv`` looping over Python envs)."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from .vector import VectorMonitoringEnv


class HuauvVecEnv(VecEnv):
    """SB3's vector-env API on :class:`huauv.VectorMonitoringEnv` (same-step autoreset, as SB3
    expects): ``step_wait`` returns the next episode's first observation for an env that ended,
    with ``info["terminal_observation"]``, ``info["TimeLimit.truncated"]`` and
    ``info["episode"]`` (``r``, ``l``, ``t``, as SB3's ``Monitor`` gives them) in its info.

    ``HuauvVecEnv(num_envs=8, scene="env1", domain="air", **settings)``.
    """

    def __init__(self, num_envs: int = 1, scene: str = "env1", domain: str = "air", threads: int = 0, **settings: Any):
        self.venv = VectorMonitoringEnv(
            num_envs=num_envs,
            scene=scene,
            domain=domain,
            autoreset_mode=AutoresetMode.SAME_STEP,
            threads=threads,
            copy=True,
            **settings,
        )
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        # Seeds set by `seed()` are used once, as in SB3's own vector envs; without them the
        # sub-envs go on to their next episodes.
        seeds = None if all(s is None for s in self._seeds) else self._seeds
        obs, _ = self.venv.reset(seed=seeds)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, self.action_space.shape[0])

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final_obs = info["final_obs"]
            episode = info["episode"]
            for i in np.flatnonzero(dones):
                infos[i] = {
                    "terminal_observation": final_obs[i],
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "episode": {
                        "r": float(episode["r"][i]),
                        "l": int(episode["l"][i]),
                        "t": float(episode["t"][i]),
                    },
                }
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"the native huauv vector env has no per-env attribute `{attr_name}` to set")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        raise AttributeError(f"the native huauv vector env has no per-env method `{method_name}`")

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        return super().seed(seed)


def make_vec_env(env_id: str, n_envs: int = 1, seed: int | None = None, **settings: Any) -> HuauvVecEnv:
    """``make_vec_env("huauv/Env1-Air-v0", n_envs=8)``, like SB3's, on the native vector env."""
    import gymnasium

    import huauv  # noqa: F401 - registers the ids

    spec = gymnasium.spec(env_id)
    kwargs = {**spec.kwargs, **settings}
    env = HuauvVecEnv(num_envs=n_envs, **kwargs)
    if seed is not None:
        env.seed(seed)
    return env
