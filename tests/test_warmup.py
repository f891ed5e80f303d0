"""``warmup``: before ``learning_starts`` MADDPG acts with its policy or a scripted team (plus
the action noise), not SB3's uniform random actions; after it, as always."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from meet_env import MeetEnv
from stable_baselines3.common.noise import VectorizedActionNoise

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.common.safe_load import load_maddpg
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.teams import HeuristicTeam, make_team
from sb3_pmc.train import cli as train_cli
from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.config import make_filter_command, resolve, update_warnings, validate_hyperparams

TINY = {"max_timesteps": 30}
SMALL = {"buffer_size": 2_000, "policy_kwargs": {"net_arch": [8]}, "gradient_steps": 0}


class SeededNoise(VectorizedActionNoise):
    """One row of noise per VecEnv row from its own generator: replayable with the same seed."""

    def __init__(self, n_envs: int, seed: int, sigma: float = 0.3) -> None:  # no base noise
        self.n_envs, self.sigma, self.rng = n_envs, sigma, np.random.default_rng(seed)

    def __call__(self) -> np.ndarray:
        return self.rng.normal(0.0, self.sigma, (self.n_envs, 2))

    def reset(self, indices=None) -> None:
        pass


def _run(venv, steps: int, warm: int, **kwargs) -> tuple[MADDPG, np.ndarray, np.ndarray]:
    """``steps`` VecEnv steps, ``warm`` of them before learning_starts, no update (the policy
    stays as built); the model, the stored observations and actions."""
    model = MADDPG("MlpPolicy", venv, learning_starts=warm * venv.num_envs, seed=0, **SMALL, **kwargs)
    model.learn(steps * venv.num_envs)
    buf = model.replay_buffer
    return model, buf.observations[:steps].copy(), buf.actions[:steps].copy()


def test_policy_warmup_acts_with_the_policy_plus_the_noise():
    venv = make_parallel_vec_env(n_copies=3, seed=0, env_id=MeetEnv)
    model, obs, stored = _run(venv, 30, 20, warmup="policy", action_noise=SeededNoise(6, seed=1))
    noise = SeededNoise(6, seed=1)
    expected = np.stack([np.clip(model.predict(o, deterministic=True)[0] + noise(), -1, 1) for o in obs])
    np.testing.assert_allclose(stored, expected, rtol=0, atol=1e-6)  # before and after learning_starts
    # SB3's default: uniform random actions until then, the same rule after it
    plain, plain_obs, plain_stored = _run(venv, 30, 20, action_noise=SeededNoise(6, seed=1))
    noise = SeededNoise(6, seed=1)
    policy = np.stack([np.clip(plain.predict(o, deterministic=True)[0] + noise(), -1, 1) for o in plain_obs])
    assert not np.allclose(plain_stored[:20], policy[:20], atol=0.05)
    np.testing.assert_allclose(plain_stored[20:], policy[20:], rtol=0, atol=1e-6)
    venv.close()


def test_team_warmup_acts_as_the_team_then_the_policy():
    venv = make_parallel_vec_env(2, TINY, seed=0)
    config = FugitiveConfig.from_kwargs(**TINY)
    team = make_team("heuristic", config, seed=3)
    model, obs, stored = _run(
        venv, 20, 12, warmup="heuristic", warmup_team=team, action_noise=SeededNoise(12, seed=2)
    )
    replay, noise = make_team("heuristic", config, seed=3), SeededNoise(12, seed=2)
    acted = [
        replay.predict(o)[0] if k < 12 else model.predict(o, deterministic=True)[0] for k, o in enumerate(obs)
    ]
    np.testing.assert_allclose(
        stored, np.clip(np.stack(acted) + np.stack([noise() for _ in obs]), -1, 1), atol=1e-6
    )
    # the heuristic drives every search party at full speed from the start: not the policy
    policy = np.stack([model.predict(o, deterministic=True)[0] for o in obs[:12]])
    assert np.abs(np.stack(acted[:12]) - policy).max() > 0.5
    venv.close()


def test_a_team_warmup_needs_its_team_which_is_not_saved(tmp_path):
    venv = make_parallel_vec_env(1, TINY, seed=0)
    with pytest.raises(ValueError, match="warmup 'heuristic' names a team: pass it as warmup_team"):
        MADDPG("MlpPolicy", venv, warmup="heuristic")
    with pytest.raises(ValueError, match="warmup_team is given but warmup is 'policy'"):
        MADDPG("MlpPolicy", venv, warmup="policy", warmup_team=make_team("heuristic", TINY, seed=0))
    team = make_team("heuristic", TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, warmup="heuristic", warmup_team=team, learning_starts=60, **SMALL)
    model.learn(6)
    model.save(tmp_path / "m.zip")
    for loaded in (MADDPG.load(tmp_path / "m.zip", env=venv), load_maddpg(tmp_path / "m.zip", env=venv)):
        assert loaded.warmup == "heuristic" and loaded.warmup_team is None
        with pytest.raises(ValueError, match=r"set model\.warmup_team, or model\.warmup = None"):
            loaded.learn(6, reset_num_timesteps=False)
    loaded.warmup_team = team
    loaded.learn(6, reset_num_timesteps=False)
    venv.close()


def test_warmup_is_a_yaml_key_and_an_unknown_team_a_clear_error():
    with pytest.raises(ValueError, match=r"^config: 'warmup': unknown warm-up team 'heurstic' \(did you mean "
                       r"'heuristic'\?\); choose null, policy, random, heuristic, eed, highest-prob, "
                       r"filter-search, highest-prob:CHECKPOINT, filter-search:CHECKPOINT$"):  # fmt: skip
        validate_hyperparams({"n_timesteps": 10, "warmup": "heurstic"})
    for value in (None, "policy", "heuristic", "highest-prob:pretrained/pmc_heuristic.pt"):
        assert validate_hyperparams({"n_timesteps": 10, "warmup": value})["warmup"] == value
    with pytest.raises(ValueError, match=r"'warmup': unknown warm-up team 'highest-prob:model\.zip'"):
        validate_hyperparams({"n_timesteps": 10, "warmup": "highest-prob:model.zip"})
    venv = make_parallel_vec_env(1, TINY, seed=0)
    resolved = resolve(validate_hyperparams({"n_timesteps": 10, "warmup": "policy"}), 6, venv.layout, 2)
    assert resolved.model_kwargs["warmup"] == resolved.describe()["warmup"] == "policy"
    assert "warmup" not in resolve(validate_hyperparams({"n_timesteps": 10}), 6, venv.layout, 2).model_kwargs
    venv.close()
    from sb3_pmc.zoo.config import build_warmup_team  # new in this change

    assert build_warmup_team("policy", TINY, 0) is None
    assert isinstance(build_warmup_team("heuristic", TINY, 0), HeuristicTeam)
    with pytest.raises(ValueError, match=r"'warmup': .*no_such\.pt"):
        build_warmup_team("highest-prob:no_such.pt", TINY, 0)
    hp = validate_hyperparams({"n_timesteps": 24, "learning_starts": 30, "warmup": "heuristic"})
    assert "(it acts as the heuristic team until 30 env steps)" in update_warnings(hp)[0]


NAME = "FugitiveEscape-v0-Detections"
BLOCK = {"n_timesteps": 24, "n_envs": 2, "env_kwargs": TINY, "buffer_size": 1000, "learning_starts": 30,
         "batch_size": 16, "train_freq": 8, "noise_type": "normal", "noise_std": 0.3,
         "policy_kwargs": {"net_arch": [8], "features_extractor": {"variant": "detections"}}}  # fmt: skip


def _train(tmp_path: Path, warmup: str, cli: bool = False, **changes):
    conf = tmp_path / "tiny.yml"
    conf.write_text(yaml.safe_dump({NAME: {**BLOCK, "warmup": warmup, **changes}}))
    argv = ["--env", NAME, "-conf", str(conf), "-f", str(tmp_path / "logs"), "--seed", "0",
            "--eval-freq", "-1", "--verbose", "0", "--no-progress"]  # fmt: skip
    return train_cli(argv) if cli else train_main(argv)


def test_train_warms_up_with_the_team_the_yaml_names(tmp_path, monkeypatch):
    calls = []
    predict = HeuristicTeam.predict

    def counting(self, *args, **kwargs):
        calls.append(self)
        return predict(self, *args, **kwargs)

    monkeypatch.setattr(HeuristicTeam, "predict", counting)
    run_dir = _train(tmp_path, "heuristic")
    assert len(calls) == 12 and calls[0].seed == 0  # every VecEnv step of the run: 24 env steps / 2 copies
    assert MADDPG.load(run_dir / f"{NAME}.zip").warmup == "heuristic"


def test_train_refuses_a_missing_warmup_checkpoint_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _train(tmp_path, "highest-prob:no_such.pt", cli=True, n_timesteps=48)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err == (
        f"error: {tmp_path / 'tiny.yml'} [{NAME}]: 'warmup': no filter checkpoint at 'no_such.pt' (relative "
        f"paths are from {Path.cwd()}); make it with: {make_filter_command('no_such.pt')}\n"
    )
    assert not (tmp_path / "logs").exists()  # refused before any run folder or env


def test_resume_warms_up_again_with_the_team_it_rebuilds(tmp_path, monkeypatch):
    calls = []
    predict = HeuristicTeam.predict

    def counting(self, *args, **kwargs):
        calls.append(self)
        return predict(self, *args, **kwargs)

    monkeypatch.setattr(HeuristicTeam, "predict", counting)
    _train(tmp_path, "heuristic")  # 24 env steps, all before learning_starts 30
    calls.clear()
    # no replay buffer saved: the resumed run collects learning_starts env steps again, as the team
    with pytest.warns(UserWarning, match="it starts empty"):
        run_dir = train_main(["--resume", "-f", str(tmp_path / "logs"), "--env", NAME, "-n", "48"])
    assert len(calls) == 12 and calls[0].seed == 0
    assert MADDPG.load(run_dir / f"{NAME}.zip").env_steps == 48


def test_policy_warmup_of_residual_actors_acts_as_the_highest_prob_rule(tmp_path):
    import torch as th

    from sb3_pmc.common.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.filters import PMCFilter
    from sb3_pmc.zoo.experiment import agent_max_speeds

    venv = make_parallel_vec_env(2, TINY, seed=0)
    checkpoint = tmp_path / "pmc.pt"
    th.manual_seed(0)
    PMCFilter(venv.layout, hidden=8).save(checkpoint)
    fx_kwargs = observation_variant_kwargs("filter", venv.layout, str(checkpoint), offset_unit=50.0,
                                           prior_action="top_gaussian",
                                           agent_speeds=agent_max_speeds(TINY, venv.possible_agents))  # fmt: skip
    policy_kwargs = {"net_arch": [8], "features_extractor_class": FilterFeaturesExtractor,
                     "features_extractor_kwargs": fx_kwargs}  # fmt: skip
    for warmup, near in (("policy", True), (None, False)):
        model = MADDPG("MlpPolicy", venv, learning_starts=10_000, buffer_size=600, seed=0, warmup=warmup,
                       policy_kwargs=policy_kwargs)  # fmt: skip
        model.learn(15 * venv.num_envs)
        obs, stored = model.replay_buffer.observations[:15], model.replay_buffer.actions[:15]
        fx = model.actor.features_extractor
        with th.no_grad():
            prior = fx.prior_actions(fx(th.as_tensor(obs.reshape(-1, obs.shape[-1])))).numpy()
        gap = np.abs(stored.reshape(-1, 2) - prior).max()
        # the extractor's Highest-Prob rule plus an untrained residual, or uniform random
        assert (gap < 0.02) == near, (warmup, gap)
    venv.close()
