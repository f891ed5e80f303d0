"""Bounded residual actors (``policy_kwargs.residual_scale`` / ``residual_squash``): the
residual stays within beta of the prior action, the action is one the env executes as it
is, the straight-through variant passes the critic's whole gradient, and the defaults build
and save exactly the old actors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_pmc.common.actions import executed_actions_torch
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.maddpg.policies import RESIDUAL_SQUASHES

TINY = {"max_timesteps": 30}


def _residual_model(tmp_path, **policy_options) -> tuple[object, MADDPG]:
    from sb3_pmc.features.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.filters import PMCFilter
    from sb3_pmc.zoo.experiment import agent_max_speeds

    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    ckpt = tmp_path / "pmc.pt"
    th.manual_seed(0)
    PMCFilter(venv.layout, hidden=8).save(ckpt)
    fx_kwargs = observation_variant_kwargs(
        "filter",
        venv.layout,
        str(ckpt),
        offset_unit=50.0,
        prior_action="top_gaussian",
        agent_speeds=agent_max_speeds(TINY, venv.possible_agents),
    )
    policy_kwargs = {
        "net_arch": [16, 16],
        "features_extractor_class": FilterFeaturesExtractor,
        "features_extractor_kwargs": fx_kwargs,
        **policy_options,
    }
    model = MADDPG(
        "MlpPolicy",
        venv,
        seed=0,
        learning_starts=20,
        batch_size=16,
        buffer_size=6_000,
        policy_kwargs=policy_kwargs,
    )
    return venv, model


def _features_and_prior(model: MADDPG, venv) -> tuple[th.Tensor, th.Tensor]:
    fx = model.actor.features_extractor
    obs = th.as_tensor(venv.reset()).float()
    with th.no_grad():
        features = fx(obs)
    return features, fx.prior_actions(features)


@pytest.mark.parametrize("squash", ["disc", "disc_st"])
def test_a_bounded_residual_stays_within_beta_of_the_prior_on_the_unit_disc(tmp_path, squash):
    venv, model = _residual_model(tmp_path, residual_scale=0.2, residual_squash=squash)
    features, prior = _features_and_prior(model, venv)
    # the network's extreme outputs: every corner of [-1, 1]^2, for every row
    for corner in ([1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [1.0, 0.0]):
        outputs = th.tensor(corner).expand_as(prior)
        actions = model.actor.with_prior(outputs, features)
        norms = th.linalg.vector_norm(actions, dim=-1)
        assert float(norms.max()) <= 1.0 + 1e-6
        # the disc is convex and holds the prior: scaling into it moves no action further away
        assert float(th.linalg.vector_norm(actions - prior, dim=-1).max()) <= 0.2 * np.sqrt(2) + 1e-6
        th.testing.assert_close(actions, executed_actions_torch(prior + 0.2 * outputs, "unit_disc"))
    venv.close()


def test_the_default_residual_is_the_old_clip_of_prior_plus_output(tmp_path):
    venv, model = _residual_model(tmp_path)
    features, prior = _features_and_prior(model, venv)
    outputs = th.linspace(-1, 1, prior.numel()).view_as(prior)
    th.testing.assert_close(model.actor.with_prior(outputs, features), (prior + outputs).clamp(-1, 1))
    assert (model.actor.residual_scale, model.actor.residual_squash) == (1.0, "clip")
    from sb3_pmc.evaluation.evaluation import model_label

    assert model_label(model).endswith("+Residual(Highest-Prob)+MADDPG")
    saved = model.policy._get_constructor_parameters()
    assert "residual_scale" not in saved and "residual_squash" not in saved  # old zips' contents
    venv.close()


def test_straight_through_passes_the_radial_gradient_that_the_disc_cuts(tmp_path):
    venv, model_disc = _residual_model(tmp_path, residual_scale=0.2, residual_squash="disc")
    _, model_st = _residual_model(tmp_path, residual_scale=0.2, residual_squash="disc_st")
    features, prior = _features_and_prior(model_disc, venv)
    outside = prior / th.linalg.vector_norm(prior, dim=-1, keepdim=True).clamp(min=1e-6)
    grads = {}
    for name, model in (("disc", model_disc), ("disc_st", model_st)):
        # a residual along the prior's direction: prior + residual lies outside the disc
        outputs = outside.clone().requires_grad_(True)
        actions = model.actor.with_prior(outputs, features)
        # a critic that wants every action shorter: d(-|a|^2)/da points inward
        (-(actions**2).sum()).backward()
        grads[name] = outputs.grad
    radial_disc = (grads["disc"] * outside).sum(-1)
    radial_st = (grads["disc_st"] * outside).sum(-1)
    assert float(radial_disc.abs().max()) < 1e-5  # the disc's trap: no gradient along the radius
    assert float(radial_st.max()) < -0.1  # straight through: shorten, scaled by beta
    # straight through is the identity gradient times beta: d(-|a|^2)/d(out) = -2 a beta
    on_disc = executed_actions_torch(prior + 0.2 * outside, "unit_disc")
    th.testing.assert_close(grads["disc_st"], -2 * 0.2 * on_disc)
    venv.close()


def test_a_bounded_residual_saves_loads_and_acts_the_same_with_both_loaders(tmp_path):
    from sb3_pmc.evaluation.evaluation import model_label
    from sb3_pmc.maddpg.safe_load import load_maddpg

    venv, model = _residual_model(
        tmp_path, residual_scale=0.3, residual_squash="disc_st", residual_per_agent="speed"
    )
    model.learn(12 * 30)
    model.save(tmp_path / "bounded.zip")
    obs = venv.reset()
    for loaded in (
        MADDPG.load(tmp_path / "bounded.zip", device="cpu"),
        load_maddpg(tmp_path / "bounded.zip"),
    ):
        assert (loaded.actor.residual_scale, loaded.actor.residual_squash) == (0.3, "disc_st")
        assert loaded.actor.residual_per_agent == "speed"
        assert model_label(loaded).endswith("+BoundedResidual(Highest-Prob)+MADDPG")
        th.testing.assert_close(loaded.actor._agent_residual, model.actor._agent_residual)
        np.testing.assert_array_equal(
            loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
        )
    venv.close()


def test_bad_residual_settings_are_refused_naming_the_argument(tmp_path):
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    small = {"net_arch": [8]}
    with pytest.raises(ValueError, match=r"residual_scale must be a number in \(0, 2\], got 0"):
        _residual_model(tmp_path, residual_scale=0)
    with pytest.raises(ValueError, match="residual_squash must be one of clip, disc, disc_st, got 'tanh'"):
        _residual_model(tmp_path, residual_squash="tanh")
    with pytest.raises(ValueError, match="these actors have no prior action"):
        MADDPG("MlpPolicy", venv, buffer_size=600, policy_kwargs={**small, "residual_scale": 0.2})
    venv.close()


def test_the_yaml_takes_the_residual_keys_and_names_a_bad_one():
    from sb3_pmc.zoo.config import POLICY_KWARGS, validate_hyperparams

    block = {"n_timesteps": 10}
    assert validate_hyperparams({**block, "policy_kwargs": {"residual_scale": "0.2"}})["policy_kwargs"] == {
        "residual_scale": 0.2
    }
    for squash in RESIDUAL_SQUASHES:  # the YAML offers exactly the actor's choices
        assert POLICY_KWARGS["residual_squash"](squash, "k") == squash
    with pytest.raises(ValueError, match=r"policy_kwargs\.residual_scale"):
        validate_hyperparams({**block, "policy_kwargs": {"residual_scale": 3}})
    with pytest.raises(ValueError, match=r"policy_kwargs\.residual_squash"):
        validate_hyperparams({**block, "policy_kwargs": {"residual_squash": "box"}})


def test_a_speed_scaled_residual_bounds_every_agent_by_the_same_cells_per_step(tmp_path):
    from sb3_pmc.zoo.experiment import agent_max_speeds

    venv, model = _residual_model(
        tmp_path, residual_scale=0.2, residual_squash="disc_st", residual_per_agent="speed"
    )
    speeds = np.array(agent_max_speeds(TINY, venv.possible_agents))
    actor = model.actor
    np.testing.assert_allclose(actor._agent_residual.numpy(), speeds.min() / speeds, rtol=1e-6)
    obs = th.as_tensor(venv.reset()).float()  # 2 copies x 6 agents, rows in agent order
    features = actor.features_extractor(obs)
    ids = actor.agent_ids(obs)
    outputs = th.ones(len(obs), 2) / np.sqrt(2)  # a unit residual direction for every row
    rows = actor.with_prior(outputs, features, ids) - actor.features_extractor.prior_actions(features)
    joint = actor.with_prior(outputs.view(2, 6, 2), features.view(2, 6, -1)).reshape(-1, 2)
    th.testing.assert_close(joint, rows + actor.features_extractor.prior_actions(features))  # one rule
    # inside the disc the residual is exactly beta x min_speed / speed_i in action units:
    # 0.2 x 20 = 4 cells a step for every agent, the helicopter included
    inside = th.linalg.vector_norm(rows + actor.features_extractor.prior_actions(features), dim=1) < 1 - 1e-6
    cells = th.linalg.vector_norm(rows, dim=1).numpy() * speeds[ids.numpy()]
    np.testing.assert_allclose(cells[inside.numpy()], 0.2 * speeds.min(), rtol=1e-5)
    assert inside.any()
    venv.close()


def test_a_speed_scaled_residual_needs_residual_actors():
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    with pytest.raises(ValueError, match="residual_per_agent='speed' needs residual actors"):
        MADDPG(
            "MlpPolicy", venv, buffer_size=600, policy_kwargs={"net_arch": [8], "residual_per_agent": "speed"}
        )
    with pytest.raises(ValueError, match="residual_per_agent must be one of equal, speed, got 'cells'"):
        MADDPG(
            "MlpPolicy", venv, buffer_size=600, policy_kwargs={"net_arch": [8], "residual_per_agent": "cells"}
        )
    venv.close()
