"""Several vehicles on one set of targets from Python: PettingZoo's parallel API test, the
same episode from a seed, shared uncertainty, and bad input refused by name."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test  # noqa: E402

import huauv  # noqa: E402
from huauv.team import TeamMonitoringEnv, parallel_env  # noqa: E402


def test_the_team_env_passes_pettingzoos_parallel_api_test():
    parallel_api_test(TeamMonitoringEnv(scene="env2", domain="air", vehicles=3, horizon_steps=300), num_cycles=400)
    parallel_api_test(parallel_env(scene="crossing3d", domain="water", vehicles=2, horizon_steps=100), num_cycles=150)


def run(seed, vehicles=3, steps=200):
    env = TeamMonitoringEnv(scene="env1", domain="air", vehicles=vehicles, horizon_steps=steps)
    policy = huauv.Policy("bug2", scene="env1")
    obs, _ = env.reset(seed=seed)
    trace = []
    while env.agents:
        batch = np.stack([obs[a] for a in env.agents])
        acts = policy.act(batch)
        obs, rewards, terms, truncs, infos = env.step(dict(zip(env.agents, acts)))
        trace.append((np.stack(list(obs.values())).copy(), dict(rewards)))
    return env, trace


def test_the_same_seed_gives_the_same_team_episode_and_the_targets_are_shared():
    env_a, a = run(3)
    _, b = run(3)
    assert len(a) == len(b) == 200
    for (oa, ra), (ob, rb) in zip(a, b):
        assert np.array_equal(oa, ob) and ra == rb
    stats = env_a.team_stats()
    assert stats["steps"] == 200
    assert sum(stats["visits"]) > 0 and 0 < stats["mean_sigma"] <= stats["max_sigma"]
    # Every vehicle sees the same uncertainties (observation value 6 + 7i + 3 is sigma_i).
    last = a[-1][0]
    sigma = last[:, [6 + 7 * i + 3 for i in range(3)]]
    assert np.all(sigma == sigma[0])


def test_bad_team_input_is_refused_by_name():
    with pytest.raises(ValueError, match="vehicles"):
        TeamMonitoringEnv(vehicles=0)
    with pytest.raises(ValueError, match="task.vehicles"):
        TeamMonitoringEnv(vehicles=99)
    env = TeamMonitoringEnv(scene="env1", domain="air", vehicles=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="no action"):
        env.step({"vehicle_0": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match="expected \\(2,\\)"):
        env.step({"vehicle_0": np.zeros(3, np.float32), "vehicle_1": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match="non-finite"):
        env.step({"vehicle_0": np.full(2, np.nan, np.float32), "vehicle_1": np.zeros(2, np.float32)})


def test_the_teammates_relative_positions_are_an_option():
    plain = TeamMonitoringEnv(scene="env2", domain="air", vehicles=3)
    env = TeamMonitoringEnv(scene="env2", domain="air", vehicles=3, observe_teammates=True, horizon_steps=200)
    assert env.observation_space("vehicle_0").shape[0] == plain.observation_space("vehicle_0").shape[0] + 2 * 4
    parallel_api_test(env, num_cycles=250)
    obs, _ = env.reset(seed=5)
    for agent, o in obs.items():
        blocks = o[-8:].reshape(2, 4)
        assert np.all(blocks[:, 0] == 1.0), agent  # both teammates present, nearest first
        assert blocks[0, 1] <= blocks[1, 1]
        assert np.allclose(blocks[:, 2] ** 2 + blocks[:, 3] ** 2, 1.0, atol=1e-5)


def test_many_teams_step_at_once_in_the_native_vector_env():
    import gymnasium as gym

    envs = gym.make_vec("huauv/Env2-Air-v0", num_envs=12, vehicles=3, observe_teammates=True, horizon_steps=150)
    assert envs.single_observation_space.shape[0] == TeamMonitoringEnv(
        scene="env2", vehicles=3, observe_teammates=True
    ).observation_space("vehicle_0").shape[0]
    obs, info = envs.reset(seed=11)
    assert obs.shape[0] == 12 and not info["active"].any()
    inactive = 0
    for _ in range(150):
        obs, rewards, terms, truncs, info = envs.step(np.tile([1.0, 0.1], (12, 1)).astype(np.float32))
        inactive += int((~info["active"]).sum())
        # Rows 3k..3k+2 are team k: they share their targets' uncertainty.
        sigma = info["sigma"].reshape(4, 3, 3)
        active = info["active"].reshape(4, 3)
        for k in range(4):
            rows = sigma[k][active[k]]
            assert np.all(rows == rows[0]) if len(rows) else True
        assert np.all(rewards[~info["active"]] == 0.0)
    assert inactive > 0, "full ahead, some vehicles collide while their team goes on"
    envs.close()
    with pytest.raises(ValueError, match="task.vehicles"):
        gym.make_vec("huauv/Env2-Air-v0", num_envs=7, vehicles=3)
