"""The native vector env against the same number of single envs, in both autoreset modes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import huauv


def test_make_vec_uses_the_native_vector_env():
    envs = gym.make_vec("huauv/Env2-Water-v0", num_envs=4)
    assert isinstance(envs.unwrapped, huauv.VectorMonitoringEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert envs.observation_space.shape == (4, 51)
    assert envs.action_space.shape == (4, 2)
    obs, info = envs.reset(seed=3)
    assert obs.shape == (4, 51) and obs.dtype == np.float32
    assert info["sigma"].shape == (4, 3) and info["_sigma"].all()
    obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert rewards.shape == (4,) and terminated.dtype == bool and truncated.dtype == bool
    envs.close()


def single_rollouts(n, seed, actions, mode, horizon, scene="env2", domain="air", **settings):
    """What n Gymnasium single envs give, sub-env i seeded seed + i, under `mode`."""
    envs = [huauv.MonitoringEnv(scene, domain, horizon_steps=horizon, **settings) for _ in range(n)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    steps = []
    pending = [False] * n
    for a in actions:
        rows = []
        for i, e in enumerate(envs):
            if mode == AutoresetMode.NEXT_STEP and pending[i]:
                o, _ = e.reset()
                rows.append((o, 0.0, False, False, None))
                pending[i] = False
                continue
            o, r, term, trunc, _ = e.step(a[i])
            final = None
            if term or trunc:
                if mode == AutoresetMode.NEXT_STEP:
                    pending[i] = True
                else:
                    final = o
                    o, _ = e.reset()
            rows.append((o, r, term, trunc, final))
        steps.append(rows)
    return obs, steps


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("threads", [1, 2])
def test_vector_env_is_bit_identical_to_single_envs(mode, threads):
    n, seed, horizon, steps = 6, 20, 35, 120
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.2, 1.2, (steps, n, 2)).astype(np.float32)
    first, expected = single_rollouts(n, seed, actions, mode, horizon)
    envs = huauv.VectorMonitoringEnv(
        num_envs=n, scene="env2", domain="air", autoreset_mode=mode, threads=threads, horizon_steps=horizon
    )
    obs, _ = envs.reset(seed=seed)
    np.testing.assert_array_equal(obs, first)
    ended = 0
    for k in range(steps):
        obs, rewards, terminated, truncated, info = envs.step(actions[k])
        for i, (o, r, term, trunc, final) in enumerate(expected[k]):
            np.testing.assert_array_equal(obs[i], o, err_msg=f"step {k} env {i}")
            assert rewards[i] == r and terminated[i] == term and truncated[i] == trunc
            if term or trunc:
                ended += 1
                assert info["_episode"][i]
                assert info["episode"]["l"][i] >= 1
                if mode == AutoresetMode.SAME_STEP:
                    assert info["_final_obs"][i]
                    np.testing.assert_array_equal(info["final_obs"][i], final)
                    assert "sigma" in info["final_info"]
            elif "_episode" in info:
                assert not info["_episode"][i]
    assert ended >= n * 2


def test_the_3d_crossing_task_in_the_vector_env_is_bit_identical_to_single_envs():
    # Three action values (speed, yaw rate, climb); the envs dive and climb through the surface,
    # so the sensor changes from the LiDAR to the sonar and back within the batch.
    n, seed, horizon, steps = 4, 7, 60, 130
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1.0, 1.0, (steps, n, 3)).astype(np.float32)
    actions[:, :, 2] = np.where(np.arange(steps)[:, None] < 60, -1.0, 1.0)
    first, expected = single_rollouts(
        n, seed, actions, AutoresetMode.NEXT_STEP, horizon, scene="crossing3d"
    )
    envs = gym.make_vec("huauv/Crossing-v0", num_envs=n, horizon_steps=horizon)
    assert envs.single_action_space.shape == (3,)
    obs, _ = envs.reset(seed=seed)
    np.testing.assert_array_equal(obs, first)
    media = set()
    for k in range(steps):
        obs, rewards, terminated, truncated, _ = envs.step(actions[k])
        for i, (o, r, term, trunc, _) in enumerate(expected[k]):
            np.testing.assert_array_equal(obs[i], o, err_msg=f"step {k} env {i}")
            assert rewards[i] == r and terminated[i] == term and truncated[i] == trunc
        media.update(obs[:, -4].tolist())  # the medium flag (then 3 relative heights)
    assert media == {0.0, 1.0}
    with pytest.raises(ValueError, match=r"expected \(4, 3\)"):
        envs.unwrapped.step(np.zeros((n, 2), np.float32))
    envs.close()


def test_episode_statistics_match_what_record_episode_statistics_counts():
    n, horizon = 3, 25
    envs = huauv.VectorMonitoringEnv(num_envs=n, scene="env1", domain="water", horizon_steps=horizon)
    envs.reset(seed=0)
    returns = np.zeros(n)
    lengths = np.zeros(n, int)
    seen = 0
    for _ in range(horizon + 1):
        _, rewards, terminated, truncated, info = envs.step(np.zeros((n, 2), np.float32))
        returns += rewards
        lengths += 1
        if "_episode" in info:
            for i in np.flatnonzero(info["_episode"]):
                assert info["episode"]["l"][i] == lengths[i]
                assert info["episode"]["r"][i] == pytest.approx(returns[i], rel=1e-5)
                seen += 1
            break
    assert seen == n


def test_sub_env_i_gets_seed_plus_i():
    envs = huauv.VectorMonitoringEnv(num_envs=3, scene="env1", domain="air")
    obs, _ = envs.reset(seed=100)
    for i in range(3):
        single, _ = huauv.MonitoringEnv("env1", "air").reset(seed=100 + i)
        np.testing.assert_array_equal(obs[i], single)


def test_bad_actions_are_refused_for_the_whole_batch():
    envs = huauv.VectorMonitoringEnv(num_envs=2, scene="env1", domain="air")
    obs, _ = envs.reset(seed=1)
    with pytest.raises(ValueError, match="expected \\(2, 2\\)"):
        envs.step(np.zeros((3, 2), np.float32))
    bad = np.zeros((2, 2), np.float32)
    bad[1, 0] = np.nan
    with pytest.raises(huauv.errors.ActionError, match="env 1"):
        envs.step(bad)
    again, *_ = envs.step(np.zeros((2, 2), np.float32))
    single = huauv.MonitoringEnv("env1", "air")
    single.reset(seed=1)
    np.testing.assert_array_equal(again[0], single.step(np.zeros(2, np.float32))[0])


def test_copy_false_returns_the_internal_buffers():
    envs = huauv.VectorMonitoringEnv(num_envs=2, scene="env1", domain="air", copy=False)
    a, _ = envs.reset(seed=0)
    b, *_ = envs.step(np.zeros((2, 2), np.float32))
    assert a is b


def test_step_releases_the_gil():
    """Another Python thread runs while the vector env steps: the Rust call does not hold the GIL."""
    import threading
    import time

    envs = huauv.VectorMonitoringEnv(num_envs=256, scene="env2", domain="air", threads=1)
    envs.reset(seed=0)
    actions = np.zeros((256, 2), np.float32)
    stamps = []
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            stamps.append(time.perf_counter())

    t = threading.Thread(target=spin)
    t.start()
    calls = []
    try:
        for _ in range(20):
            start = time.perf_counter()
            envs._venv.step(actions)
            calls.append((start, time.perf_counter()))
    finally:
        stop.set()
        t.join()
    # Stamps strictly inside a call (a margin off each end) can only come from the other
    # thread running while Rust worked.
    times = np.sort(np.array(stamps))
    inside = sum(
        int(np.searchsorted(times, b - 0.2 * (b - a)) - np.searchsorted(times, a + 0.2 * (b - a)))
        for a, b in calls
    )
    assert inside > 0, "no Python ran during 20 native steps"


def test_the_rust_benchmarks_run_in_process_and_name_a_bad_scene():
    """`benches/python_env.py` sets the Python envs against these (the CLI's own functions)."""
    from huauv import _huauv

    assert _huauv.bench_env("env2", "air", 300) > 0
    assert _huauv.bench_vector("env2", "air", 4, 2, 0.01) > 0
    with pytest.raises(huauv.Error, match="no-such-scene"):
        _huauv.bench_env("no-such-scene", "air", 10)
    with pytest.raises(huauv.Error, match="policy"):
        _huauv.bench_env("env2", "air", 10, policy="no-such-policy")
