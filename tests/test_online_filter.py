"""``MADDPG(online_filter=...)``: the extractor's filter fitted during training on the replay
buffer's true evader positions. Its weights change, every extractor copy follows them, RL
gradients never reach it, the random start needs no data, and save / load round-trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
import yaml

import fugitive_escape
from sb3_pmc.common.extractors import FilterFeaturesExtractor, filter_features_kwargs
from sb3_pmc.common.safe_load import load_maddpg
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.filters import PMCFilter, load_filter
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.maddpg.buffers import JointReplayBuffer
from sb3_pmc.maddpg.online_filter import check_options, filter_extractors
from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.config import validate_hyperparams

ENV_KWARGS = {"max_timesteps": 30}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("online") / "pmc.pt"
    layout = fugitive_escape.make("FugitiveEscape-v0", **ENV_KWARGS).unwrapped.layout
    th.manual_seed(0)
    PMCFilter(layout, hidden=4).save(path)
    return path


def model_of(checkpoint, online: dict | None = {}, filter_init: str = "checkpoint", seed: int = 0) -> MADDPG:  # noqa: B006
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=ENV_KWARGS, seed=seed)
    fe = filter_features_kwargs(checkpoint, layout=venv.layout, filter_init=filter_init)
    return MADDPG(
        "MlpPolicy",
        venv,
        learning_starts=30,
        batch_size=16,
        buffer_size=2_000,
        train_freq=8,
        gradient_steps=1,
        online_filter=online,
        seed=seed,
        policy_kwargs={
            "net_arch": [8],
            "features_extractor_class": FilterFeaturesExtractor,
            "features_extractor_kwargs": fe,
        },
    )


def weights(module) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def filters_of(model: MADDPG) -> list[dict[str, np.ndarray]]:
    return [weights(e.filter) for e in filter_extractors(model.policy)]


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_the_filter_learns_and_every_copy_follows(checkpoint):
    model = model_of(checkpoint, {"learning_rate": 1e-2})
    start = weights(load_filter(checkpoint))
    extractors = filter_extractors(model.policy)
    # the actor's, the critic's and their targets' (one object where actor and critic share it)
    held = {id(e) for e in extractors}
    for net in (model.actor, model.actor_target, model.critic, model.critic_target):
        assert id(net.features_extractor) in held
    model.learn(6 * 200)
    after = filters_of(model)
    for other in after[1:]:
        assert_same(other, after[0])
    assert any(not np.array_equal(after[0][k], start[k]) for k in start)  # it learned
    # the fitted copy is the learner's, and no filter tensor is in the actor's or critic's optimiser
    assert_same(weights(model._filter_learner.model), after[0])
    rl_params = {
        id(p)
        for opt in (model.actor.optimizer, model.critic.optimizer)
        for g in opt.param_groups
        for p in g["params"]
    }
    assert not rl_params & {id(t) for e in extractors for t in e.filter.state_dict(keep_vars=True).values()}
    assert not any(p.requires_grad for e in extractors for p in e.filter.parameters())


def test_rl_gradients_never_reach_the_filter(checkpoint, monkeypatch):
    model = model_of(checkpoint)
    before = filters_of(model)
    # the learner's own step off: what is left is RL's updates, which must not move the filter
    monkeypatch.setattr(type(model._filter_learner), "step", lambda self, buffer: 0.0)
    model.learn(6 * 200)
    assert model._n_updates > 0
    for b, a in zip(before, filters_of(model), strict=True):
        assert_same(a, b)


def test_the_random_start_ignores_the_checkpoints_weights_and_is_one_filter(checkpoint):
    model = model_of(checkpoint, filter_init="random")
    copies = filters_of(model)
    for other in copies[1:]:
        assert_same(other, copies[0])  # the random weights of one copy, given to all
    from_file = weights(model_of(checkpoint, online=None).policy.actor.features_extractor.filter)
    assert any(not np.array_equal(copies[0][k], from_file[k]) for k in from_file)


def test_save_and_load_bring_the_fitted_filter_back(checkpoint, tmp_path):
    model = model_of(checkpoint, {"learning_rate": 1e-2})
    model.learn(6 * 120)
    fitted = filters_of(model)[0]
    model.save(tmp_path / "m.zip")
    obs = model.env.reset()
    want, _ = model.predict(obs, deterministic=True)
    for loaded in (MADDPG.load(tmp_path / "m.zip"), load_maddpg(tmp_path / "m.zip", verify=False)):
        assert loaded.online_filter == check_options({"learning_rate": 1e-2})
        for got in filters_of(loaded):
            assert_same(got, fitted)
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], want)
    # training it further starts the learner from the loaded weights
    again = MADDPG.load(
        tmp_path / "m.zip", env=make_parallel_vec_env(n_copies=2, env_kwargs=ENV_KWARGS, seed=1)
    )
    again.learn(6 * 60, reset_num_timesteps=False)
    assert again._filter_learner is not None and again.replay_buffer.evader_positions is not None


@pytest.fixture(scope="module")
def rehearsal_data(tmp_path_factory):
    """A filter dataset of two short heuristic episodes on the tests' env, and one of another layout."""
    from sb3_pmc.data.dataset import save_dataset
    from sb3_pmc.data.rollout import collect_episodes

    root = tmp_path_factory.mktemp("rehearsal")
    save_dataset(
        root / "same", collect_episodes("heuristic", [1, 2], ENV_KWARGS), ENV_KWARGS, "heuristic", [1, 2]
    )
    other = {"max_timesteps": 30, "n_search_parties": 4}
    save_dataset(root / "other", collect_episodes("heuristic", [1], other), other, "heuristic", [1])
    return root


