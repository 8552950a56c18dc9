"""Several vehicles on one set of targets as a PettingZoo ``ParallelEnv``.

    from huauv.team import TeamMonitoringEnv

    env = TeamMonitoringEnv(scene="env2", domain="air", vehicles=3)
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

The vehicles (``vehicle_0`` ...) share one tank and the targets: a visit by any of them resets
a target's uncertainty for all, each vehicle's sensor sees the others' hulls, and a contact
between two is a collision of both. Each agent's spaces are the single-vehicle env's
(:class:`huauv.MonitoringEnv`); its reward counts its own visits. A vehicle that collides
leaves ``agents``; the others go on to the horizon. ``team_stats()`` gives the team's mean and
largest uncertainty and the longest time each target went unwatched (from a step a vehicle had
it within reach to the next).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import _huauv
from .env import split_settings
from .errors import ArgumentError


class TeamMonitoringEnv(ParallelEnv):
    """``vehicles`` vehicles in ``scene`` starting in ``domain``; ``settings`` are task settings
    by field name, as :class:`huauv.MonitoringEnv` takes them."""

    metadata = {"name": "huauv_team_v0", "render_modes": []}

    def __init__(self, scene: str = "env2", domain: str = "air", vehicles: int = 2,
                 vehicle: str | None = None, **settings: Any) -> None:
        if isinstance(vehicles, bool) or not isinstance(vehicles, (int, np.integer)) or vehicles < 1:
            raise ArgumentError(f"vehicles = {vehicles!r}: expected a whole number of at least 1")
        if "max_episode_steps" in settings:
            settings["horizon_steps"] = settings.pop("max_episode_steps")
        self._env = _huauv.TeamEnv(str(scene), str(domain), int(vehicles), split_settings(settings), vehicle)
        self.possible_agents = [f"vehicle_{k}" for k in range(self._env.vehicles)]
        self.agents: list[str] = []
        low, high = self._env.observation_bounds()
        self._observation_space = spaces.Box(low, high, dtype=np.float32)
        self._action_space = spaces.Box(-1.0, 1.0, shape=(self._env.action_len,), dtype=np.float32)
        self.render_mode = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        # PettingZoo passes `options` through (its API test does); this environment uses none.
        if seed is not None and int(seed) < 0:
            raise ArgumentError(f"seed {seed}: expected a non-negative integer")
        obs, info = self._env.reset(None if seed is None else int(seed))
        self.agents = list(self.possible_agents)
        observations = {a: obs[k] for k, a in enumerate(self.possible_agents)}
        infos = {a: {"seed": info["seed"]} for a in self.agents}
        return observations, infos

    def step(self, actions: dict[str, Any]):
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ArgumentError(f"actions for {unknown}: not among the running agents {self.agents}")
        missing = sorted(set(self.agents) - set(actions))
        if missing:
            raise ArgumentError(f"no action for {missing}")
        batch = np.zeros((len(self.possible_agents), self._env.action_len), dtype=np.float32)
        for k, agent in enumerate(self.possible_agents):
            if agent in actions:
                a = np.asarray(actions[agent], dtype=np.float32)
                if a.shape != (self._env.action_len,):
                    raise ArgumentError(f"{agent}'s action of shape {a.shape}: expected ({self._env.action_len},)")
                batch[k] = a
        obs, rewards, terminated, truncated, info = self._env.step(batch)
        stepped = [a for a in self.possible_agents if a in self.agents]
        index = {a: k for k, a in enumerate(self.possible_agents)}
        observations = {a: obs[index[a]] for a in stepped}
        rew = {a: float(rewards[index[a]]) for a in stepped}
        terms = {a: bool(terminated[index[a]]) for a in stepped}
        truncs = {a: bool(truncated[index[a]]) for a in stepped}
        infos = {
            a: {"collided": bool(info["collided"][index[a]]), "visited": list(info["visited"][index[a]])}
            for a in stepped
        }
        self.agents = [a for a in stepped if not (terms[a] or truncs[a])]
        return observations, rew, terms, truncs, infos

    def team_stats(self) -> dict[str, Any]:
        """The team's episode so far: ``mean_sigma``, ``max_sigma``, ``visits`` per target and
        ``visits_by_vehicle``, ``max_gap_s`` per target (s), ``collided`` per vehicle."""
        return self._env.team_stats()

    def render(self) -> None:
        return None

    def close(self) -> None:
        pass


def parallel_env(**kwargs: Any) -> TeamMonitoringEnv:
    """PettingZoo's constructor convention: ``huauv.team.parallel_env(vehicles=3)``."""
    return TeamMonitoringEnv(**kwargs)
