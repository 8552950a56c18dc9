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
