"""``MADDPG(privileged_critic=True)``: centralised training, decentralised execution.

The critics (and target critics) also read the evader's true position and velocity, from the
env's infos at training time and kept in the buffer for the obs and the next obs; the actors,
``predict`` and every evaluation stay observation-only.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.noise import NormalActionNoise

from fugitive_escape.env import FugitiveEscapeEnv
from sb3_pmc.common.evaluation import evaluate_policy_episodes
from sb3_pmc.common.extractors import DetectionsFeaturesExtractor
from sb3_pmc.common.safe_load import load_maddpg
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.maddpg.policies import CentralCritic
from sb3_pmc.paper import learning_ablation as la
from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.config import resolve, validate_hyperparams

#: short episodes, so a run of STEPS env steps crosses episode ends (auto-resets)
TINY = {"max_timesteps": 12}
STEPS = 32  # a multiple of train_freq: the run stops there
COPIES = 2


def _model(venv, **kwargs) -> MADDPG:
    args = {
        "learning_starts": 10 * 6 * COPIES,
        "buffer_size": 6 * COPIES * 200,
        "batch_size": 16,
        "train_freq": 4,
        "action_noise": NormalActionNoise(np.zeros(2), 0.5 * np.ones(2)),
        "seed": 0,
        "policy_kwargs": {"net_arch": [16]},
    }
    return MADDPG("MlpPolicy", venv, **{**args, **kwargs})


def _trained(**kwargs) -> MADDPG:
    """``STEPS`` env steps of a privileged model on ``COPIES`` copies (updates from step 10)."""
    venv = make_parallel_vec_env(COPIES, TINY, seed=0)
    model = _model(venv, privileged_critic=True, **kwargs)
    model.learn(STEPS * 6 * COPIES)
    return model


def _truth(state_infos: list[dict], layout) -> np.ndarray:
    """``(copies, 4)`` scaled (x, y, vx, vy) of one info per row, each copy's first row."""
    rows = state_infos[::6]
    pos = np.stack([i["evader_position"] for i in rows]) / layout.map_size
    vel = np.stack([i["evader_velocity"] for i in rows]) / layout.velocity_scale
    return np.concatenate([pos, vel], axis=1).astype(np.float32)


def test_the_buffer_keeps_the_evaders_true_position_and_velocity_at_the_obs_and_the_next_obs():
    venv = make_parallel_vec_env(COPIES, TINY, seed=0)
    given = []
    step_async = venv.step_async
    venv.step_async = lambda actions: (given.append(np.array(actions)), step_async(actions))[1]
    model = _model(venv, privileged_critic=True, learning_starts=10**6)
    model.learn(STEPS * 6 * COPIES)
    buf = model.replay_buffer
    assert len(given) == buf.pos == STEPS
    # the same episodes again, on a fresh VecEnv with the same seed and the same actions
    replay = make_parallel_vec_env(COPIES, TINY, seed=0)
    obs = replay.reset()
    now = _truth(replay.reset_infos, replay.layout)
    want_obs, want_next, observations = [], [], []
    ends = 0
    for actions in given:
        observations.append(obs)
        obs, _, dones, infos = replay.step(actions)
        want_obs.append(now)
        want_next.append(_truth(infos, replay.layout))  # a done row's infos: its final step's
        now = want_next[-1].copy()
        ended = dones[::6]
        now[ended] = _truth(replay.reset_infos, replay.layout)[ended]  # the next episode's start
        ends += int(ended.sum())
    assert ends >= 4  # the run crossed episode ends in both copies
    # the replay is the run (same observations), so its infos are the truth of those steps
    np.testing.assert_array_equal(buf.observations[:STEPS], np.stack(observations).astype(np.float32))
    np.testing.assert_array_equal(buf.privileged_states[:STEPS], np.stack(want_obs))
    np.testing.assert_array_equal(buf.next_privileged_states[:STEPS], np.stack(want_next))
    assert np.abs(buf.privileged_states[:STEPS, :, 2:]).max() > 0.5  # the velocity moves, scaled to ~1
    batch = buf.sample(64)
    assert batch.privileged.shape == (64, 4) and batch.next_privileged.shape == (64, 4)
    venv.close()
    replay.close()


def _batch(model: MADDPG, seed: int = 0):
    np.random.seed(seed)
    return model.replay_buffer.sample(32)


