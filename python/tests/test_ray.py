"""Training on Ray (issue 17): the lock-step trainer on a two-node cluster on 127.0.0.1 writes
the same run as `huauv train`, and a run trained on Ray resumes and evaluates like any other."""

from __future__ import annotations

import os

# Ray on loopback only: with this, every node and the driver use 127.0.0.1 (read at import).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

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
from huauv.train import train

TINY = dict(episodes=6, episode_steps=200, warmup_steps=300, workers=2, hidden=32, quantiles=8, batch_size=32,
            seed=3, checkpoint_every=500)


def cli_flags(settings: dict) -> list[str]:
    return [a for k, v in settings.items() for a in (f"--{k.replace('_', '-')}", str(v))]


def same_actions(run_a: Path, run_b: Path) -> bool:
    env = huauv.MonitoringEnv("env1", "air")
    obs, _ = env.reset(seed=0)
    batch = np.stack([obs + np.float32(0.01 * i) for i in range(32)])
    return bool(np.array_equal(huauv.policy(f"dsac:{run_a}").act(batch), huauv.policy(f"dsac:{run_b}").act(batch)))


def test_lockstep_on_ray_writes_the_same_run_as_huauv_train(cluster, tmp_path):
    reference, on_ray = tmp_path / "cli", tmp_path / "ray"
    done = run_cli("train", "--out", str(reference), *cli_flags(TINY))
    assert done.returncode == 0, done.stderr
    checkpoint = train(out=on_ray, worker_cpus=0.5, learner_cpus=0.5, progress=False, **TINY)
    assert checkpoint == on_ray / "checkpoint"
    for name in ["episodes.csv", "updates.csv", "config.toml", "checkpoint/replay.bin"]:
        assert (reference / name).read_bytes() == (on_ray / name).read_bytes(), name
    assert len((on_ray / "updates.csv").read_text().splitlines()) > 2, "the run made updates"
    # The networks, bit for bit (the checkpoint files hold per-process parameter ids besides).
    assert same_actions(reference, on_ray)
    # Workers ran on both nodes' CPUs: the learner and two workers at half a CPU each.
    assert ray.cluster_resources()["CPU"] == 2.0
    # Both workers in one actor (a vector of two environments): the same run again.
    grouped = tmp_path / "grouped"
    train(out=grouped, envs_per_actor=2, worker_cpus=0.5, learner_cpus=0.5, progress=False, **TINY)
    for name in ["episodes.csv", "updates.csv", "checkpoint/replay.bin"]:
        assert (reference / name).read_bytes() == (grouped / name).read_bytes(), name


def test_a_run_trained_on_ray_resumes_on_ray_and_with_huauv_train(cluster, tmp_path):
    first = dict(TINY, episodes=4)
    a, b = tmp_path / "a", tmp_path / "b"
    for run in (a, b):
        train(out=run, worker_cpus=0.5, learner_cpus=0.5, progress=False, **first)
    # One resumed on Ray, the other by the CLI: the same continuation.
    train(resume=a, episodes=7, worker_cpus=0.5, learner_cpus=0.5, progress=False)
    done = run_cli("train", "--resume", str(b), "--episodes", "7")
    assert done.returncode == 0, done.stderr
    for name in ["episodes.csv", "updates.csv", "checkpoint/replay.bin"]:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    # (Both workers may finish an episode in the last round: 7 or more.)
    assert len((a / "episodes.csv").read_text().splitlines()) >= 1 + 7
    assert same_actions(a, b)
    # And it evaluates as any run does.
    done = run_cli("eval", "--policy", f"dsac:{a}", "--trials", "1", "--horizon", "50", "--scenes", "env1",
                   "--domains", "air", "--out", str(tmp_path / "eval"))
    assert done.returncode == 0, done.stderr


