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


@pytest.fixture(scope="module")
def cluster():
    """Two nodes of one CPU each, as `ray start --head` and a second `ray start --address`."""
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    c.add_node(num_cpus=1)
    ray.init(address=c.address, include_dashboard=False, log_to_driver=False)
    assert c.address.startswith("127.0.0.1:"), c.address
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    yield c
    ray.shutdown()
    c.shutdown()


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