@pytest.mark.parametrize(
    ("critic_input", "critic_trunk"),
    [("concat", None), ("concat", "shared"), ("compact", None), ("compact", "shared")],
)
def test_the_critics_read_the_privileged_state_and_it_changes_q(critic_input, critic_trunk):
    venv = make_parallel_vec_env(COPIES, TINY, seed=0)
    policy_kwargs = {
        "net_arch": [16, 16],
        "critic_input": critic_input,
        "critic_trunk": critic_trunk,
        "features_extractor_class": DetectionsFeaturesExtractor,
        "features_extractor_kwargs": {"layout": venv.layout.to_dict()},
    }
    plain = _model(venv, policy_kwargs=copy.deepcopy(policy_kwargs))
    model = _model(venv, privileged_critic=True, policy_kwargs=policy_kwargs)
    model.learn(STEPS * 6 * COPIES)
    first = lambda m: m.critic.q_networks[0]  # noqa: E731
    width = lambda m: first(m).trunk[0].in_features if critic_trunk else first(m)[0].weight.shape[1]  # noqa: E731
    assert width(model) == width(plain) + 4
    assert model.critic_target.privileged_dim == model.critic.privileged_dim == 4
    data = _batch(model)
    other = th.as_tensor(np.random.default_rng(1).uniform(-1, 1, size=(32, 4)), dtype=th.float32)
    with th.no_grad():
        q = model.critic(data.observations, data.actions, data.privileged)[0]
        q_other = model.critic(data.observations, data.actions, other)[0]
        q_target = model.critic_target(data.observations, data.actions, data.privileged)[0]
        q_target_other = model.critic_target(data.observations, data.actions, other)[0]
    assert q.shape == (32, 6)
    assert (q != q_other).all() and (q_target != q_target_other).all()
    with pytest.raises(ValueError, match=r"reads a privileged state \(B, 4\).*got None"):
        model.critic(data.observations, data.actions)
    with pytest.raises(ValueError, match="reads no privileged state"):
        plain.critic(data.observations, data.actions, data.privileged)
    venv.close()


def test_the_update_without_the_feature_cache_reads_it_too(monkeypatch):
    """Extractors not shared (or trainable) take train()'s other path: the critic's forward."""
    seen = []
    features = CentralCritic.features

    def recording(self, obs, privileged=None):
        seen.append(privileged is not None)
        return features(self, obs, privileged)

    monkeypatch.setattr(CentralCritic, "features", recording)
    model = _trained(policy_kwargs={"net_arch": [16], "share_features_extractor": False})
    assert model._n_updates > 0 and len(seen) >= 3 * model._n_updates and all(seen)


def test_the_actors_never_read_it_but_their_update_takes_q_with_the_batchs_state(tmp_path):
    model = _trained()
    model.save(tmp_path / "m.zip")
    twin = MADDPG.load(tmp_path / "m.zip")
    assert model.actor.mu[0].weight.shape[1] == model.actor.features_dim  # no extra input
    data = _batch(model)
    other = data._replace(
        privileged=th.as_tensor(np.random.default_rng(1).uniform(-1, 1, size=(32, 4))).float()
    )
    # the actions are a function of the observations alone
    obs = data.observations.reshape(-1, data.observations.shape[-1]).numpy()
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(twin.predict(obs, deterministic=True)[0], actions)
    # the actor update's Q reads the batch's privileged state: another state, another step
    model._actor_step(data)
    twin._actor_step(other)
    after, _ = model.predict(obs, deterministic=True)
    after_twin, _ = twin.predict(obs, deterministic=True)
    assert not np.array_equal(after, actions) and not np.array_equal(after, after_twin)


def _no_evader_infos(monkeypatch) -> None:
    """The env's infos without the evader's state (as an env that does not report it)."""
    infos = FugitiveEscapeEnv._infos

    def stripped(self, final):
        out = infos(self, final)
        return {a: {k: v for k, v in i.items() if not k.startswith("evader_")} for a, i in out.items()}

    monkeypatch.setattr(FugitiveEscapeEnv, "_infos", stripped)


