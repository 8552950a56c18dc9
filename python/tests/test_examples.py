"""Every script in examples/ runs as written (with small budgets here)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import REPO

RUNS = {
    "random_agent.py": ["--steps", "60"],
    "sb3_sac.py": ["--timesteps", "300", "--trials", "1", "--horizon", "40", "--episode-steps", "50"],
    "rllib_ppo.py": [
        "--iterations", "1", "--num-env-runners", "1", "--num-envs-per-env-runner", "4", "--episode-steps", "50",
        "--train-batch-size", "200", "--trials", "1", "--horizon", "40",
    ],
    "cleanrl_sac_continuous.py": [
        "--total-timesteps", "400", "--learning-starts", "200", "--batch-size", "32",
        "--eval-trials", "1", "--eval-horizon", "40", "--episode-steps", "50",
    ],
}


def test_every_example_is_covered():
    assert sorted(p.name for p in (REPO / "examples").glob("*.py")) == sorted(RUNS)


@pytest.mark.parametrize("script", sorted(RUNS))
def test_example_runs(script, tmp_path):
    if script != "random_agent.py":
        pytest.importorskip("torch")
    if script == "rllib_ppo.py" and os.environ.get("CI") != "true":
        pytest.importorskip("ray.rllib")
    args = list(RUNS[script])
    if "--out" not in args and script != "random_agent.py":
        args += ["--out", str(tmp_path / "out")]
    done = subprocess.run(
        [sys.executable, str(REPO / "examples" / script), *args], capture_output=True, text=True, cwd=tmp_path
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
