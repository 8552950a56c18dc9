"""The Gymnasium environment: the checkers, determinism, info, rendering, registration."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import huauv
from conftest import REPO, has_adapter


@pytest.mark.parametrize("env_id", huauv.ENV_IDS)
def test_gymnasium_checker_passes_on_every_registered_id(env_id):
    env = gym.make(env_id, horizon_steps=300)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_the_four_cells_and_the_crossing_scene_are_registered():
    assert huauv.ENV_IDS == (
        "huauv/Env1-Air-v0",
        "huauv/Env1-Water-v0",
        "huauv/Env2-Air-v0",
        "huauv/Env2-Water-v0",
        "huauv/Crossing-Air-v0",
        "huauv/Crossing-Water-v0",
        "huauv/Crossing3d-Air-v0",
        "huauv/Crossing3d-Water-v0",
        "huauv/Crossing-v0",
    )
    env = gym.make("huauv/Env2-Water-v0")
    assert env.unwrapped.scene == "env2" and env.unwrapped.domain == "water"


def test_the_3d_crossing_task_dives_through_the_surface_and_senses_by_medium():
    env = gym.make("huauv/Crossing-v0")
    planar = gym.make("huauv/Crossing-Air-v0")
    assert env.action_space.shape == (3,) and planar.action_space.shape == (2,)
    # The 2-D layout, then height, height above the surface, climb rate, medium, and one
    # relative height per target.
    assert env.observation_space.shape[0] == planar.observation_space.shape[0] + 4 + 3
    obs, _ = env.reset(seed=2)
    height0, medium0 = obs[-7], obs[-4]
    assert medium0 == 0.0 and height0 > 0.5
    for _ in range(150):
        obs, _, terminated, _, info = env.step(np.array([-1.0, 0.0, -1.0], np.float32))
        assert not terminated and not info["action_clamped"]
        assert env.observation_space.contains(obs)
    # Down at the floor's clearance, under water: the sonar's sectors.
    assert obs[-4] == 1.0 and obs[-7] < 0.25
    # The 2-D task's actions have two values: a third is refused, naming both lengths.
    planar.reset(seed=2)
    with pytest.raises(ValueError, match=r"expected \(2,\)"):
        planar.unwrapped.step(np.array([0.0, 0.0, 0.5], np.float32))
    env.close()
    planar.close()


def test_module_prefixed_id_works_without_importing_huauv_first():
    code = (
        "import gymnasium as gym, sys\n"
        "assert 'huauv' not in sys.modules\n"
        "env = gym.make('huauv:huauv/Env1-Air-v0')\n"
        "obs, info = env.reset(seed=3)\n"
        "print(obs.shape[0])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout.strip()) == 51


def test_a_scene_file_path_works_and_settings_apply():
    env = huauv.MonitoringEnv(scene=str(REPO / "scenes" / "env1.toml"), domain="air", horizon_steps=7)
    env.reset(seed=0)
    for k in range(7):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        if terminated:
            break
    assert truncated or terminated
    assert env.episode_stats()["steps"] <= 7


def test_spaces_are_finite_and_the_action_is_normalised():
    env = huauv.MonitoringEnv("env1", "air")
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    assert env.observation_space.dtype == np.float32
    assert env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, [-1, -1])
    np.testing.assert_array_equal(env.action_space.high, [1, 1])


def rollout(env, seed, steps, actions_seed=0):
    rng = np.random.default_rng(actions_seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    rewards = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        trace.append(obs)
        rewards.append(reward)
        assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
        if terminated or truncated:
            obs, _ = env.reset()
            trace.append(obs)
    return np.array(trace), np.array(rewards)


def test_the_same_seed_gives_the_same_episodes_bit_for_bit():
    a = rollout(huauv.MonitoringEnv("env2", "water", horizon_steps=60), 42, 150)
    b = rollout(huauv.MonitoringEnv("env2", "water", horizon_steps=60), 42, 150)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = rollout(huauv.MonitoringEnv("env2", "water", horizon_steps=60), 43, 150)
    assert not np.array_equal(a[0][:50], c[0][:50])


def test_unseeded_reset_draws_from_gymnasiums_generator():
    env = huauv.MonitoringEnv("env1", "air")
    first, info = env.reset()
    assert info["seed"] is not None
    again, _ = huauv.MonitoringEnv("env1", "air").reset(seed=info["seed"])
    np.testing.assert_array_equal(first, again)


def test_info_carries_sigma_visits_collision_and_clamping():
    env = huauv.MonitoringEnv("env1", "air")
    obs, info = env.reset(seed=1)
    assert info["sigma"].shape == (3,) and info["visit_count"].tolist() == [0, 0, 0]
    _, _, _, _, info = env.step(np.array([2.0, 0.0], np.float32))
    assert info["action_clamped"] is True
    assert info["collided"] is False and info["collision"] is None
    # Full speed straight ahead ends at a wall sooner or later: the reason names it.
    for _ in range(2000):
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and info["collided"] is True and info["near_miss"] is False
    assert info["collision"].startswith("wall") and reward < 0


def test_a_near_miss_margin_ends_the_run_before_the_wall():
    # Training only: within 0.3 m of the wall the episode ends as a collision does, sooner.
    def run(**settings):
        env = huauv.MonitoringEnv("env1", "air", **settings)
        env.reset(seed=1)
        for step in range(2000):
            _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
            if terminated:
                return step, reward, info
        raise AssertionError("the run never ended")

    hit_step, _, hit = run()
    step, reward, info = run(near_miss_m=0.3)
    assert step < hit_step and reward < -50
    assert info["near_miss"] is True and info["collided"] is False and info["collision"] is None
    assert not hit["near_miss"]
    with pytest.raises(huauv.errors.InvalidError, match="near_miss_m"):
        huauv.MonitoringEnv("env1", "air", near_miss_m=-1.0)
    # With near_miss_ends=False the margin is charged once, on entering, and the run goes on
    # to the wall's contact on the plain run's step.
    env = huauv.MonitoringEnv("env1", "air", near_miss_m=0.3, near_miss_ends=False)
    env.reset(seed=1)
    charged = []
    for step in range(2000):
        _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
        if info["near_miss"]:
            charged.append(step)
            assert not terminated and reward < -50
        if terminated:
            break
    assert info["collided"] and step == hit_step and len(charged) == 1 and charged[0] < hit_step


def test_the_approach_shaping_can_measure_the_way_round_the_risers():
    # Training only: approach_geodesic measures the progress along the free path round the
    # risers; in the empty tank that is the straight line, bit for bit.
    def rewards(scene, **settings):
        env = huauv.MonitoringEnv(
            scene, "air", approach_reward_per_m=2.0, approach_discount=1.0,
            reward_per_sigma=0.0, **settings,
        )
        policy = huauv.policy("pursuit")
        obs, _ = env.reset(seed=3)
        out = []
        for _ in range(1500):
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            out.append(reward)
            if terminated or truncated:
                break
        return np.array(out)

    assert np.array_equal(rewards("env1"), rewards("env1", approach_geodesic=True))
    straight, round_risers = rewards("env2"), rewards("env2", approach_geodesic=True)
    assert straight.shape == round_risers.shape
    assert np.abs(straight - round_risers).max() > 0.01
    with pytest.raises(huauv.errors.InvalidError, match="approach_geodesic_clearance_m"):
        huauv.MonitoringEnv("env2", "air", approach_geodesic=True, approach_geodesic_clearance_m=-1.0)


def test_the_clearance_potential_charges_coming_close_and_pays_back_leaving():
    # Training only: a repulsive potential round the geometry. Straight at a wall, each step
    # near it is charged, the collision keeps what it ended at; the per-step difference from
    # the plain run is the change of -rate * max(0, margin - footprint clearance).
    def run(**settings):
        env = huauv.MonitoringEnv("env1", "air", **settings)
        env.reset(seed=3)
        out = []
        while True:
            _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
            out.append(reward)
            if terminated or truncated:
                return np.array(out), info

    plain, _ = run()
    shaped, info = run(clearance_potential_per_m=20.0, clearance_potential_margin_m=1.0)
    assert info["collided"] and plain.shape == shaped.shape
    paid = shaped - plain
    assert (paid <= 1e-4).all() and (paid < -1e-4).sum() >= 5
    # Telescoped: the hull ends on the wall, its footprint circle past it (its clearance below
    # 0), so a little over 20 * 1.0 is charged in all.
    assert 20.0 < -paid.sum() < 23.0
    with pytest.raises(huauv.errors.InvalidError, match="clearance_potential_margin_m"):
        huauv.MonitoringEnv("env1", "air", clearance_potential_per_m=1.0, clearance_potential_margin_m=-1.0)


def test_starts_near_the_obstacles_put_a_riser_within_the_band():
    # Training only: every episode starts at rest with the footprint circle (0.354 m) 0.2-0.5 m
    # clear of one of Env 2's risers (0.3 m round, at x, y = +-2.5 m); an ordinary start keeps
    # it 1 m clear of everything.
    risers = np.array([[2.5, 2.5], [-2.5, 2.5], [-2.5, -2.5], [2.5, -2.5]])

    def riser_clearance_m(**settings):
        env = huauv.MonitoringEnv("env2", "air", **settings)
        out = []
        for seed in range(20):
            obs, _ = env.reset(seed=seed)
            assert obs[4] == 0.0  # at rest
            position_m = obs[:2].astype(np.float64) * 5.0
            out.append(np.linalg.norm(risers - position_m, axis=1).min() - 0.3 - 0.354)
        return np.array(out)

    near = riser_clearance_m(
        start_near_obstacles_fraction=1.0, start_near_obstacles_min_m=0.2, start_near_obstacles_max_m=0.5
    )
    assert ((near > 0.2 - 1e-3) & (near < 0.5 + 1e-3)).all(), near
    assert (riser_clearance_m() > 1.0 - 1e-3).all()
    with pytest.raises(huauv.errors.InvalidError, match="start_near_obstacles_max_m"):
        huauv.MonitoringEnv("env2", "air", start_near_obstacles_min_m=0.5, start_near_obstacles_max_m=0.2)


def test_visits_are_reported_with_their_targets():
    env = huauv.MonitoringEnv("env1", "air", horizon_steps=3000)
    policy = huauv.policy("pursuit")
    obs, info = env.reset(seed=5)
    visited = []
    for _ in range(3000):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        visited += info["visited"]
        if terminated or truncated:
            break
    assert visited and set(visited) <= {0, 1, 2}
    assert info["visit_count"].sum() == len(visited)


@pytest.mark.skipif(not has_adapter(), reason="no wgpu adapter (install mesa-vulkan-drivers)")
@pytest.mark.parametrize("camera", ["chase", "top"])
def test_rgb_array_frames_come_from_the_renderer(camera):
    env = gym.make("huauv/Env2-Air-v0", render_mode="rgb_array", camera=camera, render_size=(96, 64))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 1.0, "the frame shows something"
    env.close()
    env.close()


def test_close_twice_without_rendering():
    env = gym.make("huauv/Env1-Water-v0")
    env.reset(seed=0)
    env.close()
    env.close()
