"""MADDPG: joint replay, targets, decentralised actors, save / load, and learning a tiny task."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from meet_env import IDENTITY, MeetEnv
from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise

from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG, JointReplayBuffer

TINY = {"max_timesteps": 30}
SMALL_NETS = {"net_arch": [16, 16]}
SMALL = {"buffer_size": 6_000, "policy_kwargs": SMALL_NETS}


def test_joint_buffer_samples_one_copy_at_one_step():
    n_copies, n_agents, dim = 3, 4, 5
    rows = n_copies * n_agents
    buf = JointReplayBuffer(
        100 * rows, spaces.Box(-1e6, 1e6, (dim,)), spaces.Box(-1, 1, (2,)), n_envs=rows, n_agents=n_agents
    )
    for step in range(50):
        code = step * 100 + np.arange(rows)  # which step and row a value came from
        obs = np.repeat(code[:, None], dim, axis=1).astype(np.float32)
        buf.add(
            obs,
            obs + 0.5,
            np.stack([code, -code], 1) / 1e4,
            code.astype(np.float32),
            np.zeros(rows),
            [{}] * rows,
        )
    th.manual_seed(0)
    np.random.seed(0)
    s = buf.sample(64)
    assert s.observations.shape == (64, n_agents, dim) and s.actions.shape == (64, n_agents, 2)
    assert s.rewards.shape == (64, n_agents) and s.dones.shape == (64, 1)
    code = s.observations[:, :, 0].numpy()
    step, row = code // 100, code % 100
    assert (step == step[:, :1]).all()  # one step per sample
    np.testing.assert_array_equal(row - row[:, :1], np.tile(np.arange(n_agents), (64, 1)))  # agents in order
    assert (row[:, 0] % n_agents == 0).all()  # a whole copy
    np.testing.assert_array_equal(s.rewards.numpy(), code)
    np.testing.assert_allclose(s.next_observations[:, :, 0].numpy(), code + 0.5)
    np.testing.assert_allclose(s.actions[:, :, 0].numpy(), code / 1e4, rtol=1e-6)


def _filled_buffers(n_copies: int, n_agents: int, steps: int, capacity: int, seed: int = 0):
    """Twin buffers fed the same ``steps`` steps (rewards of a different scale per agent):
    ``(normalised, default, rewards added)``; obs encode (step, row) as above."""
    rows = n_copies * n_agents
    space = spaces.Box(-1e6, 1e6, (3,))
    kwargs = dict(n_envs=rows, n_agents=n_agents)
    norm = JointReplayBuffer(
        capacity * rows, space, spaces.Box(-1, 1, (2,)), normalize_rewards=True, **kwargs
    )
    plain = JointReplayBuffer(capacity * rows, space, spaces.Box(-1, 1, (2,)), **kwargs)
    rng = np.random.default_rng(seed)
    scale = np.tile(10.0 ** np.arange(n_agents), n_copies)
    added = []
    for step in range(steps):
        code = step * 100 + np.arange(rows)
        obs = np.repeat(code[:, None], 3, axis=1).astype(np.float32)
        reward = (rng.normal(size=rows) * scale + scale).astype(np.float32)
        action = rng.uniform(-1, 1, (rows, 2)).astype(np.float32)
        done = rng.random(rows) < 0.1
        for buf in (norm, plain):
            buf.add(obs, obs + 0.5, action, reward, done, [{"TimeLimit.truncated": False}] * rows)
        added.append(reward)
    return norm, plain, np.array(added)


@pytest.mark.parametrize(("steps", "capacity"), [(7, 20), (20, 20), (53, 20)])
def test_normalised_rewards_are_z_scores_over_the_stored_transitions(steps, capacity):
    n_copies, n_agents = 3, 2
    norm, plain, added = _filled_buffers(n_copies, n_agents, steps, capacity)
    stored = added[-capacity:] if steps > capacity else added  # what a full buffer still holds
    np.testing.assert_array_equal(np.sort(norm.rewards[: norm.size()], axis=0), np.sort(stored, axis=0))
    per_agent = stored.astype(np.float64).reshape(-1, n_copies, n_agents)
    mean, std = per_agent.mean(axis=(0, 1)), per_agent.std(axis=(0, 1))
    got_mean, got_std = norm.reward_stats()
    np.testing.assert_allclose(got_mean, mean, rtol=1e-12)
    np.testing.assert_allclose(got_std, std, rtol=1e-9)

    np.random.seed(1)
    s = norm.sample(256)
    np.random.seed(1)
    p = plain.sample(256)
    code = s.observations[:, :, 0].numpy().astype(int)
    step, row = code // 100, code % 100
    raw = norm.rewards[step % capacity, row].astype(np.float64)
    np.testing.assert_allclose(
        s.rewards.numpy(), ((raw - mean) / std).astype(np.float32), rtol=1e-5, atol=1e-6
    )
    assert s.rewards.dtype == p.rewards.dtype == th.float32
    # the other fields are those of the plain buffer, bit for bit; its rewards are the raw ones
    for field in ("observations", "actions", "next_observations", "dones"):
        assert th.equal(getattr(s, field), getattr(p, field)), field
    assert th.equal(p.rewards, th.as_tensor(plain.rewards[step % capacity, row]))


def test_normalised_rewards_divide_by_1_without_spread():
    # one copy, one step: one transition per agent
    norm, _, added = _filled_buffers(1, 2, 1, 10)
    mean, std = norm.reward_stats()
    np.testing.assert_array_equal(std, [1.0, 1.0])
    np.testing.assert_allclose(mean, added[0])
    np.testing.assert_array_equal(norm.sample(4).rewards.numpy(), np.zeros((4, 2), np.float32))
    # a constant reward: std 0, divided by 1
    buf = JointReplayBuffer(40, spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)), n_envs=4, n_agents=2,
                            normalize_rewards=True)  # fmt: skip
    for _ in range(15):  # past the wrap-around at 10 steps
        buf.add(np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 2)), np.array([2.0, 5.0, 2.0, 5.0]),
                np.zeros(4), [{}] * 4)  # fmt: skip
    mean, std = buf.reward_stats()
    np.testing.assert_array_equal(mean, [2.0, 5.0])
    np.testing.assert_array_equal(std, [1.0, 1.0])
    np.testing.assert_array_equal(buf.sample(8).rewards.numpy(), np.zeros((8, 2), np.float32))
    buf.reset()
    np.testing.assert_array_equal(buf.reward_stats()[0], [0.0, 0.0])
    with pytest.raises(ValueError, match="normalize_rewards=True"):
        JointReplayBuffer(
            40, spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)), n_envs=4, n_agents=2
        ).reward_stats()


def test_reward_normalisation_is_off_by_default_and_bit_identical_to_before():
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, seed=0, **SMALL, learning_starts=10, batch_size=8)
    assert not model.replay_buffer.normalize_rewards and model.replay_buffer_kwargs == {"n_agents": 6}
    on = MADDPG("MlpPolicy", venv, seed=0, **SMALL, replay_buffer_kwargs={"normalize_rewards": True})
    assert on.replay_buffer.normalize_rewards and on.replay_buffer.n_agents == 6
    venv.close()
    # the default sampler's draws, stored: 3 copies of 2 agents, 30 steps into a 20-step
    # buffer (wrapped); each value is step * 100 + row, and the rewards are the raw ones
    rows = 6
    buf = JointReplayBuffer(
        20 * rows, spaces.Box(-1e6, 1e6, (1,)), spaces.Box(-1, 1, (2,)), n_envs=rows, n_agents=2
    )
    for step in range(30):
        code = (step * 100 + np.arange(rows)).astype(np.float32)
        buf.add(code[:, None], code[:, None] + 0.5, np.zeros((rows, 2)), code, np.zeros(rows), [{}] * rows)
    np.random.seed(0)
    s = buf.sample(8)
    expected = [[1202, 1203], [1504, 1505], [2000, 2001], [2304, 2305], [2300, 2301], [2700, 2701], [2900, 2901],
                [1904, 1905]]  # fmt: skip
    np.testing.assert_array_equal(s.observations[:, :, 0].numpy(), expected)
    np.testing.assert_array_equal(s.next_observations[:, :, 0].numpy(), np.add(expected, 0.5))
    np.testing.assert_array_equal(s.rewards.numpy(), np.array(expected, np.float32))


def test_joint_buffer_refuses_rows_that_are_not_whole_copies():
    with pytest.raises(ValueError, match="whole number of copies"):
        JointReplayBuffer(100, spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)), n_envs=5, n_agents=2)


def test_truncation_bootstraps_and_termination_does_not():
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, seed=0, **SMALL, gamma=0.9)
    buf = model.replay_buffer
    obs = venv.reset()
    a = np.zeros((venv.num_envs, 2), np.float32)
    r = np.arange(venv.num_envs, dtype=np.float32)
    buf.add(obs, obs, a, r, np.ones(6), [{"TimeLimit.truncated": True}] * 6)  # a timeout
    buf.add(obs, obs, a, r, np.ones(6), [{"TimeLimit.truncated": False}] * 6)  # a termination
    data = buf._get_samples(np.array([0, 1]))
    np.testing.assert_array_equal(data.dones.numpy(), [[0.0], [1.0]])
    targets = model.critic_targets(data)
    with th.no_grad():
        next_q = model.critic_target(
            data.next_observations, model.actor_target.forward_joint(data.next_observations)
        )[0]
    th.testing.assert_close(targets[0], data.rewards[0] + 0.9 * next_q[0])
    th.testing.assert_close(targets[1], data.rewards[1])


def test_actor_acts_on_the_batch_on_shuffled_rows_and_on_one_agent_alone():
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, seed=0, **SMALL)
    obs = venv.reset()
    batch, _ = model.predict(obs, deterministic=True)
    perm = np.random.default_rng(0).permutation(len(obs))
    shuffled, _ = model.predict(obs[perm], deterministic=True)
    np.testing.assert_array_equal(shuffled, batch[perm])
    for i in (0, 5, 7):
        alone, _ = model.predict(obs[i], deterministic=True)
        np.testing.assert_allclose(alone, batch[i], rtol=1e-6)
    assert model.actor.mu.groups == 6  # one actor per agent by default


def _params(module: th.nn.Module) -> list[th.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _same(a: list[th.Tensor], b: list[th.Tensor]) -> bool:
    return all(th.equal(x, y) for x, y in zip(a, b, strict=True))


def test_defaults_are_maddpg_and_matd3_is_an_option():
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    m = MADDPG("MlpPolicy", venv, seed=0, **SMALL)
    assert m.critic.n_critics == 1 and m.policy_delay == 1 and m.target_policy_noise == 0.0
    matd3 = MADDPG(
        "MlpPolicy", venv, seed=0, policy_delay=2, target_policy_noise=0.2,
        policy_kwargs={**SMALL_NETS, "n_critics": 2}, learning_starts=10, batch_size=8, buffer_size=6_000,
    )  # fmt: skip
    matd3.learn(6 * 40)
    assert matd3.critic.n_critics == 2 and matd3._n_updates > 0
    # a delayed actor: every gradient step moves the critic, every second one the actor and
    # the targets (TD3's policy_delay)
    for step in range(4):
        actor, target, critic = _params(matd3.actor), _params(matd3.actor_target), _params(matd3.critic)
        matd3.train(gradient_steps=1, batch_size=8)
        assert not _same(critic, _params(matd3.critic)), step
        delayed = matd3._n_updates % 2 == 1
        assert _same(actor, _params(matd3.actor)) == delayed, step
        assert _same(target, _params(matd3.actor_target)) == delayed, step
    # noisy target actions: a fresh draw each call, N(0, 0.2) clipped to +-0.5, then to [-1, 1]
    data = matd3.replay_buffer.sample(8)
    noisy = [matd3.critic_targets(data) for _ in range(2)]
    assert not th.equal(noisy[0], noisy[1])
    matd3.target_noise_clip = 0.0  # noise clipped to nothing: the noise-free targets
    clipped = matd3.critic_targets(data)
    matd3.target_policy_noise = 0.0
    plain = matd3.critic_targets(data)
    th.testing.assert_close(clipped, plain, rtol=0, atol=0)
    assert th.equal(plain, matd3.critic_targets(data))  # deterministic without noise
    assert not th.equal(noisy[0], plain)
    with th.no_grad():  # the noise-free target: r + gamma * (1 - d) * min of the two target critics
        next_obs = data.next_observations
        q1, q2 = matd3.critic_target(next_obs, matd3.actor_target.forward_joint(next_obs))
    th.testing.assert_close(plain, data.rewards + matd3.gamma * (1 - data.dones) * th.minimum(q1, q2))
    shared = MADDPG("MlpPolicy", venv, seed=0, policy_kwargs={**SMALL_NETS, "share_parameters": True}, buffer_size=6_000,
                    learning_starts=10, batch_size=8)  # fmt: skip
    shared.learn(6 * 30)
    assert shared.actor.mu.groups == 1


def test_learns_to_meet_within_a_small_budget():
    th.set_num_threads(1)
    venv = make_parallel_vec_env(n_copies=8, seed=0, env_id=MeetEnv)
    noise = VectorizedActionNoise(NormalActionNoise(np.zeros(2), 0.3 * np.ones(2)), venv.num_envs)
    model = MADDPG(
        "MlpPolicy", venv, seed=0, action_noise=noise, learning_starts=500, batch_size=128, gamma=0.9,
        learning_rate=3e-3, policy_kwargs={"net_arch": [32, 32]},
    )  # fmt: skip
    assert model.policy.identity == IDENTITY  # from the env's identity_field
    model.learn(16 * 300)
    ev = make_parallel_vec_env(n_copies=20, seed=1000, env_id=MeetEnv)

    def final_distance(act) -> float:
        obs = ev.reset()
        for _ in range(20):
            obs, _, _, infos = ev.step(act(obs))
        return float(np.mean([infos[i]["distance"] for i in range(0, ev.num_envs, 2)]))

    rng = np.random.default_rng(0)
    random = final_distance(lambda o: rng.uniform(-1, 1, (len(o), 2)))
    trained = final_distance(lambda o: model.predict(o, deterministic=True)[0])
    assert random > 0.8
    assert trained < 0.2


class _NoIdentityMeet(MeetEnv):
    identity_field = None


def test_the_identity_field_comes_from_the_env_or_policy_kwargs_and_is_required():
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, seed=0, **SMALL)
    field = venv.layout.fields["identity"]
    assert model.policy.identity == (field.start, field.start + field.size) == venv.identity_field
    assert SMALL_NETS == {"net_arch": [16, 16]}  # the caller's policy_kwargs are left as they were
    bare = make_parallel_vec_env(n_copies=1, seed=0, env_id=_NoIdentityMeet)
    with pytest.raises(ValueError, match="identity_field"):
        MADDPG("MlpPolicy", bare, seed=0, **SMALL)
    model = MADDPG(
        "MlpPolicy", bare, seed=0, buffer_size=6_000, policy_kwargs={**SMALL_NETS, "identity": IDENTITY}
    )
    assert model.policy.identity == IDENTITY


def test_a_policy_saved_with_the_legacy_layout_kwarg_gets_the_same_identity():
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    legacy = {"n_agents": 6, "layout": venv.layout.to_dict(), **SMALL_NETS}
    model = MADDPG("MlpPolicy", venv, seed=0, buffer_size=6_000, policy_kwargs=legacy)
    assert model.policy.identity == venv.identity_field
    assert "layout" not in model.policy._get_constructor_parameters()
    with pytest.raises(ValueError, match="no identity field"):
        MADDPG("MlpPolicy", venv, seed=0, buffer_size=6_000, policy_kwargs={"layout": {"fields": {}}})


def test_learn_names_the_run_after_the_algorithm(tmp_path):
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, seed=0, **SMALL, tensorboard_log=str(tmp_path), learning_starts=5)
    model.learn(6 * 12)
    assert [p.name for p in tmp_path.iterdir()] == ["MADDPG_1"]
    assert model.env_steps == 12


def test_save_load_in_a_fresh_process_gives_identical_actions_and_learning_continues(tmp_path):
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, seed=0, **SMALL, learning_starts=20, batch_size=16)
    model.learn(12 * 40)
    obs = venv.reset()
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    np.save(tmp_path / "obs.npy", obs)
    code = (
        "import json, numpy as np, torch as th\n"
        "from sb3_pmc.maddpg import MADDPG\n"
        f"m = MADDPG.load({str(tmp_path / 'm.zip')!r})\n"
        f"a, _ = m.predict(np.load({str(tmp_path / 'obs.npy')!r}), deterministic=True)\n"
        "print(json.dumps(a.tolist()))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    np.testing.assert_array_equal(np.array(json.loads(out.stdout), dtype=np.float32), actions)

    loaded = MADDPG.load(tmp_path / "m.zip", env=venv)
    for name in ("actor", "actor_target", "critic", "critic_target"):
        for a, b in zip(
            getattr(model, name).state_dict().values(),
            getattr(loaded, name).state_dict().values(),
            strict=True,
        ):
            th.testing.assert_close(a, b, rtol=0, atol=0)
    for opt in ("actor", "critic"):
        sa = getattr(model, opt).optimizer.state_dict()["state"]
        sb = getattr(loaded, opt).optimizer.state_dict()["state"]
        assert sa.keys() == sb.keys() and len(sa) > 0
        th.testing.assert_close(sa[0]["exp_avg"], sb[0]["exp_avg"])
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    updates = loaded._n_updates
    loaded.learn(12 * 10, reset_num_timesteps=False)
    assert loaded._n_updates > updates and loaded.num_timesteps == model.num_timesteps + 120


@pytest.mark.parametrize("variant", ["base", "detections", "filter"])
def test_observation_variants_learn_save_and_load_and_the_filter_stays_frozen(variant, tmp_path):
    from sb3_pmc.common.extractors import (
        FilterFeaturesExtractor,
        filter_features_kwargs,
        observation_variant_kwargs,
    )
    from sb3_pmc.filters import PMCFilter

    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    ckpt = tmp_path / "pmc.pt"
    if variant == "filter":
        th.manual_seed(0)
        PMCFilter(venv.layout).save(ckpt)
        fx_kwargs = filter_features_kwargs(str(ckpt), layout=venv.layout)
    else:
        fx_kwargs = observation_variant_kwargs(variant, venv.layout)
    model = MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=20, batch_size=16, buffer_size=6_000,
        policy_kwargs={**SMALL_NETS, "features_extractor_class": FilterFeaturesExtractor,
                       "features_extractor_kwargs": fx_kwargs},
    )  # fmt: skip
    frozen = {k: v.clone() for k, v in model.policy.state_dict().items() if ".filter." in k}
    assert (len(frozen) > 0) == (variant == "filter")
    model.learn(12 * 40)
    assert model._n_updates > 0
    for k, v in model.policy.state_dict().items():
        if k in frozen:
            assert th.equal(v, frozen[k]), k  # bit-identical after learn()
    model.save(tmp_path / "m.zip")
    ckpt.unlink(missing_ok=True)  # the zip must carry the filter
    loaded = MADDPG.load(tmp_path / "m.zip", env=venv)
    obs = venv.reset()
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )


def test_grouped_networks_equal_separate_per_agent_networks():
    from sb3_pmc.maddpg.policies import GroupedMLP

    th.manual_seed(0)
    net = GroupedMLP(3, 5, 2, [4, 4], th.nn.ReLU, squash=True)
    x = th.randn(3, 7, 5)
    out = net(x)
    linears = [m for m in net if hasattr(m, "weight")]
    for g in range(3):
        h = x[g]
        for i, lin in enumerate(linears):
            h = h @ lin.weight[g] + lin.bias[g]
            h = th.relu(h) if i < len(linears) - 1 else th.tanh(h)
        th.testing.assert_close(out[g], h)


def test_grouped_gradient_clipping_is_per_agent():
    from sb3_pmc.maddpg.policies import GroupedMLP

    net = GroupedMLP(2, 3, 1, [4], th.nn.ReLU, squash=False)
    (net(th.randn(2, 8, 3)) * th.tensor([1000.0, 0.001]).view(2, 1, 1)).sum().backward()
    before = [p.grad.clone() for p in net.parameters()]
    net.clip_grad_norm_(0.5)
    norms = th.stack([sum(p.grad[g].pow(2).sum() for p in net.parameters()) for g in range(2)]).sqrt()
    th.testing.assert_close(norms[0], th.tensor(0.5), rtol=1e-4, atol=1e-6)  # the big one is clipped
    for p, b in zip(net.parameters(), before, strict=True):
        th.testing.assert_close(p.grad[1], b[1])  # the small one is untouched


def _trained_model_and_batch():
    """A small MADDPG after a few updates, and a seeded batch of its buffer."""
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    model = MADDPG("MlpPolicy", venv, seed=0, learning_starts=20, batch_size=16, **SMALL)
    model.learn(12 * 30)
    np.random.seed(0)
    return model, model.replay_buffer.sample(16)


def test_cached_features_give_the_same_targets_as_recomputing_them():
    model, data = _trained_model_and_batch()
    assert model._frozen_shared_features()
    with th.no_grad():
        actor_nf, nf = model.critic_target.joint_features(data.next_observations)
    th.testing.assert_close(model.critic_targets(data), model.critic_targets(data, nf, actor_nf))


def test_a_shared_input_first_layer_equals_the_grouped_one():
    from sb3_pmc.maddpg.policies import GroupedMLP

    th.manual_seed(0)
    net = GroupedMLP(4, 6, 1, [5, 3], th.nn.ReLU, squash=False)
    x = th.randn(9, 6)
    th.testing.assert_close(
        net.forward_shared(x), net(x.unsqueeze(0).expand(4, -1, -1)), rtol=1e-6, atol=1e-6
    )


def test_a_split_first_layer_equals_the_grouped_one_on_the_concatenated_input():
    from sb3_pmc.maddpg.policies import GroupedMLP

    th.manual_seed(0)
    net = GroupedMLP(4, 6 + 3, 1, [5, 3], th.nn.ReLU, squash=False)
    shared, own = th.randn(9, 6), th.randn(4, 9, 3, requires_grad=True)
    split = net.forward_split(shared, own)
    full = net(th.cat([shared.unsqueeze(0).expand(4, -1, -1), own], dim=2))
    th.testing.assert_close(split, full, rtol=1e-6, atol=1e-6)
    (g_split,) = th.autograd.grad(split.sum(), own)
    (g_full,) = th.autograd.grad(full.sum(), own)
    th.testing.assert_close(g_split, g_full, rtol=1e-6, atol=1e-6)


def test_the_actor_step_q_equals_the_critic_on_each_agents_own_variant():
    # q_own (the split first layer) against the plain per-agent critic on the joint input
    model, data = _trained_model_and_batch()
    with th.no_grad():
        features = model.critic.features(data.observations)
        fresh = model.actor.forward_joint(data.observations)
        n = fresh.shape[1]
        eye = th.eye(n).view(n, 1, n, 1)
        joint = eye * fresh.unsqueeze(0) + (1 - eye) * data.actions.unsqueeze(0)
        own = model.critic.q_own(features, joint, 0)
        expected = th.stack(
            [model.critic.q_from_features(features, joint[i], 0)[:, i] for i in range(n)], dim=1
        )
    th.testing.assert_close(own, expected, rtol=1e-5, atol=1e-6)


def _filter_model(tmp_path, critic_input: str, **options):
    from sb3_pmc.common.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.filters import PMCFilter

    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    ckpt = tmp_path / "pmc.pt"
    th.manual_seed(0)
    PMCFilter(venv.layout, hidden=8).save(ckpt)
    fx_kwargs = observation_variant_kwargs("filter", venv.layout, str(ckpt), **options)
    model = MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=20, batch_size=16, buffer_size=6_000,
        policy_kwargs={**SMALL_NETS, "features_extractor_class": FilterFeaturesExtractor,
                       "features_extractor_kwargs": fx_kwargs, "critic_input": critic_input},
    )  # fmt: skip
    return venv, model


def test_joint_features_run_the_filter_once_per_copy_and_equal_the_rows_features(tmp_path):
    _, model = _filter_model(tmp_path, "concat", append_last_detection=True, offset_unit=50.0)
    model.learn(12 * 30)
    np.random.seed(0)
    obs = model.replay_buffer.sample(32).observations  # (B, A, D)
    fx = model.policy.actor.features_extractor
    calls = []
    fx.filter.register_forward_hook(lambda m, args, out: calls.append(args[0].shape[0]))
    joint = fx.forward_joint(obs)
    assert calls == [32]  # not 32 x 6
    rows = fx(obs.reshape(-1, obs.shape[-1])).view(joint.shape)
    th.testing.assert_close(joint, rows, rtol=1e-5, atol=1e-6)


def test_the_compact_critic_input_is_a_linear_re_encoding_of_the_concatenated_one(tmp_path):
    # every agent's paper features (relative positions, identities, the mixture 6 times) are
    # an affine function of the compact input: a linear first layer sees the same information
    _, model = _filter_model(tmp_path, "compact")
    model.learn(12 * 60)
    np.random.seed(1)
    obs = model.replay_buffer.sample(400).observations
    fx = model.policy.actor.features_extractor
    with th.no_grad():
        compact = fx.critic_input(obs).double()
        concat = fx.forward_joint(obs).reshape(len(obs), -1).double()
    assert compact.shape[1] == fx.critic_input_dim(6) and compact.shape[1] * 3 < concat.shape[1]
    design = np.concatenate([compact.numpy(), np.ones((len(obs), 1))], axis=1)
    solution = np.linalg.lstsq(design, concat.numpy(), rcond=None)[
        0
    ]  # (torch's gelsy is off when rank-deficient)
    residual = np.abs(design @ solution - concat.numpy()).max()
    assert residual < 1e-5, residual


def test_a_compact_critic_learns_saves_and_loads(tmp_path):
    venv, model = _filter_model(tmp_path, "compact", append_last_detection=True, offset_unit=50.0)
    fx = model.policy.actor.features_extractor
    first = model.critic.q_networks[0][0].weight
    assert first.shape[1] == fx.critic_input_dim(6) + 6 * 2  # + every agent's action
    model.learn(12 * 40)
    assert model._n_updates > 0
    model.save(tmp_path / "m.zip")
    loaded = MADDPG.load(tmp_path / "m.zip", env=venv)
    assert loaded.critic.critic_input == "compact"
    obs = venv.reset()
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    np.random.seed(0)
    data = model.replay_buffer.sample(8)
    th.testing.assert_close(
        loaded.critic(data.observations, data.actions)[0], model.critic(data.observations, data.actions)[0]
    )


def test_a_compact_critic_needs_an_extractor_that_offers_it():
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=TINY, seed=0)
    with pytest.raises(ValueError, match="critic_input='compact' needs a features extractor"):
        MADDPG(
            "MlpPolicy",
            venv,
            seed=0,
            buffer_size=600,
            policy_kwargs={**SMALL_NETS, "critic_input": "compact"},
        )
    with pytest.raises(ValueError, match="critic_input must be one of concat, compact"):
        MADDPG(
            "MlpPolicy", venv, seed=0, buffer_size=600, policy_kwargs={**SMALL_NETS, "critic_input": "dedup"}
        )


def test_residual_actors_add_their_output_to_the_prior_action_and_start_as_the_rule(tmp_path):
    from sb3_pmc.common.safe_load import load_maddpg
    from sb3_pmc.zoo.experiment import agent_max_speeds

    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    speeds = agent_max_speeds(TINY, venv.possible_agents)
    _, model = _filter_model(
        tmp_path, "concat", offset_unit=50.0, prior_action="top_gaussian", agent_speeds=speeds
    )
    actor, fx = model.actor, model.actor.features_extractor
    assert actor.residual
    obs = th.as_tensor(venv.reset()).float()
    with th.no_grad():
        prior = fx.prior_actions(fx(obs))
        raw = actor.mu(fx(obs).unsqueeze(0).expand(actor.n_agents, -1, -1))[
            actor.agent_ids(obs), th.arange(len(obs))
        ]
        acts = actor(obs)
    th.testing.assert_close(acts, (prior + raw).clamp(-1, 1))
    assert float((acts - prior).abs().max()) < 0.05  # untrained: the Highest-Prob rule, nearly
    # the joint path (the updates') acts the same as the row path
    with th.no_grad():
        joint = actor.forward_joint(obs.view(2, actor.n_agents, -1)).reshape(len(obs), -1)
    th.testing.assert_close(joint, acts, rtol=1e-5, atol=1e-6)
    model.learn(12 * 30)  # trains through the residual
    model.save(tmp_path / "residual.zip")
    loaded = load_maddpg(tmp_path / "residual.zip", device="cpu")
    np.testing.assert_array_equal(
        loaded.predict(obs.numpy(), deterministic=True)[0], model.predict(obs.numpy(), deterministic=True)[0]
    )
    assert loaded.actor.residual


def test_no_actor_update_before_actor_learning_starts():
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    with pytest.raises(ValueError, match="actor_learning_starts must be an int >= 0"):
        MADDPG("MlpPolicy", venv, actor_learning_starts=-1, **SMALL)
    model = MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=20, batch_size=16, actor_learning_starts=12 * 60, **SMALL
    )
    before = [p.detach().clone() for p in model.actor.parameters()]
    critic_before = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(12 * 50)  # updates, all before actor_learning_starts
    assert model._n_updates > 0
    for p, q in zip(model.actor.parameters(), before, strict=True):
        th.testing.assert_close(p, q, rtol=0, atol=0)
    assert any(not th.equal(p, q) for p, q in zip(model.critic.parameters(), critic_before, strict=True))
    model.learn(12 * 40, reset_num_timesteps=False)  # past it: the actors learn too
    assert any(not th.equal(p, q) for p, q in zip(model.actor.parameters(), before, strict=True))


def test_the_residual_anchor_pulls_residuals_toward_the_prior(tmp_path):
    from sb3_pmc.zoo.experiment import agent_max_speeds

    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    with pytest.raises(ValueError, match="residual_alpha must be a number > 0"):
        MADDPG("MlpPolicy", venv, residual_alpha=0.0, **SMALL)
    with pytest.raises(ValueError, match="these actors have none"):
        MADDPG("MlpPolicy", venv, residual_alpha=2.5, **SMALL)
    speeds = agent_max_speeds(TINY, venv.possible_agents)
    _, model = _filter_model(
        tmp_path, "concat", offset_unit=50.0, prior_action="top_gaussian", agent_speeds=speeds
    )
    model.learn(12 * 30)  # fills the buffer
    model.residual_alpha = 1e-6  # the anchor dominates: residuals must shrink
    last = model.actor.mu[-2]  # the output layer (before the tanh)
    with th.no_grad():
        last.bias.fill_(0.5)
    np.random.seed(0)
    data = model.replay_buffer.sample(16)
    fx = model.actor.features_extractor

    def residual_size() -> float:
        with th.no_grad():
            return float(model.actor.outputs_from_features(fx.forward_joint(data.observations)).abs().mean())

    before = residual_size()
    for _ in range(20):
        model._actor_step(data)
    assert residual_size() < 0.8 * before


def test_a_shared_trunk_critic_is_one_trunk_then_a_head_per_agent_on_the_joint_action():
    from sb3_pmc.maddpg.policies import SharedTrunkQ

    th.manual_seed(0)
    q = SharedTrunkQ(3, 10, 4, [8, 6], th.nn.ReLU)
    f, a = th.randn(5, 10), th.randn(5, 4)
    trunk = q.trunk(f)
    want = th.stack(
        [q.heads[2].weight[g].T @ th.relu(q.heads[0].weight[g].T @ th.cat([trunk, a], 1).T + q.heads[0].bias[g].T)
         + q.heads[2].bias[g].T for g in range(3)]
    ).transpose(1, 2)  # fmt: skip
    th.testing.assert_close(q.forward_shared(th.cat([f, a], 1)), want)
    # the actor update's variants: head g on its own joint action, the trunk shared
    own = th.randn(3, 5, 4)
    split = q.forward_split(f, own)
    for g in range(3):
        th.testing.assert_close(split[g], q.forward_shared(th.cat([f, own[g]], 1))[g])
    with pytest.raises(ValueError, match="at least two critic layers"):
        SharedTrunkQ(3, 10, 4, [8], th.nn.ReLU)


def test_a_shared_trunk_critic_learns_saves_and_loads_and_clips_each_head(tmp_path):
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    model = MADDPG(
        "MlpPolicy", venv, seed=0, buffer_size=600, learning_starts=60, batch_size=16,
        policy_kwargs={"net_arch": {"pi": [16], "qf": [16, 16]}, "critic_trunk": "shared"},
    )  # fmt: skip
    q = model.critic.q_networks[0]
    assert q.trunk[0].weight.shape == (16, 6 * venv.observation_space.shape[0])  # observations only
    assert q.heads[0].weight.shape == (6, 16 + 6 * 2, 16)  # trunk, then every agent's action
    before = [p.detach().clone() for p in q.parameters()]
    model.learn(12 * 20)
    assert model._n_updates > 0 and all((b != p).any() for b, p in zip(before, q.parameters(), strict=True))
    model.save(tmp_path / "m.zip")
    loaded = MADDPG.load(tmp_path / "m.zip", env=venv)
    assert loaded.critic.critic_trunk == "shared"
    np.random.seed(0)
    data = model.replay_buffer.sample(8)
    th.testing.assert_close(
        loaded.critic(data.observations, data.actions)[0], model.critic(data.observations, data.actions)[0]
    )
    # clipping: every head to the norm on its own, the trunk on its own
    for p in q.parameters():
        p.grad = th.full_like(p, 10.0)
    q.clip_grad_norm_(0.5)
    heads = [p.grad for p in q.heads.parameters()]
    per_head = sum(g.pow(2).flatten(1).sum(1) for g in heads).sqrt()
    th.testing.assert_close(per_head, th.full((6,), 0.5), atol=1e-4, rtol=0)
    trunk = th.cat([p.grad.flatten() for p in q.trunk.parameters()]).norm()
    assert trunk == pytest.approx(0.5, abs=1e-4)
    with pytest.raises(ValueError, match="does not combine with share_parameters"):
        MADDPG("MlpPolicy", venv, seed=0, buffer_size=600,
               policy_kwargs={**SMALL_NETS, "critic_trunk": "shared", "share_parameters": True})  # fmt: skip
    with pytest.raises(ValueError, match="critic_trunk must be None or 'shared'"):
        MADDPG(
            "MlpPolicy", venv, seed=0, buffer_size=600, policy_kwargs={**SMALL_NETS, "critic_trunk": "wide"}
        )
