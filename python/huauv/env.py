"""The Gymnasium environment: one vehicle, one scene, one domain, stepped in Rust."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _huauv
from .errors import ArgumentError


def split_settings(settings: dict[str, Any]) -> list[tuple[str, float]]:
    """Task settings by field name (``horizon_steps``, ``approach_reward_per_m``,
    ``observe_teammates=True``, ...), checked to be numbers or booleans (1 and 0); the Rust side
    checks the names and ranges."""
    out = []
    for name, value in settings.items():
        if not isinstance(value, (bool, np.bool_, int, float, np.integer, np.floating)):
            raise ArgumentError(f"setting `{name}` = {value!r}: expected a number or a boolean")
        out.append((str(name), float(value)))
    return out


class MonitoringEnv(gym.Env[np.ndarray, np.ndarray]):
    """The persistent-monitoring task of Grando et al. as a Gymnasium environment.

    Args:
        scene: ``"env1"`` (the empty tank), ``"env2"`` (four risers) or a path to a scene .toml.
        domain: ``"air"`` (LiDAR, wind) or ``"water"`` (sonar, current).
        render_mode: ``None`` or ``"rgb_array"`` (the off-screen renderer's frame).
        camera: ``"chase"`` or ``"top"``, for ``render()``.
        render_size: ``(width, height)`` of rendered frames (pixels).
        vehicle: a vehicle .toml replacing the embedded vehicle.
        **settings: task settings by name, for example ``horizon_steps=2000`` or
            ``approach_reward_per_m=2.0`` (the fields of the scene's ``[task]`` table).

    The action is ``(a0, a1)`` in [-1, 1]: forward speed ``(a0 + 1) / 2 * v_max`` and yaw rate
    ``a1 * w_max``. Values outside are clamped (``info["action_clamped"]``); a NaN raises
    ``huauv.errors.ActionError`` (a ``ValueError``) and simulates nothing. The observation is the
    flat float32 vector described in the project's docs (vehicle, targets, range sectors).

    The 3-D task (``vertical=1``; ``huauv/Crossing-v0``) adds ``a2``, the climb rate
    ``a2 * climb_max`` of the held height, and a vertical block at the end of the observation
    (height, height above the surface, climb rate, medium, each target's relative height).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scene: str = "env2",
        domain: str = "water",
        render_mode: str | None = None,
        camera: str = "chase",
        render_size: tuple[int, int] = (640, 480),
        vehicle: str | None = None,
        **settings: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ArgumentError(f"render_mode {render_mode!r}: expected None or 'rgb_array'")
        if "max_episode_steps" in settings:
            settings["horizon_steps"] = settings.pop("max_episode_steps")
        self._env = _huauv.Env(str(scene), str(domain), split_settings(settings), vehicle)
        low, high = self._env.observation_bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self._env.action_len,), dtype=np.float32)
        self.render_mode = render_mode
        self.camera = camera
        self.render_size = tuple(int(v) for v in render_size)
        self.metadata = dict(self.metadata)
        self.metadata["render_fps"] = float(self._env.task_settings()["control_hz"])
        self._has_seed = False

    @property
    def scene(self) -> str:
        return self._env.scene_name

    @property
    def domain(self) -> str:
        return self._env.domain

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            seed = int(seed)
        super().reset(seed=seed)
        if options:
            raise ArgumentError(f"reset options {sorted(options)}: this environment takes none")
        if seed is None and not self._has_seed:
            # Unseeded: draw the episode sequence's seed from Gymnasium's generator.
            seed = int(self.np_random.integers(0, 2**63 - 1))
        if seed is not None:
            if seed < 0:
                raise ArgumentError(f"seed {seed}: expected a non-negative integer")
            self._has_seed = True
        obs, info = self._env.reset(seed)
        # A numpy scalar, so that Gymnasium's vector wrappers can batch it (a 64-bit seed does
        # not fit their default integer arrays).
        info["seed"] = np.uint64(info["seed"])
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float32)
        n = self._env.action_len
        if a.shape != (n,):
            raise ArgumentError(f"action of shape {a.shape}: expected ({n},)")
        return self._env.step([float(v) for v in a])

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        width, height = self.render_size
        return self._env.render(self.camera, width, height)

    def episode_stats(self) -> dict[str, Any]:
        """The running episode's steps, return, mean sigma per target, visits, collisions."""
        return self._env.episode_stats()

    def close(self) -> None:
        self._env.close()