def test_a_saved_model_round_trips_and_evaluates_on_observations_alone(tmp_path, monkeypatch):
    model = _trained()
    model.save(tmp_path / "m.zip")
    data = _batch(model)
    loaded = MADDPG.load(tmp_path / "m.zip")
    safe = load_maddpg(tmp_path / "m.zip", verify=False)
    with th.no_grad():
        q = model.critic(data.observations, data.actions, data.privileged)[0]
        for other in (loaded, safe):
            assert other.privileged_critic is True and other.policy_kwargs["privileged_dim"] == 4
            np.testing.assert_array_equal(
                other.critic(data.observations, data.actions, data.privileged)[0], q
            )
            np.testing.assert_array_equal(
                other.critic_target(data.observations, data.actions, data.privileged)[0],
                model.critic_target(data.observations, data.actions, data.privileged)[0],
            )
    # evaluation never reads the evader's state: the same episodes with and without it
    kw = dict(n_episodes=2, seed=5, env_kwargs=TINY, progress=False)
    with_state = evaluate_policy_episodes(loaded, **kw)
    _no_evader_infos(monkeypatch)
    without = evaluate_policy_episodes(loaded, **kw)
    assert without == with_state and without == evaluate_policy_episodes(safe, **kw)
    # ... while training with the option needs it, and says so
    venv = make_parallel_vec_env(COPIES, TINY, seed=0)
    loaded.set_env(venv)
    with pytest.raises(
        ValueError, match=r"privileged_critic needs the env's infos to carry 'evader_position'"
    ):
        loaded.learn(6 * COPIES * 4, reset_num_timesteps=False)
    venv.close()


def test_a_loaded_model_goes_on_learning_with_the_state(tmp_path):
    model = _trained()
    # loaded (the safe loader too) on a fresh env: learn() resets it, the state is the reset's
    model.save(tmp_path / "m.zip")
    for load in (MADDPG.load, lambda path, env: load_maddpg(path, env=env, verify=False)):
        venv = make_parallel_vec_env(COPIES, TINY, seed=0)
        loaded = load(tmp_path / "m.zip", env=venv)
        loaded.learn(6 * COPIES * 4, reset_num_timesteps=False)
        np.testing.assert_array_equal(
            loaded.replay_buffer.privileged_states[0], _truth(venv.reset_infos, venv.layout)
        )  # 4 steps, no episode end: the VecEnv's reset infos are still those of learn()'s reset
        venv.close()
    pos = model.replay_buffer.pos
    model.learn(6 * COPIES * 8, reset_num_timesteps=False)
    buf = model.replay_buffer
    assert buf.pos == pos + 8
    # no reset in between: the first new transition starts where the last stored one ended
    # (or at the next episode's start; the velocity is 0 there)
    continued = (buf.privileged_states[pos] == buf.next_privileged_states[pos - 1]).all(axis=1)
    restarted = buf.dones[pos - 1, ::6].astype(bool)
    assert (continued | restarted).all() and continued.any()


def test_off_by_default_builds_exactly_the_model_it_did():
    models, built = [], []
    for kwargs in ({}, {"privileged_critic": False}):  # one after the other: the global RNGs
        venv = make_parallel_vec_env(COPIES, TINY, seed=0)
        model = _model(venv, **kwargs)
        built.append({k: v.numpy().copy() for k, v in model.policy.state_dict().items()})
        model.learn(STEPS * 6 * COPIES)
        models.append(model)
        venv.close()
    default = models[0]
    for a, b in (built, [m.policy.state_dict() for m in models]):
        assert list(a) == list(b)
        for k in a:
            np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    # the paper's critic input: every agent's features and actions, nothing else
    obs_dim = default.observation_space.shape[0]
    assert default.critic.q_networks[0][0].weight.shape[1] == 6 * obs_dim + 6 * 2
    assert "privileged_dim" not in default.policy._get_constructor_parameters()
    assert default.replay_buffer.privileged_states is None
    assert default.replay_buffer.sample(4).privileged is None


def test_bad_values_are_refused_with_the_name():
    venv = make_parallel_vec_env(1, TINY, seed=0)
    with pytest.raises(ValueError, match="privileged_critic must be true or false, got 'yes'"):
        _model(venv, privileged_critic="yes")
    with pytest.raises(ValueError, match=r"'privileged_critic': expected true or false, got str 'yes'"):
        validate_hyperparams({"n_timesteps": 10, "privileged_critic": "yes"}, "c.yml")
    venv.close()


