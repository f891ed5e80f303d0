"""A model remembers the env kwargs it was trained with, and is refused (both values named)
under a kwarg that changes what its observations mean: ``evaluate``, ``enjoy``, ``train -i``,
``MADDPG.load`` / ``set_env`` and the safe loader; ``--allow-env-mismatch`` lets it through."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from fugitive_escape.config import FugitiveConfig
from sb3_pmc import enjoy as enjoy_command
from sb3_pmc import evaluate as evaluate_command
from sb3_pmc.common.env_match import LAYOUT_KWARGS, EnvMismatchError, plain_env_kwargs, trained_env_kwargs
from sb3_pmc.common.evaluation import resolve_team
from sb3_pmc.common.extractors import FilterFeaturesExtractor, observation_variant_kwargs
from sb3_pmc.common.safe_load import load_maddpg, read_data
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.train import cli as train_cli
from sb3_pmc.train import main as train_main

#: a shipped zip saved before models recorded their env kwargs (the paper-faithful team's)
SHIPPED = Path(__file__).resolve().parent.parent / "pretrained" / "paper" / "FugitiveEscape-v0.zip"
SMALL = {"max_timesteps": 40}
#: a value of each layout kwarg other than SMALL's (valid with the other defaults)
OTHER = {
    "map_size": 2500,
    "max_timesteps": 41,
    "evader_max_speed": 20.0,
    "n_search_parties": 4,
    "n_helicopters": 2,
    "n_known_hideouts": 2,
    "n_evaders": 2,
}
BLOCK = "FugitiveEscape-v0-BaseObs"
TINY = {
    "n_timesteps": 64,
    "n_envs": 1,
    "env_kwargs": SMALL,
    "buffer_size": 1000,
    "learning_starts": 30,
    "batch_size": 16,
    "train_freq": 8,
    "noise_type": "normal",
    "noise_std": 0.3,
    "policy_kwargs": {"net_arch": [8], "features_extractor": {"variant": "base"}},
}


def _model(env_kwargs=None) -> MADDPG:
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=env_kwargs or SMALL, seed=0)
    return MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=10, buffer_size=600,
        policy_kwargs={"net_arch": [8], "features_extractor_class": FilterFeaturesExtractor,
                       "features_extractor_kwargs": observation_variant_kwargs("base", venv.layout)},
    )  # fmt: skip


@pytest.fixture(scope="module")
def small_zip(tmp_path_factory) -> Path:
    """A small untrained BaseObs MADDPG built on ``SMALL``, saved."""
    path = tmp_path_factory.mktemp("env_kwargs") / "small.zip"
    model = _model()
    model.save(path)
    model.env.close()
    return path


def test_a_model_built_through_the_api_records_every_env_kwarg_as_plain_json(small_zip):
    want = plain_env_kwargs(FugitiveConfig(**SMALL))
    assert want["max_timesteps"] == 40 and want["mountain_centers"] == [[1600, 1800]]
    model = _model()
    assert model.env_kwargs == want
    model.env.close()
    data = read_data(small_zip)
    assert data["env_kwargs"] == want  # JSON in the zip's data, not a pickle
    assert MADDPG.load(small_zip).env_kwargs == want
    assert load_maddpg(small_zip).env_kwargs == want
    # and a second save keeps it (round trip)
    again = small_zip.with_name("again.zip")
    load_maddpg(small_zip).save(again)
    assert read_data(again)["env_kwargs"] == want


@pytest.mark.parametrize("kwarg", LAYOUT_KWARGS)
def test_evaluating_under_another_layout_kwarg_is_refused_naming_both_values(small_zip, kwarg):
    config = FugitiveConfig.from_kwargs(**{**SMALL, kwarg: OTHER[kwarg]})
    was = SMALL.get(kwarg, getattr(FugitiveConfig(), kwarg))
    with pytest.raises(EnvMismatchError) as err:
        resolve_team(str(small_zip), config, 0)
    message = str(err.value)
    assert (
        f"{small_zip} was trained with {kwarg}={was!r}, but the env has {kwarg}={OTHER[kwarg]!r}" in message
    )
    assert "--allow-env-mismatch" in message and "\n" not in message


def test_other_env_kwargs_run_and_the_override_lets_a_mismatch_through(small_zip):
    # the detection factor, the map seed...: other episodes, the same observation meaning
    label, _ = resolve_team(str(small_zip), FugitiveConfig(**SMALL, detection_factor=7.0, map_seed=3), 0)
    assert label == "BaseObs+MADDPG"
    with pytest.warns(UserWarning, match="max_timesteps=40, the env has max_timesteps=41"):
        _, model = resolve_team(str(small_zip), FugitiveConfig(max_timesteps=41), 0, allow_env_mismatch=True)
    assert model.env_kwargs["max_timesteps"] == 40  # the record is the training env's


def test_the_shipped_zip_without_a_record_is_judged_by_its_layout_and_refused_by_evaluate(capsys):
    assert "env_kwargs" not in read_data(SHIPPED)
    assert trained_env_kwargs(read_data(SHIPPED)) == {
        "map_size": 2428, "max_timesteps": 4320, "evader_max_speed": 15.0,
        "n_known_hideouts": 1, "n_searchers": 6, "n_evaders": 1,
    }  # fmt: skip
    with pytest.raises(SystemExit) as exit_:
        evaluate_command.main(["--teams", str(SHIPPED), "-n", "1", "--env-kwargs", "max_timesteps:20"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{SHIPPED} was trained with max_timesteps=4320, but the env has max_timesteps=20" in err
    with pytest.raises(EnvMismatchError, match=r"n_search_parties \+ n_helicopters=6, but the env has "
                       r"n_search_parties \+ n_helicopters=5"):  # fmt: skip
        resolve_team(str(SHIPPED), FugitiveConfig(n_search_parties=4), 0)
    # the override: it runs (20 steps), with a warning
    with pytest.warns(UserWarning, match="max_timesteps=4320"):
        evaluate_command.main(
            ["--teams", str(SHIPPED), "-n", "1", "--env-kwargs", "max_timesteps:20", "--allow-env-mismatch"]
        )
    assert "      20 ±0" in capsys.readouterr().out  # the episode's length


def test_enjoy_refuses_another_layout_and_plays_with_the_override(small_zip, tmp_path, capsys):
    folder = tmp_path / "shipped"
    folder.mkdir()
    (folder / "FugitiveEscape-v0.zip").write_bytes(small_zip.read_bytes())
    args = ["-f", str(folder), "--no-render", "--env-kwargs", "max_timesteps:41"]
    with pytest.raises(EnvMismatchError, match="max_timesteps=40, but the env has max_timesteps=41"):
        enjoy_command.main(args)
    with pytest.raises(SystemExit):
        enjoy_command.cli(args)
    assert capsys.readouterr().err.count("\n") == 1
    with pytest.warns(UserWarning, match="max_timesteps=40"):
        (metrics,) = enjoy_command.main([*args, "--allow-env-mismatch"])
    assert metrics["length"] <= 41


def test_maddpg_load_and_set_env_refuse_another_layout_and_keep_the_record(small_zip):
    other = make_parallel_vec_env(n_copies=1, env_kwargs={"max_timesteps": 41}, seed=0)
    try:
        with pytest.raises(EnvMismatchError, match="max_timesteps=40, but the env has max_timesteps=41"):
            MADDPG.load(small_zip, env=other)
        with pytest.raises(EnvMismatchError, match=f"{small_zip} was trained with max_timesteps=40"):
            load_maddpg(small_zip, env=other)
        model = load_maddpg(small_zip)
        with pytest.raises(EnvMismatchError, match="max_timesteps=40"):
            model.set_env(other)
        with pytest.warns(UserWarning, match="max_timesteps=41"):
            model = load_maddpg(small_zip, env=other, allow_env_mismatch=True)
        assert model.env is not None and model.env_kwargs["max_timesteps"] == 40
        with pytest.warns(UserWarning):
            model.set_env(other, allow_env_mismatch=True)
    finally:
        other.close()
    same = make_parallel_vec_env(n_copies=1, env_kwargs=SMALL, seed=0)
    try:
        assert MADDPG.load(small_zip, env=same).env_kwargs["max_timesteps"] == 40
    finally:
        same.close()


@pytest.fixture
def conf(tmp_path) -> Path:
    path = tmp_path / "tiny.yml"
    path.write_text(yaml.safe_dump({BLOCK: TINY}))
    return path


def _train_args(tmp_path, conf, model, *extra) -> list[str]:
    return [
        "--env", BLOCK, "-conf", str(conf), "-f", str(tmp_path / "logs"), "--seed", "0", "-i", str(model),
        "--eval-freq", "-1", "--save-freq", "-1", "--verbose", "0", "--no-progress", *extra,
    ]  # fmt: skip


def test_train_i_of_another_layout_is_one_line_and_the_override_trains(small_zip, tmp_path, conf, capsys):
    args = _train_args(tmp_path, conf, small_zip, "--env-kwargs", "max_timesteps:41")
    with pytest.raises(SystemExit) as exit_:
        train_cli(args)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert (
        f"--trained-agent {small_zip} was trained with max_timesteps=40, but the env has max_timesteps=41"
        in err
    )
    # another team size: one line too (today SB3's "Observation spaces do not match" traceback)
    with pytest.raises(SystemExit):
        train_cli(_train_args(tmp_path, conf, SHIPPED, "--env-kwargs", "n_search_parties:4"))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "n_search_parties + n_helicopters=6, but the env has" in err
    # ... and no override makes observations of another size fit
    with pytest.raises(SystemExit), pytest.warns(UserWarning):
        train_cli(
            _train_args(
                tmp_path, conf, small_zip, "--env-kwargs", "n_search_parties:4", "--allow-env-mismatch"
            )
        )
    assert "observes 35 numbers per searcher, this run's env 32" in capsys.readouterr().err
    # the override: it trains from the model
    with pytest.warns(UserWarning, match="max_timesteps=41"):
        run = train_main([*args, "--allow-env-mismatch"])
    model = load_maddpg(run / f"{BLOCK}.zip")
    assert model.env_steps == 64 and model.env_kwargs["max_timesteps"] == 40
    # ... and --resume of that run goes on (its models record the -i model's env)
    resume = ["--env", BLOCK, "-conf", str(conf), "-f", str(tmp_path / "logs"), "--resume", "-n", "96"]
    with pytest.warns(UserWarning, match="max_timesteps=41"):
        assert train_main(resume) == run
    assert load_maddpg(run / f"{BLOCK}.zip").env_steps == 96
    # the same layout needs no flag
    run = train_main(_train_args(tmp_path, conf, small_zip))
    assert load_maddpg(run / f"{BLOCK}.zip").env_kwargs == plain_env_kwargs(FugitiveConfig(**SMALL))
