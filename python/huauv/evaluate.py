"""The project's policies, and the paper's evaluation (Table I) for them or any Python policy."""

from __future__ import annotations

import os
from typing import Any, Callable, Sequence

import numpy as np

from . import _huauv
from .errors import ArgumentError


class Policy:
    """A policy of the project: ``bug2``, ``oracle``, ``oracle-pursued``, ``pursuit``, ``idle``, ``random``, ``distilled``
    (the shipped network, meant to act under the guard), ``distilled-bare`` (the shipped network meant
    to act without it), ``dsac:PATH`` (a trained run or exported policy folder), and any of
    them as ``guarded:NAME`` (under the safety guard).

    ``policy(obs)`` maps observations ``(n, obs_len)`` (or one ``(obs_len,)``) to normalised
    actions ``(n, 2)`` (or ``(2,)``; ``(n, 3)`` in the 3-D task) in [-1, 1], the Gymnasium env's action space; it keeps one
    controller per row, so call ``reset(seed)`` at the start of episodes. The ``oracle`` reads
    the simulator's ground truth and idles on observations alone: evaluate it with
    :func:`evaluate`.
    """

    def __init__(self, name: str, scene: str = "env1", vehicle: str | os.PathLike[str] | None = None) -> None:
        self._policy = _huauv.Policy(str(name), str(scene), None if vehicle is None else str(vehicle))
        self.name = self._policy.name

    def reset(self, seed: int = 0) -> None:
        self._policy.reset(int(seed))

    def __call__(self, observations: Any) -> np.ndarray:
        obs = np.ascontiguousarray(observations, dtype=np.float32)
        if obs.ndim == 1:
            return self._policy.act(obs[None, :])[0]
        if obs.ndim != 2:
            raise ArgumentError(f"observations of shape {obs.shape}: expected (n, obs_len) or (obs_len,)")
        return self._policy.act(obs)

    act = __call__

    def __repr__(self) -> str:
        return f"huauv.Policy({self.name!r})"


def policy(name: str, scene: str = "env1", vehicle: str | os.PathLike[str] | None = None) -> Policy:
    """The project's policy ``name`` for ``scene`` (its task and tank) and ``vehicle`` (a vehicle
    .toml, default the shipped one; the safety layer takes its footprint), see :class:`Policy`."""
    return Policy(name, scene, vehicle)


def evaluate(
    policy: Policy | Callable[[np.ndarray], Any],
    *,
    out: str | os.PathLike[str],
    scenes: Sequence[str] = ("env1", "env2"),
    domains: Sequence[str] = ("air", "water"),
    trials: int = 100,
    horizon: int = 5000,
    seed: int = 0,
    threads: int = 0,
    force: bool = False,
    name: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Runs the paper's paired trials, as ``huauv eval`` does, and writes the same
    ``trials.csv``, ``summary.csv``, ``table.md`` and plots into ``out``.

    ``policy`` is a :class:`Policy` (run in Rust, the same numbers as the CLI) or any callable
    from an observation batch ``(n, obs_len)`` float32 to an action batch ``(n, 2)`` (``(n, 3)`` in the 3-D task) in [-1, 1]
    (an SB3 model: ``lambda obs: model.predict(obs, deterministic=True)[0]``). All trials step
    together, so the callable is called once per step with the trials still running. ``name``
    names a callable in the results. Trial k of every cell has the same seed for every policy,
    so ``huauv compare`` pairs the result with ``huauv eval --policy bug2`` on the same seed.
    Ctrl-C stops it (``KeyboardInterrupt``) and writes nothing.

    Returns a dict: ``table`` (Table I in Markdown), ``out``, ``files``, ``trials`` (one dict per
    trial) and ``cells`` (one per scene and domain).
    """
    if isinstance(scenes, str) or isinstance(domains, str):
        raise ArgumentError("scenes and domains are lists of names, e.g. scenes=['env1']")
    target = policy._policy if isinstance(policy, Policy) else policy
    if not isinstance(policy, Policy) and not callable(policy):
        raise ArgumentError("policy must be a huauv.Policy or a callable from observations to actions")
    return _huauv.evaluate(
        target,
        os.fspath(out),
        [str(s) for s in scenes],
        [str(d) for d in domains],
        int(trials),
        int(horizon),
        int(seed),
        int(threads),
        bool(force),
        name,
        bool(progress),
    )