def test_the_yaml_key_reaches_the_model_and_the_ablation_changes_one_thing(tmp_path):
    block = {"n_timesteps": 100, "n_envs": 1, "env_kwargs": TINY, "buffer_size": 500, "learning_starts": 20,
             "batch_size": 8, "train_freq": 4, "gradient_steps": 1, "noise_type": "normal", "noise_std": 0.3,
             "policy_kwargs": {"net_arch": [8]}}  # fmt: skip
    hp = validate_hyperparams({**block, "privileged_critic": True}, "c.yml")
    kwargs = resolve(hp, n_agents=6, layout=None, action_dim=2).model_kwargs
    assert kwargs["privileged_critic"] is True
    assert "privileged_critic" not in resolve(validate_hyperparams(block), 6, None, 2).model_kwargs
    name = "FugitiveEscape-v0-Privileged"
    (tmp_path / "c.yml").write_text(yaml.safe_dump({name: {**block, "privileged_critic": True}}))
    run = train_main(
        ["--env", name, "-conf", str(tmp_path / "c.yml"), "-f", str(tmp_path / "logs"), "--seed", "0",
         "--eval-episodes", "1", "--verbose", "0", "--no-progress", "--eval-freq", "-1"]
    )  # fmt: skip
    model = MADDPG.load(run / f"{name}.zip")
    assert model.privileged_critic is True and model.critic.privileged_dim == 4
    assert la.CONFIGS["lead_reward_norm_privileged"] == la.CONFIGS["lead_reward_norm"] + (
        "privileged_critic:true",
    )


@pytest.mark.parametrize("source", ["episodes", "buffer"])
def test_the_critic_diagnostics_give_a_privileged_critic_its_states(tmp_path, source):
    from sb3_pmc.common import diagnostics as dg
    from sb3_pmc.common.extractors import FilterFeaturesExtractor, filter_features_kwargs
    from sb3_pmc.filters import PMCFilter

    n_states = 12  # states: one episode of TINY has 13
    venv = make_parallel_vec_env(COPIES, TINY, seed=0)
    th.manual_seed(0)
    PMCFilter(venv.layout, hidden=4).save(tmp_path / "pmc.pt")
    fe = filter_features_kwargs(tmp_path / "pmc.pt", layout=venv.layout)
    model = _model(
        venv,
        privileged_critic=True,
        learning_starts=10**6,
        policy_kwargs={
            "net_arch": [8],
            "features_extractor_class": FilterFeaturesExtractor,
            "features_extractor_kwargs": fe,
        },
    )
    model.learn(STEPS * 6 * COPIES)
    out = dg.critic_action_alignment(model, n_states, seed=0, env_kwargs=TINY, source=source, n_episodes=1)
    assert out["n_states"] == n_states and out["n_cosines"] > 0 and np.isfinite(out["q_actor_minus_top_mean"])
    # the states and their privileged states: the buffer's at the same draws, or the episodes'
    if source == "buffer":
        states, privileged = dg._replay_states(model, n_states, np.random.default_rng(0))
        rng = np.random.default_rng(0)
        steps, copies = rng.integers(0, STEPS, size=n_states), rng.integers(0, COPIES, size=n_states)
        np.testing.assert_array_equal(privileged, model.replay_buffer.privileged_states[steps, copies])
    else:
        states, privileged = dg._episode_states(model, n_states, 1, 0, TINY, np.random.default_rng(0), True)
    assert privileged.shape == (n_states, 4) and states.shape[:2] == (n_states, 6)
    own = th.zeros(n_states, 6, 2)
    q = dg.own_action_q(model.policy, states, own, privileged)
    assert (q != dg.own_action_q(model.policy, states, own, privileged + 0.5)).all()
    venv.close()


def test_several_evaders_are_refused_in_one_line():
    """It reads one evader's state; on a 2-evader env it used to fail mid-rollout on the
    infos' shapes."""
    venv = make_parallel_vec_env(COPIES, {**TINY, "n_evaders": 2}, seed=0)
    model = _model(venv, privileged_critic=True, policy_kwargs={"net_arch": [16]})
    with pytest.raises(
        ValueError, match=r"privileged_critic reads one evader's true state .* this env has 2 evaders"
    ):
        model.learn(STEPS * 6 * COPIES)
    venv.close()