def test_rehearsal_mixes_its_share_of_warm_start_rows_into_every_batch(checkpoint, rehearsal_data):
    from sb3_pmc.data.dataset import load_dataset

    options = {"learning_rate": 1e-2, "batch_size": 20, "rehearsal": str(rehearsal_data / "same"),
               "rehearsal_fraction": 0.25}  # fmt: skip
    model = model_of(checkpoint, options)
    model.learn(6 * 120)  # fills the buffer; the learner steps on mixed batches
    learner = model._filter_learner
    data = load_dataset(rehearsal_data / "same")
    fields = th.as_tensor(np.asarray(data["detection_fields"], dtype=np.float32))
    np.testing.assert_array_equal(learner.rehearsal[0].numpy(), fields.numpy())
    np.testing.assert_array_equal(
        learner.rehearsal[1].numpy(), np.asarray(data["evader_position"], dtype=np.float32)
    )
    th.manual_seed(0)
    x, y = learner.batch(model.replay_buffer)
    assert x.shape == (20, learner.model.fields.size) and y.shape == (20, 2)
    # the last 5 rows (a quarter) are rows of the dataset, truth and fields together
    for xi, yi in zip(x[15:], y[15:], strict=True):
        match = np.flatnonzero((fields.numpy() == xi.numpy()).all(axis=1))
        assert len(match) and any(np.array_equal(data["evader_position"][m], yi.numpy()) for m in match)
    assert float(y.max()) <= 1.0  # every truth in map units
    plain = model_of(checkpoint, {"batch_size": 20})
    plain.learn(6 * 60)
    assert (
        plain._filter_learner.rehearsal is None
        and plain._filter_learner.batch(plain.replay_buffer)[0].shape[0] == 20
    )


def test_rehearsal_data_of_another_layout_is_refused(checkpoint, rehearsal_data):
    with pytest.raises(ValueError, match=r"online_filter.rehearsal .*observation layout"):
        model_of(checkpoint, {"rehearsal": str(rehearsal_data / "other")})


def filled_buffer(steps: int):
    """``(venv, buffer, true evader positions per step)`` after ``steps`` still steps of 2 copies."""
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=ENV_KWARGS, seed=3)
    buf = JointReplayBuffer(
        600, venv.observation_space, venv.action_space, "cpu", n_envs=venv.num_envs, n_agents=6,
        store_evader_position=True,
    )  # fmt: skip
    obs = venv.reset()
    seen = []
    for _ in range(steps):
        actions = np.zeros((venv.num_envs, 2), dtype=np.float32)
        next_obs, rewards, dones, infos = venv.step(actions)
        buf.add(obs, next_obs, actions, rewards, dones, infos)
        seen.append(np.stack([i["evader_position"] for i in infos]))
        obs = next_obs
    return venv, buf, seen


def test_the_buffer_keeps_the_true_evader_position_of_the_next_observation():
    venv, buf, seen = filled_buffer(10)
    np.testing.assert_array_equal(buf.evader_positions[:10], np.stack(seen).astype(np.float32))
    o, y = buf.sample_filter_batch(32)
    assert o.shape == (32, venv.observation_space.shape[0]) and y.shape == (32, 2)
    with pytest.raises(ValueError, match="store_evader_position"):
        JointReplayBuffer(
            60, venv.observation_space, venv.action_space, "cpu", n_envs=12, n_agents=6
        ).sample_filter_batch(4)


def test_held_out_buffer_slots_are_drawn_only_as_the_validation_split():
    _, buf, _ = filled_buffer(25)
    buf.evader_positions[:25] = np.arange(25, dtype=np.float32)[:, None, None]  # each slot its number
    np.random.seed(0)
    train = np.unique(buf.sample_filter_batch(4000, holdout=10)[1].numpy())
    held = np.unique(buf.sample_filter_batch(400, holdout=10, held_out=True)[1].numpy())
    np.testing.assert_array_equal(train, [s for s in range(25) if s % 10])
    np.testing.assert_array_equal(held, [0, 10, 20])
    with pytest.raises(ValueError, match="held_out needs holdout >= 2"):
        buf.sample_filter_batch(4, held_out=True)


def gated_model(checkpoint, rehearsal_data, **extra) -> MADDPG:
    options = {"learning_rate": 1e-2, "batch_size": 16, "accept_every": 1, "accept_rows": 64,
               "rehearsal": str(rehearsal_data / "same"), **extra}  # fmt: skip
    return model_of(checkpoint, options)


