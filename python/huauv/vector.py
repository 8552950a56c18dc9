"""The native vector environment: every sub-env stepped in Rust in one call, across threads,
with the GIL released, into numpy arrays allocated once. No Python runs per sub-env."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _huauv
from .env import split_settings
from .errors import ArgumentError

#: The info keys of a step, each an array over the sub-envs (``(num_envs, n_targets)`` for the
#: per-target ones). ``collision`` names what was touched ("" for nothing); ``active`` whether
#: the row's action moved a vehicle (false in a reset's rows and in those of a team's vehicle
#: out of its episode while its team's goes on, ``vehicles=N``); ``near_miss`` that the step was
#: charged the training-only margin ``near_miss_m`` (the episode ended there, or with
#: ``near_miss_ends=False`` the footprint entered it).
INFO_KEYS = (
    "sigma",
    "visit_count",
    "visited",
    "pursued",
    "collided",
    "near_miss",
    "contact",
    "collision",
    "error",
    "action_clamped",
    "step",
    "active",
)


def seeds_for(seed: int | Sequence[int] | None, num_envs: int, rng: np.random.Generator | None) -> list[int | None]:
    """Gymnasium's rule: sub-env i gets ``seed + i``; a list gives each its own."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)):
        if seed < 0:
            raise ArgumentError(f"seed {seed}: expected a non-negative integer")
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ArgumentError(f"{len(seeds)} seeds for {num_envs} envs")
    return [None if s is None else int(s) for s in seeds]


class VectorMonitoringEnv(VectorEnv):
    """``num_envs`` monitoring environments of one scene and domain, stepped natively.

    Made by ``gymnasium.make_vec("huauv/Env2-Water-v0", num_envs=64)`` (its
    ``vector_entry_point``) or directly. ``autoreset_mode`` is Gymnasium's: ``NEXT_STEP`` (the
    default; an ended sub-env is reset by the next ``step``, which ignores its action) or
    ``SAME_STEP`` (reset within the step that ended it; the last observation and info are in
    ``info["final_obs"]`` and ``info["final_info"]``). ``info["episode"]`` holds the return,
    length and wall time of the episodes that ended, in ``RecordEpisodeStatistics``' shape.
    ``copy=False`` returns the internal arrays themselves (overwritten by the next call).
    ``threads=0`` uses every core.

    Teams: with ``vehicles=N`` (a task setting), ``num_envs`` counts vehicles (a multiple of
    N) and rows ``N k .. N (k + 1)`` are team k, sharing its targets in one tank; a team's
    vehicle whose episode ended while the team's goes on has an inactive row
    (``info["active"]`` false, reward 0) until the team resets. ``observe_teammates=True``
    adds the other vehicles' relative positions to each observation (docs/team.md).
    """

    def __init__(
        self,
        num_envs: int = 1,
        scene: str = "env2",
        domain: str = "water",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        threads: int = 0,
        copy: bool = True,
        vehicle: str | None = None,
        render_mode: str | None = None,
        **settings: Any,
    ) -> None:
        if render_mode is not None:
            raise ArgumentError("the native vector env does not render; use huauv.MonitoringEnv")
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ArgumentError(f"autoreset_mode {mode}: expected NEXT_STEP or SAME_STEP")
        if "max_episode_steps" in settings:
            settings["horizon_steps"] = settings.pop("max_episode_steps")
        if int(num_envs) < 1:
            raise ArgumentError(f"num_envs {num_envs}: expected at least 1")
        mode_name = "same_step" if mode == AutoresetMode.SAME_STEP else "next_step"
        self._venv = _huauv.VectorEnv(
            str(scene), str(domain), int(num_envs), mode_name, int(threads), split_settings(settings), vehicle
        )
        self.num_envs = int(num_envs)
        low, high = self._venv.observation_bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(self._venv.action_len,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.render_mode = None
        self.copy = copy
        self._buffers = self._venv.buffers()
        self._all = np.ones(self.num_envs, dtype=bool)
        self._has_seed = False
        self._obstacle_names = None

    @property
    def threads(self) -> int:
        return self._venv.threads

    def reset(
        self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None or isinstance(seed, (int, np.integer)):
            super().reset(seed=None if seed is None else int(seed))
        else:
            # A seed per sub-env (SB3's way): Gymnasium's generator takes the first.
            first = list(seed)[:1]
            super().reset(seed=None if not first or first[0] is None else int(first[0]))
        if options:
            raise ArgumentError(f"reset options {sorted(options)}: this environment takes none")
        if seed is None and not self._has_seed:
            seed = int(self.np_random.integers(0, 2**63 - 1 - self.num_envs))
        seeds = seeds_for(seed, self.num_envs, None)
        if any(s is not None for s in seeds):
            self._has_seed = True
        self._venv.reset(seeds)
        return self._out(self._buffers["observations"]), self._infos(self._buffers["info"], self._all)

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.ascontiguousarray(actions, dtype=np.float32)
        if a.shape != (self.num_envs, self._venv.action_len):
            raise ArgumentError(
                f"actions of shape {a.shape}: expected ({self.num_envs}, {self._venv.action_len})"
            )
        self._venv.step(a)
        b = self._buffers
        infos = self._infos(b["info"], self._all)
        done = b["episode_done"]
        if done.any():
            mask = done.copy()
            infos["episode"] = {
                "r": np.where(mask, b["episode_return"], 0.0),
                "l": np.where(mask, b["episode_length"], 0).astype(np.int64),
                "t": np.where(mask, b["episode_time_s"], 0.0),
            }
            infos["_episode"] = mask
            if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP:
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(mask):
                    final_obs[i] = b["final_observations"][i].copy()
                infos["final_obs"] = final_obs
                infos["_final_obs"] = mask
                infos["final_info"] = self._infos(b["final_info"], mask)
                infos["_final_info"] = mask
        return (
            self._out(b["observations"]),
            b["rewards"].astype(np.float64),
            self._out(b["terminated"]),
            self._out(b["truncated"]),
            infos,
        )

    def _out(self, array: np.ndarray) -> np.ndarray:
        return array.copy() if self.copy else array

    def _infos(self, info: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in info.items():
            out[key] = value.copy()
            out["_" + key] = mask.copy()
        contact = info["contact"]
        names = np.full(self.num_envs, "", dtype=object)
        if (contact >= 0).any():
            table = self._contact_names(int(contact.max()))
            for i in np.flatnonzero(contact >= 0):
                names[i] = table[contact[i] + 1]
        out["collision"] = names
        out["_collision"] = mask.copy()
        return out

    def _contact_names(self, highest: int) -> list[str]:
        if self._obstacle_names is None or len(self._obstacle_names) < highest + 2:
            self._obstacle_names = _huauv.contact_names(max(0, highest - 4))
        return self._obstacle_names

    def close_extras(self, **kwargs: Any) -> None:
        pass
