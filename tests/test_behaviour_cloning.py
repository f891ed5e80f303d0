"""``bc_steps`` and ``bc_alpha``: plain actors cloned from a scripted warm-up's actions when
updates start, and kept near the buffer's actions by TD3+BC's anchor afterwards."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from meet_env import MeetEnv

from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.zoo.config import resolve, validate_hyperparams

WARM = 150  # VecEnv steps of the warm-up team before updates start
SMALL = {"buffer_size": 5_000, "batch_size": 128, "policy_kwargs": {"net_arch": [32, 32]}, "seed": 0}


class MeetTeam:
    """Each walker toward the other at twice their offset (clipped): a rule of the observation."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.clip(2.0 * observation[:, 4:6], -1.0, 1.0), state


def _venv():
    return make_parallel_vec_env(n_copies=4, seed=0, env_id=MeetEnv)


def _model(venv, **kwargs) -> MADDPG:
    return MADDPG(
        "MlpPolicy",
        venv,
        learning_starts=WARM * venv.num_envs,
        warmup="meet",
        warmup_team=MeetTeam(),
        **{**SMALL, **kwargs},
    )


def _gap(model: MADDPG, obs: np.ndarray) -> float:
    """The mean absolute difference between the model's and the team's actions on ``obs`` rows."""
    return float(np.abs(model.predict(obs, deterministic=True)[0] - MeetTeam().predict(obs)[0]).mean())


def test_bc_steps_copy_the_warmup_team_into_the_actors_and_their_targets():
    venv = _venv()
    cloned = _model(venv, bc_steps=600, actor_learning_starts=10**9)
    cloned.learn((WARM + 1) * venv.num_envs)
    plain = _model(venv, actor_learning_starts=10**9)
    plain.learn((WARM + 1) * venv.num_envs)
    obs = cloned.replay_buffer.observations[:WARM].reshape(-1, venv.observation_space.shape[0])
    assert cloned.bc_updates == 600 and plain.bc_updates == 0
    assert _gap(cloned, obs) < 0.05 < 0.15 < _gap(plain, obs)
    # synced (then Polyak-averaged with themselves by the TD update: rounding only)
    for got, want in zip(
        cloned.actor_target.state_dict().values(), cloned.actor.state_dict().values(), strict=True
    ):
        th.testing.assert_close(got, want, rtol=0, atol=1e-6)
    venv.close()


def test_a_resumed_model_does_not_clone_again(tmp_path):
    venv = _venv()
    model = _model(venv, bc_steps=50, actor_learning_starts=10**9)
    model.learn((WARM + 1) * venv.num_envs)
    model.save(tmp_path / "m.zip")
    loaded = MADDPG.load(tmp_path / "m.zip", env=venv)
    assert loaded.bc_updates == 50
    before = {k: v.clone() for k, v in loaded.actor.state_dict().items()}
    loaded.warmup_team = MeetTeam()
    loaded.learn(20 * venv.num_envs, reset_num_timesteps=False)
    assert loaded.bc_updates == 50
    for key, value in loaded.actor.state_dict().items():  # no actor step of any kind
        assert th.equal(value, before[key]), key
    venv.close()


def test_bc_alpha_keeps_the_cloned_actors_near_the_buffers_actions():
    """After cloning, 300 actor updates on a fresh critic: the anchored actors stay closer to the
    team than the plain MADDPG loss leaves them."""
    venv = _venv()
    gaps = {}
    for alpha in (None, 0.05):
        model = _model(venv, bc_steps=600, bc_alpha=alpha, train_freq=1, gradient_steps=1)
        model.learn((WARM + 300) * venv.num_envs)
        obs = model.replay_buffer.observations[:WARM].reshape(-1, venv.observation_space.shape[0])
        gaps[alpha] = _gap(model, obs)
    assert gaps[0.05] < 0.3 < gaps[None]
    venv.close()


def test_bc_options_refuse_bad_values_and_residual_actors():
    venv = make_parallel_vec_env(1, seed=0)  # the shipped filter's env
    for bad in (0.0, -1, True, "2.5"):
        with pytest.raises(ValueError, match=r"bc_alpha must be a number > 0 or None, got"):
            MADDPG("MlpPolicy", venv, bc_alpha=bad)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match=r"bc_steps must be an int >= 0, got"):
            MADDPG("MlpPolicy", venv, bc_steps=bad)
    from sb3_pmc.common.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.zoo.experiment import agent_max_speeds

    speeds = agent_max_speeds({}, venv.possible_agents)
    fx_kwargs = observation_variant_kwargs(
        "filter", venv.layout, "pretrained/pmc_heuristic.pt", prior_action="top_gaussian", agent_speeds=speeds
    )
    residual = {"features_extractor_class": FilterFeaturesExtractor, "features_extractor_kwargs": fx_kwargs}
    for kwargs in ({"bc_alpha": 2.5}, {"bc_steps": 10}):
        with pytest.raises(ValueError, match=r"these actors are residual .*: use residual_alpha"):
            MADDPG("MlpPolicy", venv, policy_kwargs=residual, **kwargs)
    venv.close()


def test_bc_keys_are_yaml_keys_passed_to_the_model():
    venv = make_parallel_vec_env(1, {"max_timesteps": 30}, seed=0)
    hp = validate_hyperparams({"n_timesteps": 10, "bc_steps": 3000, "bc_alpha": 2.5})
    resolved = resolve(hp, 6, venv.layout, 2)
    assert (resolved.model_kwargs["bc_steps"], resolved.model_kwargs["bc_alpha"]) == (3000, 2.5)
    assert (
        "bc_steps" not in resolve(validate_hyperparams({"n_timesteps": 10}), 6, venv.layout, 2).model_kwargs
    )
    with pytest.raises(ValueError, match=r"^config: 'bc_steps'"):
        validate_hyperparams({"n_timesteps": 10, "bc_steps": -1})
    with pytest.raises(ValueError, match=r"^config: 'bc_alpha'"):
        validate_hyperparams({"n_timesteps": 10, "bc_alpha": 0})
    venv.close()