def test_the_command_line_trains_on_a_running_cluster(cluster, tmp_path):
    out = tmp_path / "cli_ray"
    done = subprocess.run(
        [sys.executable, "-m", "huauv.train", "--ray", cluster.address, "--out", str(out), "--worker-cpus", "0.5",
         "--learner-cpus", "0.5", *cli_flags(dict(TINY, episodes=3))],
        capture_output=True, text=True, env=dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0"), timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"checkpoint: {out / 'checkpoint'}" in done.stdout
    assert "python -m huauv.train" in (out / "checkpoint" / "state.json").read_text()


def test_bad_settings_are_refused_by_name(cluster, tmp_path):
    with pytest.raises(huauv.errors.ArgumentError, match="unknown setting `batchsize`"):
        train(out=tmp_path / "x", batchsize=3, progress=False)
    with pytest.raises(huauv.errors.Error, match='unknown residual base "chase": expected none or pursuit'):
        train(out=tmp_path / "y", residual="chase", progress=False, **TINY)
    assert not (tmp_path / "y" / "checkpoint").exists()


def test_a_learner_asking_for_gpus_its_node_lacks_is_refused_not_left_waiting(cluster, tmp_path):
    with pytest.raises(huauv.errors.ArgumentError, match="learner_gpus 2: the driver's node.*has 1 GPU"):
        train(out=tmp_path / "x", learner_gpus=2, progress=False, **TINY)
    assert not (tmp_path / "x" / "checkpoint").exists()


@pytest.mark.skipif("wgpu" not in huauv.LEARNER_DEVICES,
                    reason="the package was built without the gpu feature "
                           "(pip install ./python --config-settings=build-args='--features gpu')")
def test_the_learner_computes_on_its_nodes_gpu_while_the_workers_stay_on_cpus(cluster, tmp_path):
    """Any wgpu adapter serves (lavapipe, a software Vulkan, where the machine has no GPU)."""
    on_gpu, on_cpu = tmp_path / "gpu", tmp_path / "cpu"
    train(out=on_gpu, device="wgpu", learner_gpus=1, worker_cpus=0.5, learner_cpus=0.5, progress=False, **TINY)
    summary = train.last_summary
    assert summary["learner"]["device"].startswith("wgpu"), summary["learner"]
    assert len(summary["learner"]["gpu_ids"]) == 1, "Ray lent the learner the head's GPU"
    assert summary["workers"] and all(w["gpu_ids"] == [] for w in summary["workers"])
    # The same schedule of updates as on the CPU, with finite losses (the networks differ by
    # float rounding: a GPU sums in another order; tests/dsac_gpu.rs bounds that difference).
    train(out=on_cpu, worker_cpus=0.5, learner_cpus=0.5, progress=False, **TINY)
    gpu_updates = (on_gpu / "updates.csv").read_text().splitlines()
    cpu_updates = (on_cpu / "updates.csv").read_text().splitlines()
    assert len(gpu_updates) == len(cpu_updates) > 2
    header = gpu_updates[0].split(",")
    for row_gpu, row_cpu in zip(gpu_updates[1:], cpu_updates[1:]):
        g, c = dict(zip(header, row_gpu.split(","))), dict(zip(header, row_cpu.split(",")))
        assert g["update"] == c["update"]
        for key in ("critic_loss", "actor_loss"):
            if key in g:
                assert np.isfinite(float(g[key])), (key, g)
    assert episode_keys(on_gpu) == episode_keys(on_cpu)
    # The checkpoint a GPU learner wrote acts on the CPU like any other.
    env = huauv.MonitoringEnv("env1", "air")
    obs, _ = env.reset(seed=0)
    action = huauv.policy(f"dsac:{on_gpu}").act(obs[None, :])
    assert action.shape == (1, 2) and np.all(np.isfinite(action))


def episode_keys(run: Path) -> list[tuple[str, str]]:
    rows = [line.split(",") for line in (run / "episodes.csv").read_text().splitlines()[1:]]
    return [(r[1], r[2]) for r in rows]  # (worker, episode seed)


def test_async_mode_trains_and_counts_stale_rounds(cluster, tmp_path):
    from huauv.train import RayTrainer

    t = RayTrainer(dict(TINY, out=str(tmp_path / "async")), mode="async", worker_cpus=0.5, learner_cpus=0.5)
    checkpoint = t.run()
    s = t.summary()
    assert checkpoint.is_dir() and s["episodes"] >= TINY["episodes"] and s["updates"] > 0
    # Rounds are taken one at a time, and some acted with an older actor than the newest.
    assert s["rounds"] >= s["env_steps"] // 50
    assert 0 <= s["stale_rounds"] <= s["rounds"]
    assert len(set(episode_keys(tmp_path / "async"))) == len(episode_keys(tmp_path / "async"))


def test_a_killed_worker_is_replaced_and_its_lost_steps_counted_never_replayed(cluster, tmp_path):
    import signal

    from huauv.train import RayTrainer

    run = tmp_path / "worker_killed"
    t = RayTrainer(dict(TINY, out=str(run), episodes=8), mode="lockstep", worker_cpus=0.5, learner_cpus=0.5)
    rounds = [0]

    def kill_worker_0(trainer):
        rounds[0] += 1
        if rounds[0] == 3:  # mid-episode: 150 of the worker's 200 steps
            os.kill(ray.get(trainer.workers[0].pid.remote()), signal.SIGKILL)

    t.run(on_round=kill_worker_0)
    s = t.summary()
    assert (s["worker_restarts"], s["lost_rounds"], s["lost_steps"]) == (1, 1, 50)
    keys = episode_keys(run)
    assert len(set(keys)) == len(keys) >= 8, "no episode logged twice"
    # The killed worker's episode in progress is gone; it went on with its next one.
    reference = tmp_path / "undisturbed"
    train(out=reference, worker_cpus=0.5, learner_cpus=0.5, progress=False, **dict(TINY, episodes=8))
    first_seed_of_worker_0 = [seed for w, seed in episode_keys(reference) if w == "0"][0]
    assert first_seed_of_worker_0 not in {seed for w, seed in keys if w == "0"}
    # Each round still delivered both workers' 50 steps (the new worker ran the lost round
    # afresh); the dead worker's steps are not among them.
    assert s["env_steps"] == 2 * 50 * s["rounds"]


def test_a_killed_learner_is_resumed_from_its_last_checkpoint(cluster, tmp_path):
    import signal

    from huauv.train import RayTrainer

    run = tmp_path / "learner_killed"
    t = RayTrainer(dict(TINY, out=str(run), episodes=8, checkpoint_every=50), mode="lockstep", worker_cpus=0.5,
                   learner_cpus=0.5)
    rounds = [0]

    def kill_learner(trainer):
        rounds[0] += 1
        if rounds[0] == 12:  # after a checkpoint (every 50 updates)
            os.kill(ray.get(trainer.learner.pid.remote()), signal.SIGKILL)

    checkpoint = t.run(on_round=kill_learner)
    s = t.summary()
    assert s["learner_restarts"] == 1 and s["episodes"] >= 8
    keys = episode_keys(run)
    assert len(set(keys)) == len(keys), "the resumed run dropped the rows after its checkpoint"
    # The run is whole: it evaluates and resumes.
    assert (checkpoint / "state.json").is_file()
    done = run_cli("train", "--resume", str(run), "--episodes", "9")
    assert done.returncode == 0, done.stderr


def test_ctrl_c_writes_a_checkpoint_and_exits_cleanly(cluster, tmp_path):
    import signal
    import time

    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [sys.executable, "-m", "huauv.train", "--ray", cluster.address, "--out", str(out), "--worker-cpus", "0.5",
         "--learner-cpus", "0.5", *cli_flags(dict(TINY, episodes=100000, checkpoint_every=100000))],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0"),
    )
    # Some updates in (updates.csv gets a row every 100), so the driver is in its rounds.
    deadline = time.time() + 180
    log = out / "updates.csv"
    while time.time() < deadline and not (log.exists() and len(log.read_text().splitlines()) > 1):
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    try:
        stdout, stderr = proc.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 130, stderr[-3000:]
    assert "interrupted: checkpoint written to" in stderr
    state = (out / "checkpoint" / "state.json").read_text()
    assert '"updates"' in state
    done = run_cli("train", "--resume", str(out), "--episodes", "1")
    assert done.returncode == 0, done.stderr


def test_one_rllib_iteration_on_the_cluster(cluster, tmp_path):
    """examples/rllib_ppo.py on the two-node cluster: PPO's env runners build huauv's native
    vector env through its vector_entry_point."""
    from conftest import REPO

    done = subprocess.run(
        [sys.executable, str(REPO / "examples" / "rllib_ppo.py"), "--address", cluster.address, "--iterations", "1",
         "--num-env-runners", "2", "--num-envs-per-env-runner", "4", "--episode-steps", "50",
         "--train-batch-size", "200", "--trials", "1", "--horizon", "40", "--out", str(tmp_path / "rllib")],
        capture_output=True, text=True, cwd=tmp_path, timeout=600,
        env=dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0"),
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    assert "iteration 1/1" in done.stdout and "RLLIB-PPO" in done.stdout
    assert (tmp_path / "rllib" / "eval" / "trials.csv").is_file()
