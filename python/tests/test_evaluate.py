"""The paper's evaluation from Python: named policies as the CLI runs them, Python callables
scored on the same seeds, and `huauv compare` on the results."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import huauv
from conftest import run_cli

SMALL = dict(scenes=["env1", "env2"], domains=["air", "water"], trials=3, horizon=200, seed=5, progress=False)


def steer(obs: np.ndarray) -> np.ndarray:
    """Full speed, turning towards the pursued target (observation layout: 6 vehicle values,
    then 7 per target: range, cos, sin, sigma, pursued, v_fwd, v_left)."""
    targets = obs[:, 6 : 6 + 21].reshape(len(obs), 3, 7)
    pursued = targets[:, :, 4].argmax(axis=1)
    rows = np.arange(len(obs))
    sin_b, cos_b = targets[rows, pursued, 2], targets[rows, pursued, 1]
    turn = np.clip(1.5 * np.arctan2(sin_b, cos_b), -1, 1)
    return np.stack([np.ones(len(obs)), turn], axis=1)


def test_a_named_policy_writes_what_the_cli_writes(tmp_path):
    result = huauv.evaluate(huauv.policy("bug2"), out=tmp_path / "py", **SMALL)
    assert {"trials.csv", "summary.csv", "table.md"} <= {p.split("/")[-1] for p in result["files"]}
    done = run_cli(
        "eval", "--policy", "bug2", "--scenes", "env1,env2", "--domains", "air,water",
        "--trials", "3", "--horizon", "200", "--seed", "5", "--out", str(tmp_path / "cli"),
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "py" / "trials.csv").read_text() == (tmp_path / "cli" / "trials.csv").read_text()
    assert (tmp_path / "py" / "table.md").read_text() == (tmp_path / "cli" / "table.md").read_text()
    assert len(result["trials"]) == 12 and len(result["cells"]) == 4
    # Every trial stands for the horizon, also one whose vehicle was lost before it.
    assert all(t["horizon_steps"] == 200 for t in result["trials"])


def test_a_python_callable_is_scored_on_the_same_seeds_and_compare_pairs_it(tmp_path):
    calls = []

    def policy(obs):
        calls.append(len(obs))
        return steer(obs)

    result = huauv.evaluate(policy, out=tmp_path / "steer", name="steer", **SMALL)
    assert calls[0] == 12, "all trials of all cells in one batch"
    assert max(calls) == 12 and min(calls) >= 1
    assert "steer" in result["table"]
    again = huauv.evaluate(steer, out=tmp_path / "steer2", name="steer", **SMALL)
    assert (tmp_path / "steer" / "trials.csv").read_text() == (tmp_path / "steer2" / "trials.csv").read_text()
    huauv.evaluate(huauv.policy("bug2"), out=tmp_path / "bug2", **SMALL)
    seeds = {(t["scene"], t["domain"], t["trial"]): t["seed"] for t in result["trials"]}
    bug2 = huauv.evaluate(huauv.policy("bug2"), out=tmp_path / "bug2b", **SMALL)
    assert seeds == {(t["scene"], t["domain"], t["trial"]): t["seed"] for t in bug2["trials"]}
    done = run_cli("compare", str(tmp_path / "steer"), str(tmp_path / "bug2"))
    assert done.returncode == 0, done.stderr
    assert "env2" in done.stdout


def test_an_sb3_style_predict_works_as_a_policy(tmp_path):
    class Model:
        def predict(self, obs, deterministic=True):
            return steer(obs).astype(np.float32), None

    model = Model()
    result = huauv.evaluate(
        lambda obs: model.predict(obs, deterministic=True)[0], out=tmp_path / "m", name="model", **SMALL
    )
    assert len(result["trials"]) == 12


def test_an_exception_in_the_callable_comes_back_as_itself(tmp_path):
    def broken(obs):
        raise ZeroDivisionError("policy bug")

    with pytest.raises(ZeroDivisionError, match="policy bug"):
        huauv.evaluate(broken, out=tmp_path / "x", **SMALL)
    assert not (tmp_path / "x").exists()


def test_a_wrong_shape_or_nan_from_the_callable_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="expected \\(12, 2\\)"):
        huauv.evaluate(lambda obs: np.zeros((len(obs), 3)), out=tmp_path / "x", **SMALL)
    with pytest.raises(huauv.errors.ActionError, match="non-finite"):
        huauv.evaluate(lambda obs: np.full((len(obs), 2), np.nan), out=tmp_path / "y", **SMALL)


def test_ctrl_c_interrupts_an_evaluation_and_writes_nothing(tmp_path):
    count = [0]

    def interrupting(obs):
        # Holding still: no trial ends early, so the run is far from done at call 20.
        count[0] += 1
        if count[0] == 20:
            os.kill(os.getpid(), signal.SIGINT)  # process-wide, as a Ctrl-C is
        return np.tile(np.array([-1.0, 0.0], np.float32), (len(obs), 1))

    # Python's own Ctrl-C handler, as an interactive session has it (a process started in the
    # background by a shell inherits SIGINT ignored, and Python then installs none).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            huauv.evaluate(interrupting, out=tmp_path / "stopped", **{**SMALL, "horizon": 5000})
    finally:
        signal.signal(signal.SIGINT, previous)
    assert not (tmp_path / "stopped").exists()
    assert count[0] < 5000


def test_results_are_refused_over_existing_ones_unless_forced(tmp_path):
    huauv.evaluate(steer, out=tmp_path / "r", **{**SMALL, "trials": 1})
    with pytest.raises(huauv.errors.StateError, match="already holds results"):
        huauv.evaluate(steer, out=tmp_path / "r", **{**SMALL, "trials": 1})
    huauv.evaluate(steer, out=tmp_path / "r", force=True, **{**SMALL, "trials": 1})


def test_a_policy_is_fitted_to_its_scene_as_the_runner_fits_it(tmp_path):
    # A 12 m x 10 m tank: Bug2 decodes positions with it, in `evaluate` and acting on a
    # Gymnasium env's observations alike (its safety layer once assumed the paper's 10 m tank).
    text = (Path(__file__).resolve().parents[2] / "scenes" / "env2.toml").read_text()
    wide = tmp_path / "wide.toml"
    wide.write_text(text.replace("size_x_m = 10.0", "size_x_m = 12.0").replace('name = "env2"', 'name = "wide"'))
    result = huauv.evaluate(huauv.policy("bug2"), out=tmp_path / "eval", scenes=[str(wide)], domains=["air"],
                            trials=1, horizon=600, seed=2, progress=False)
    trial = result["trials"][0]
    env = huauv.MonitoringEnv(scene=str(wide), domain="air", horizon_steps=600)
    fitted, unfitted = huauv.policy("bug2", scene=str(wide)), huauv.policy("bug2")
    obs, _ = env.reset(seed=int(trial["seed"]))
    fitted.reset(int(trial["seed"]))
    unfitted.reset(int(trial["seed"]))
    steps, differ = 0, 0
    done = False
    while not done:
        action = fitted(obs)
        differ += int(not np.array_equal(action, unfitted(obs)))
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        done = terminated or truncated
    stats = env.episode_stats()
    assert steps == trial["steps"] == 600
    assert list(stats["visits"]) == list(trial["visits"]), (stats, trial)
    assert differ > 0, "a 10 m safety layer would act otherwise in this tank"
    env.close()


def test_a_named_policy_acts_in_the_3d_task_with_a_climb():
    # The 3-D task's observation (58 values) in, three action values out: Bug2 climbs or dives
    # towards the pursued target's height.
    env = gym.make("huauv/Crossing-v0")
    policy = huauv.Policy("bug2", scene="crossing3d")
    obs, _ = env.reset(seed=2)
    actions = policy.act(np.stack([obs, obs]).astype(np.float32))
    assert actions.shape == (2, 3)
    pursued = int(np.argmax([obs[6 + 7 * i + 4] for i in range(3)]))
    dz = obs[-3 + pursued]
    assert abs(dz) > 0.01
    assert np.sign(actions[0, 2]) == np.sign(dz)
    env.close()


def test_a_callable_evaluated_in_the_3d_task_gives_three_values_a_row(tmp_path):
    # The 3-D task's batch takes (n, 3): speed, yaw rate, climb. A climb towards the pursued
    # target's height (the vertical block's last three values) crosses the surface.
    def steer_and_climb(obs):
        rows = np.arange(len(obs))
        pursued = obs[:, 6 : 6 + 21].reshape(len(obs), 3, 7)[:, :, 4].argmax(axis=1)
        climb = np.clip(10.0 * obs[rows, obs.shape[1] - 3 + pursued], -1, 1)
        return np.concatenate([steer(obs), climb[:, None]], axis=1)

    small = dict(scenes=["crossing3d"], domains=["air"], trials=2, horizon=300, seed=5, progress=False)
    result = huauv.evaluate(steer_and_climb, out=tmp_path / "c", name="climb", **small)
    assert len(result["trials"]) == 2
    assert all(t["crossings"] is not None for t in result["trials"])
    assert sum(t["crossings"] for t in result["trials"]) > 0, result["trials"]
    with pytest.raises(ValueError, match="expected \\(2, 3\\)"):
        huauv.evaluate(steer, out=tmp_path / "x", **small)
