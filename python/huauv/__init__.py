"""huauv: a hybrid aerial-underwater vehicle simulator, from Python.

One vehicle keeps the uncertainty of three moving targets low in a 10 m x 10 m tank, in air
(LiDAR) or under water (sonar). The simulator is Rust; this package gives it Gymnasium
environments (single and natively vectorised), a Stable-Baselines3 ``VecEnv``, bulk sensors on
numpy arrays, the project's policies, and the paper's Table I evaluation.

    import gymnasium as gym
    import huauv

    env = gym.make("huauv/Env2-Water-v0")
    envs = gym.make_vec("huauv/Env1-Air-v0", num_envs=64)
"""

from __future__ import annotations

from . import errors
from ._huauv import __version__, builtin_scenes, learner_devices, policy_names
from .env import MonitoringEnv
from .errors import Error
from .evaluate import Policy, evaluate, policy
from .sense import sense, sonar_images
from .vector import VectorMonitoringEnv

#: The embedded scenes (a path to a scene .toml file works wherever a name does).
SCENES: tuple[str, ...] = tuple(builtin_scenes())
#: Where this build's DSAC learner can compute: "cpu", and "wgpu" (a GPU, or any wgpu adapter)
#: where the package was built with the ``gpu`` feature.
LEARNER_DEVICES: tuple[str, ...] = tuple(learner_devices())
#: The media: air (LiDAR, wind) and water (sonar, current).
DOMAINS: tuple[str, ...] = ("air", "water")
#: The 3-D task in the crossing scene (the embedded ``crossing3d``: the action adds a climb
#: rate, the observation a vertical block; targets above and below the surface), starting in
#: air; ``huauv/Crossing3d-Air-v0`` and ``-Water-v0`` are the same task from either start.
CROSSING_3D_ID = "huauv/Crossing-v0"
#: The registered Gymnasium ids: one per (scene, domain) cell of the paper's Table I, and the
#: 3-D crossing task.
ENV_IDS: tuple[str, ...] = tuple(
    f"huauv/{scene.capitalize()}-{domain.capitalize()}-v0" for scene in SCENES for domain in DOMAINS
) + (CROSSING_3D_ID,)


def _register() -> None:
    import gymnasium

    for scene in SCENES:
        for domain in DOMAINS:
            env_id = f"huauv/{scene.capitalize()}-{domain.capitalize()}-v0"
            if env_id in gymnasium.registry:
                continue
            gymnasium.register(
                id=env_id,
                entry_point="huauv.env:MonitoringEnv",
                vector_entry_point="huauv.vector:VectorMonitoringEnv",
                kwargs={"scene": scene, "domain": domain},
            )
    if CROSSING_3D_ID not in gymnasium.registry:
        gymnasium.register(
            id=CROSSING_3D_ID,
            entry_point="huauv.env:MonitoringEnv",
            vector_entry_point="huauv.vector:VectorMonitoringEnv",
            kwargs={"scene": "crossing3d", "domain": "air"},
        )


_register()

__all__ = [
    "__version__",
    "DOMAINS",
    "ENV_IDS",
    "SCENES",
    "Error",
    "MonitoringEnv",
    "Policy",
    "VectorMonitoringEnv",
    "errors",
    "evaluate",
    "policy",
    "policy_names",
    "sense",
    "sonar_images",
]
