"""Bad input gets a clear error naming what was wrong, and corrupts nothing."""

from __future__ import annotations

import numpy as np
import pytest

import fugitive_escape
from fugitive_escape.env import EpisodeOverError


def snapshot(env):
    w = env.world
    return (w.t, w.positions.copy(), w.evader.position.copy(), w.rng.bit_generator.state)


@pytest.fixture
def started():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    return env


def ok_actions(env):
    return {a: np.zeros(2) for a in env.agents}


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.array([np.nan, 0.0]), "NaN or inf"),
        (np.array([0.0, np.inf]), "NaN or inf"),
        (np.zeros(3), r"shape \(2,\)"),
        (np.zeros((1, 2)), r"shape \(2,\)"),
        ("left", "not numeric"),
        (np.array(["0.5", "1"]), "not numeric"),
        (np.array([1 + 1j, 0.0]), "complex"),  # numpy would only warn and drop 1j
        (np.array([1 + 0j, 0.0]), "complex"),  # refused by its type, not by its value
        (np.array([1j, 0.0], dtype=object), "not a real number"),
    ],
)
def test_bad_action_raises_naming_the_agent_and_changes_nothing(started, value, message):
    before = snapshot(started)
    actions = ok_actions(started)
    actions["party_3"] = value
    with pytest.raises(ValueError, match=f"party_3.*{message}|{message}.*party_3|'party_3'"):
        started.step(actions)
    after = snapshot(started)
    assert before[0] == after[0]
    np.testing.assert_array_equal(before[1], after[1])
    np.testing.assert_array_equal(before[2], after[2])
    assert before[3] == after[3]


def test_unknown_agent_raises(started):
    actions = ok_actions(started)
    actions["submarine_0"] = np.zeros(2)
    with pytest.raises(ValueError, match="unknown agent 'submarine_0'"):
        started.step(actions)


def test_missing_action_raises(started):
    actions = ok_actions(started)
    del actions["helicopter_0"]
    with pytest.raises(ValueError, match="no action for agent 'helicopter_0'"):
        started.step(actions)


def test_real_actions_of_any_numeric_kind_are_accepted(started):
    actions = {a: [0.5, -0.5] for a in started.agents}  # plain lists
    actions["party_0"] = np.array([1, 0], dtype=np.int8)
    actions["party_1"] = np.array([True, False])
    actions["party_2"] = np.array([0.5, 0.25], dtype=object)
    started.step(actions)
    assert started.world.t == 1


@pytest.mark.parametrize("actions", [{}, {"party_0": np.zeros(2)}], ids=["empty", "some"])
def test_step_after_episode_end_names_the_problem(actions):
    env = fugitive_escape.parallel_env(max_timesteps=1)
    env.reset(seed=0)
    env.step(ok_actions(env))
    assert env.agents == []
    message = r"step\(\) called after the episode is over .*; call reset\(\)"
    with pytest.raises(EpisodeOverError, match=message) as err:
        env.step(actions)  # {} used to fail deep in numpy: "operands could not be broadcast"
    assert isinstance(err.value, RuntimeError) and isinstance(err.value, ValueError)
    env.reset(seed=1)
    env.step(ok_actions(env))  # usable again after reset()


def test_aec_step_after_episode_end_warns_as_pettingzoo_does():
    # PettingZoo's AEC convention (OrderEnforcingWrapper): warn and ignore, no exception
    from pettingzoo.utils.env_logger import EnvLogger

    env = fugitive_escape.env(max_timesteps=1)
    env.reset(seed=0)
    for _agent in env.agent_iter():
        _, _, terminated, truncated, _ = env.last()
        env.step(None if terminated or truncated else np.zeros(2))
    EnvLogger.flush()
    env.step(np.zeros(2))
    assert any("step() called after all agents" in str(m) for m in EnvLogger.mqueue)
    EnvLogger.flush()


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        fugitive_escape.parallel_env().step({})


def test_out_of_range_actions_are_clipped_not_rejected(started):
    actions = ok_actions(started)
    actions["party_0"] = np.array([-7.0, 0.0])
    x0 = started.world.positions[0, 0]
    started.step(actions)
    assert started.world.positions[0, 0] == max(x0 - 20.0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"detection_factor": -1.0}, "detection_factor"),
        ({"detection_factor": float("nan")}, "detection_factor"),
        ({"n_search_parties": 2.5}, "n_search_parties"),
        ({"max_timesteps": 0}, "max_timesteps"),
        ({"n_unknown_hideouts": 11}, "n_unknown_hideouts"),
        ({"mountain_centers": ((5000, 10),)}, "mountain_centers"),
        ({"camera_at_evader_start": 1}, "camera_at_evader_start"),
        ({"terrain_low": 0.9, "terrain_high": 0.5}, "terrain_low"),
        ({"detection_factr": 4.0}, "detection_factr"),
        ({"n_search_parties": 0, "n_helicopters": 0}, "n_search_parties"),
        ({"map_seed": -1}, "map_seed"),  # numpy's "expected non-negative integer" named nothing
        ({"map_seed": 1.5}, "map_seed"),
    ],
)
def test_invalid_arguments_fail_at_construction_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        fugitive_escape.parallel_env(**kwargs)


def test_invalid_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        fugitive_escape.parallel_env(render_mode="ansi")  # "human" is offered (a window)


# -- configs: the training and the filter-fitting YAML follow one schema (sb3_pmc.zoo.schema) --
def _training_value(tmp_path, key: str, text: str):
    """``key: <text>`` through a maddpg.yml block, as ``python -m sb3_pmc.train`` reads it."""
    from sb3_pmc.zoo.config import load_config_file, select_block, validate_hyperparams

    path = tmp_path / "maddpg.yml"
    path.write_text(f"X:\n  n_timesteps: 100\n  {key}: {text}\n")
    return validate_hyperparams(select_block(load_config_file(path), "X", path), f"{path} [X]")[key]


