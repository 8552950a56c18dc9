"""Nothing crosses the boundary badly: every bad input is a Python exception naming the cause."""

from __future__ import annotations

import json

import numpy as np
import pytest

import huauv
from huauv import errors


def test_a_nan_action_is_refused_and_simulates_nothing():
    env = huauv.MonitoringEnv("env1", "air")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite action") as e:
        env.step(np.array([np.nan, 0.0], np.float32))
    assert isinstance(e.value, errors.ActionError) and isinstance(e.value, huauv.Error)
    assert env.episode_stats()["steps"] == 0
    env.step(np.zeros(2, np.float32))
    assert env.episode_stats()["steps"] == 1


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((1, 2)), np.zeros(1)])
def test_a_wrong_shape_action_is_a_value_error(action):
    env = huauv.MonitoringEnv("env1", "air")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected \\(2,\\)"):
        env.step(action)


def test_step_before_reset_is_a_state_error():
    with pytest.raises(errors.StateError, match="before reset"):
        huauv.MonitoringEnv("env1", "air").step(np.zeros(2))


def test_unknown_names_are_value_errors_that_list_the_choices():
    with pytest.raises(ValueError, match="env1, env2"):
        huauv.MonitoringEnv("env3", "air")
    with pytest.raises(ValueError, match="expected one of"):
        huauv.MonitoringEnv("env1", "space")
    with pytest.raises(errors.UnknownNameError, match="horizon_steps"):
        huauv.MonitoringEnv("env1", "air", horizon=10)


def test_a_bad_setting_value_names_the_field():
    with pytest.raises(ValueError, match="task.horizon_steps"):
        huauv.MonitoringEnv("env1", "air", horizon_steps=1.5)
    with pytest.raises(ValueError, match="expected a number"):
        huauv.MonitoringEnv("env1", "air", horizon_steps="many")


def test_a_missing_scene_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.toml") as e:
        huauv.MonitoringEnv(str(tmp_path / "nope.toml"), "air")
    assert isinstance(e.value, huauv.Error)


def test_a_malformed_scene_file_names_the_file_and_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[tank]\nsize_x_m = 'ten'\n")
    with pytest.raises(errors.ParseError, match="bad.toml") as e:
        huauv.MonitoringEnv(str(bad), "air")
    assert isinstance(e.value, ValueError)


def test_a_missing_policy_folder_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="no_such_run"):
        huauv.policy(f"dsac:{tmp_path / 'no_such_run'}")


def test_a_corrupt_checkpoint_is_a_huauv_error_naming_the_file(tmp_path):
    shipped = huauv.policy("distilled")
    assert shipped.name == "distilled"
    run = tmp_path / "corrupt"
    run.mkdir()
    (run / "state.json").write_text("{ not json")
    (run / "actor.bpk").write_bytes(b"\x00\x01garbage")
    with pytest.raises(huauv.Error, match="state.json"):
        huauv.policy(f"dsac:{run}")
    (run / "state.json").write_text(json.dumps({"format": "huauv-dsac"}))
    with pytest.raises(huauv.Error):
        huauv.policy(f"dsac:{run}")


def test_unknown_policy_names_list_the_choices():
    with pytest.raises(errors.UnknownNameError, match="bug2"):
        huauv.policy("bugg2")


def test_policy_checks_the_observation_length():
    p = huauv.policy("bug2")
    with pytest.raises(ValueError, match="expected \\(n, 51\\)"):
        p(np.zeros((2, 50), np.float32))


def test_a_rust_panic_becomes_an_exception_not_an_abort():
    from huauv import _huauv

    with pytest.raises(errors.InternalError, match="on purpose") as e:
        _huauv._panic_for_tests()
    assert isinstance(e.value, Exception)
