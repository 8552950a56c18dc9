"""PPO's collectors as Ray actors (issue 36, point 7), on a two-node cluster on 127.0.0.1: in
lock-step, two collectors write the run `huauv train --algo ppo` writes, and a run resumes on
Ray as with the CLI; async mode trains and counts its stale and dropped rollouts; bad settings
are refused by name before any actor starts."""

from __future__ import annotations

import os

# Ray on loopback only: with this, every node and the driver use 127.0.0.1 (read at import).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli

if os.environ.get("CI") == "true":
    import ray
else:
    ray = pytest.importorskip("ray")

import huauv
from huauv.train import PpoRayTrainer, train

#: A small run: 8 envs on one thread each, 32-step rollouts, short episodes (some end in every
#: rollout, so truncations bootstrap), 256 env steps an iteration.
TINY_CONFIG = """envs = 8
rollout_steps = 32
epochs = 2
minibatches = 4
hidden = 16
episode_steps = 48
threads = 1
seed = 7
"""
PER_ITERATION = 8 * 32
TIMINGS = ("env_s", "inference_s", "update_s")


@pytest.fixture
def config(tmp_path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_CONFIG)
    return path


def untimed(run: Path) -> list[dict[str, str]]:
    """iterations.csv without the wall times."""
    lines = (run / "iterations.csv").read_text().splitlines()
    header = lines[0].split(",")
    return [{k: v for k, v in zip(header, line.split(",")) if k not in TIMINGS} for line in lines[1:]]


def same_actions(run_a: Path, run_b: Path) -> bool:
    env = huauv.MonitoringEnv("env1", "air")
    obs, _ = env.reset(seed=0)
    batch = np.stack([obs + np.float32(0.01 * i) for i in range(32)])
    return bool(np.array_equal(huauv.policy(f"ppo:{run_a}").act(batch), huauv.policy(f"ppo:{run_b}").act(batch)))


def state(run: Path) -> dict:
    return json.loads((run / "checkpoint" / "state.json").read_text())


def on_ray(**settings) -> Path:
    return train(algo="ppo", worker_cpus=0.5, learner_cpus=0.5, progress=False, **settings)


def test_lockstep_collectors_write_the_run_huauv_train_ppo_writes(cluster, config, tmp_path):
    reference, two = tmp_path / "cli", tmp_path / "ray"
    done = run_cli("train", "--algo", "ppo", "--config", str(config), "--out", str(reference), "--env-steps",
                   str(3 * PER_ITERATION))
    assert done.returncode == 0, done.stderr
    assert on_ray(out=two, collectors=2, config=config, env_steps=3 * PER_ITERATION) == two / "checkpoint"
    rows = untimed(two)
    assert len(rows) == 3 and sum(int(r["episodes"]) for r in rows) > 0
    assert rows == untimed(reference)
    # The networks and the reward scale, bit for bit (the network files hold per-process
    # parameter ids besides the weights).
    assert same_actions(reference, two)
    for key in ("progress", "reward_scale", "ppo"):
        assert state(two)[key] == state(reference)[key], key
    s = train.last_summary
    assert (s["collectors"], s["stale_rollouts"], s["rollouts_taken"]) == (2, 0, 6)
    # Each collector stepped its block of the envs.
    assert sorted((c["first_env"], c["envs"]) for c in s["collector_placements"]) == [(0, 4), (4, 4)]