def _filter_value(tmp_path, key: str, text: str):
    """``key: <text>`` through a filters.yml block, as ``python -m sb3_pmc.fit_filter`` reads it."""
    from sb3_pmc.filters.fit import load_filter_config

    path = tmp_path / "filters.yml"
    path.write_text(f"pmc:\n  {key}: {text}\n")
    return load_filter_config(path, "pmc")[key]


def _problem(err: pytest.ExceptionInfo, key: str) -> str:
    """What the message says after the key it names (the message must name it)."""
    message = str(err.value)
    assert f"'{key}': " in message, message
    return message.split(f"'{key}': ", 1)[1]


# the training key and the filter key with the same rule: a number >= 0; an integer >= 1
REAL_KEYS = ("target_policy_noise", "lr")
INT_KEYS = ("batch_size", "batch_size")


@pytest.mark.parametrize(
    "text",
    [
        "fast",
        ".nan",
        ".inf",
        "'nan'",
        "'inf'",
        "'1e-3x'",
        "' 1e-3'",
        "'1_0e-3'",
        "'0x10'",
        "true",
        "null",
        "[0.001]",
        "{a: 1}",
        "-1e-3",
    ],
)
def test_a_bad_number_is_refused_by_both_configs_with_the_same_message(tmp_path, text):
    train_key, filter_key = REAL_KEYS
    with pytest.raises(ValueError) as train_err:
        _training_value(tmp_path, train_key, text)
    with pytest.raises(ValueError) as filter_err:
        _filter_value(tmp_path, filter_key, text)
    assert str(tmp_path) in str(train_err.value) and str(tmp_path) in str(filter_err.value)
    assert _problem(train_err, train_key) == _problem(filter_err, filter_key)


@pytest.mark.parametrize("text", ["2.5", "'2.5'", "3e-1", "many", "true", "0", "-3", "[8]"])
def test_a_bad_integer_is_refused_by_both_configs_with_the_same_message(tmp_path, text):
    train_key, filter_key = INT_KEYS
    with pytest.raises(ValueError) as train_err:
        _training_value(tmp_path, train_key, text)
    with pytest.raises(ValueError) as filter_err:
        _filter_value(tmp_path, filter_key, text)
    assert _problem(train_err, train_key) == _problem(filter_err, filter_key)


@pytest.mark.parametrize(
    "text", ["1e-3", "1E-3", "+1e-3", ".1e-2", "1.0e-3", "0.001", "!!float 1e-3", "'1e-3'", '"1e-3"']
)
def test_a_good_number_is_taken_by_both_configs_as_the_same_float(tmp_path, text):
    train_key, filter_key = REAL_KEYS
    taken = _training_value(tmp_path, train_key, text), _filter_value(tmp_path, filter_key, text)
    assert taken == (0.001, 0.001) and all(type(v) is float for v in taken)


@pytest.mark.parametrize("text", ["300", "3e2", "'3e2'", "!!float 3e2", "300.0", "3.0e+2"])
def test_a_good_integer_is_taken_by_both_configs_as_the_same_int(tmp_path, text):
    train_key, filter_key = INT_KEYS
    taken = _training_value(tmp_path, train_key, text), _filter_value(tmp_path, filter_key, text)
    assert taken == (300, 300) and all(type(v) is int for v in taken)


def test_command_line_overrides_follow_the_same_rule():
    # `-params target_policy_noise:1e-3` and `--params lr:1e-3` arrive as the string "1e-3"
    from sb3_pmc.common.cli import parse_kwargs
    from sb3_pmc.filters.fit import load_filter_config
    from sb3_pmc.zoo.config import default_config_path, validate_hyperparams

    overrides = parse_kwargs(["target_policy_noise:1e-3", "lr:1e-3", "batch_size:3e2"])
    assert overrides["lr"] == "1e-3"
    hp = validate_hyperparams(
        {"n_timesteps": 100, **{k: overrides[k] for k in ("target_policy_noise", "batch_size")}}
    )
    config = load_filter_config(
        default_config_path("filters"), "pmc", {k: overrides[k] for k in ("lr", "batch_size")}
    )
    assert (
        (hp["target_policy_noise"], hp["batch_size"]) == (config["lr"], config["batch_size"]) == (0.001, 300)
    )
    bad = parse_kwargs(["lr:1e-3x"])["lr"]
    with pytest.raises(ValueError, match=r"override 'lr' .*'lr': expected a number, got str '1e-3x'"):
        load_filter_config(default_config_path("filters"), "pmc", {"lr": bad})
    with pytest.raises(ValueError, match=r"'target_policy_noise': expected a number, got str '1e-3x'"):
        validate_hyperparams({"n_timesteps": 100, "target_policy_noise": bad})


def test_the_number_string_rule():
    from sb3_pmc.zoo.schema import number_from_string

    for text, value in [
        ("1e-3", 1e-3),
        ("-2.5E+4", -2.5e4),
        (".5", 0.5),
        ("3e5", 3e5),
        ("7", 7.0),
        ("1.", 1.0),
    ]:
        assert number_from_string(text) == value
    for text in [
        "nan",
        "inf",
        "-inf",
        "infinity",
        "1_000",
        "0x10",
        " 1",
        "1 ",
        "1e",
        "e3",
        "",
        "1e-3x",
        "1/2",
    ]:
        assert number_from_string(text) is None, text