def test_acceptance_holds_out_warm_start_episodes_and_scores_the_start_on_them(checkpoint, rehearsal_data):
    from sb3_pmc.data.dataset import load_dataset

    learner = gated_model(checkpoint, rehearsal_data)._filter_learner
    data = load_dataset(rehearsal_data / "same")
    fields = np.asarray(data["detection_fields"], dtype=np.float32)
    held = np.isin(data["episode"], np.random.default_rng(0).choice(data.episodes, size=1, replace=False))
    np.testing.assert_array_equal(learner.rehearsal[0].numpy(), fields[~held])
    np.testing.assert_array_equal(learner.warm_val[0].numpy(), fields[held])
    assert 0 < held.sum() < len(held)
    assert learner.start_warm_nll == pytest.approx(learner.nll(load_filter(checkpoint), *learner.warm_val))


@pytest.mark.parametrize("candidate_wins", [True, False])
def test_acceptance_deploys_the_candidate_only_when_it_scores_better(
    checkpoint, rehearsal_data, monkeypatch, candidate_wins
):
    from sb3_pmc.maddpg.online_filter import OnlineFilterLearner

    start = weights(load_filter(checkpoint))
    model = gated_model(checkpoint, rehearsal_data)
    learner = model._filter_learner
    real_nll = OnlineFilterLearner.nll

    def scored(model_, x, y):  # the candidate scores as the test says; the start's figure stays real
        if model_ is learner.model:
            return -1e9 if candidate_wins else 1e9
        return real_nll(model_, x, y)

    monkeypatch.setattr(learner, "nll", scored)
    model.learn(6 * 200)
    assert learner.checks > 0 and learner.accepted == (learner.checks if candidate_wins else 0)
    assert set(learner.last_check) == {"own_gain", "warm_gain"}  # the margins MADDPG logs
    assert (learner.last_check["own_gain"] > 0) == candidate_wins
    read = filters_of(model)
    for other in read[1:]:
        assert_same(other, read[0])
    assert_same(read[0], weights(learner.deployed))
    fitted = weights(learner.model)
    assert any(not np.array_equal(fitted[k], start[k]) for k in start)  # the candidate learned either way
    if candidate_wins:  # the last step ended with a check, so what is read is the candidate
        assert_same(read[0], fitted)
    else:
        assert_same(read[0], start)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"lr": 1e-3}, r"unknown option\(s\) \['lr'\]"),
        ({"batch_size": 0}, "online_filter.batch_size must be an int >= 1"),
        ({"learning_rate": 0}, "online_filter.learning_rate must be a number > 0"),
        ({"rehearsal": 3}, "online_filter.rehearsal must be a dataset folder"),
        ({"rehearsal_fraction": 1.0}, r"online_filter.rehearsal_fraction must be a number in \(0, 1\)"),
        ({"accept_every": -1}, r"online_filter.accept_every must be an int >= 0 \(0: off\)"),
        ({"accept_rows": 0}, "online_filter.accept_rows must be an int >= 1"),
        ("fast", "online_filter must be a mapping"),
    ],
)
def test_bad_online_filter_options_are_named(options, message):
    with pytest.raises(ValueError, match=message):
        check_options(options)


def test_the_yaml_key_reaches_the_model(checkpoint, tmp_path):
    name = "FugitiveEscape-v0-PMC-Online"
    block = {
        "n_timesteps": 120, "n_envs": 2, "env_kwargs": ENV_KWARGS, "buffer_size": 1000, "learning_starts": 30,
        "batch_size": 16, "train_freq": 8, "gradient_steps": 1, "noise_type": "normal", "noise_std": 0.3,
        "online_filter": {"learning_rate": "3e-3", "batch_size": 32, "rehearsal_fraction": "0.3"},
        "policy_kwargs": {"net_arch": [8], "features_extractor": {
            "variant": "filter", "filter_checkpoint": str(checkpoint), "filter_init": "random"}},
    }  # fmt: skip
    (tmp_path / "c.yml").write_text(yaml.safe_dump({name: block}))
    run = train_main(
        ["--env", name, "-conf", str(tmp_path / "c.yml"), "-f", str(tmp_path / "logs"), "--seed", "0",
         "--eval-episodes", "1", "--verbose", "0", "--no-progress", "--eval-freq", "-1"]
    )  # fmt: skip
    model = MADDPG.load(run / f"{name}.zip")
    assert model.online_filter["learning_rate"] == 3e-3 and model.online_filter["batch_size"] == 32
    assert model.online_filter["rehearsal_fraction"] == 0.3 and model.online_filter["rehearsal"] is None
    assert model.policy_kwargs["features_extractor_kwargs"]["filter_init"] == "random"
    with pytest.raises(ValueError, match=r"online_filter.*unknown key.*'lr'|online_filter.*lr"):
        validate_hyperparams({**block, "online_filter": {"lr": 1}}, "c.yml")