def test_a_run_resumes_on_ray_as_with_huauv_train(cluster, config, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    on_ray(out=a, collectors=2, config=config, env_steps=2 * PER_ITERATION)
    shutil.copytree(a, b)
    on_ray(resume=a, collectors=2, env_steps=4 * PER_ITERATION)
    done = run_cli("train", "--algo", "ppo", "--resume", str(b), "--env-steps", str(4 * PER_ITERATION))
    assert done.returncode == 0, done.stderr
    assert [r["iteration"] for r in untimed(a)] == ["0", "1", "2", "3"]
    assert untimed(a) == untimed(b)
    assert same_actions(a, b)


def test_async_collectors_train_and_count_stale_and_dropped_rollouts(cluster, config, tmp_path):
    run = tmp_path / "async"
    t = PpoRayTrainer(dict(out=str(run), config=str(config), env_steps=4 * PER_ITERATION), mode="async",
                      collectors=2, worker_cpus=0.5, learner_cpus=0.5)
    checkpoint = t.run()
    s = t.summary()
    assert checkpoint == run / "checkpoint" and (checkpoint / "state.json").is_file()
    assert s["iterations"] == s["total_iterations"] == 4 and s["env_steps"] == 4 * PER_ITERATION
    assert [r["iteration"] for r in untimed(run)] == ["0", "1", "2", "3"]
    # Each batch is two collectors' rollouts of 4 envs; every rollout taken was learnt from or
    # dropped after the last iteration, and no more were stale than were learnt from.
    assert s["rollouts_taken"] == 2 * 4 + s["dropped_rollouts"]
    assert 0 <= s["stale_rollouts"] <= 2 * 4
    # The run is a policy like any other.
    env = huauv.MonitoringEnv("env1", "air")
    obs, _ = env.reset(seed=0)
    action = huauv.policy(f"ppo:{run}").act(obs[None, :])
    assert action.shape == (1, 2) and np.all(np.isfinite(action))


def test_the_command_line_trains_ppo_on_a_running_cluster_and_refuses_dsac_flags(cluster, config, tmp_path):
    out = tmp_path / "cli_ray"
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    done = subprocess.run(
        [sys.executable, "-m", "huauv.train", "--algo", "ppo", "--ray", cluster.address, "--collectors", "2",
         "--mode", "async", "--out", str(out), "--config", str(config), "--env-steps", str(PER_ITERATION),
         "--worker-cpus", "0.5", "--learner-cpus", "0.5"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"checkpoint: {out / 'checkpoint'}" in done.stdout
    done = subprocess.run(
        [sys.executable, "-m", "huauv.train", "--algo", "ppo", "--ray", cluster.address, "--workers", "3",
         "--out", str(tmp_path / "x")], capture_output=True, text=True, env=env, timeout=120,
    )
    assert done.returncode == 2 and "unknown setting `workers`" in done.stderr, done.stderr[-2000:]


def test_bad_settings_are_refused_by_name(cluster, config, tmp_path):
    with pytest.raises(huauv.errors.Error, match="collectors.*3 collectors do not split the run's 8 envs"):
        on_ray(out=tmp_path / "a", collectors=3, config=config)
    with pytest.raises(huauv.errors.ArgumentError, match="unknown setting `episodes`"):
        on_ray(out=tmp_path / "b", episodes=10)
    with pytest.raises(huauv.errors.ArgumentError, match="envs_per_actor 2: a DSAC setting"):
        on_ray(out=tmp_path / "c", envs_per_actor=2)
    with pytest.raises(huauv.errors.ArgumentError, match="mode `sideways`"):
        on_ray(out=tmp_path / "d", mode="sideways", config=config)
    with pytest.raises(huauv.errors.ArgumentError, match="collectors 0: a whole number"):
        PpoRayTrainer(dict(out=str(tmp_path / "e")), collectors=0)
    with pytest.raises(huauv.errors.Error, match="not both"):
        on_ray(out=tmp_path / "f", resume=tmp_path / "f")
    # A run that does not fit the cluster is refused by its numbers, not left waiting.
    with pytest.raises(huauv.errors.PlacementError, match="2 collector actor\\(s\\) of 1 CPU each.*`--worker-cpus"):
        train(algo="ppo", out=tmp_path / "g", collectors=2, config=config, progress=False)
    # The one-process loop's overlap has no meaning for actors (async mode is theirs).
    overlapped = tmp_path / "overlap.toml"
    overlapped.write_text(TINY_CONFIG + "overlap_update = true\n")
    with pytest.raises(huauv.errors.Error, match="overlap_update is the one-process loop's.*mode='async'"):
        on_ray(out=tmp_path / "h", config=overlapped)
    assert not any((tmp_path / name).exists() for name in "abcdefgh")
