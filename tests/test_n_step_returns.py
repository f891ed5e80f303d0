"""n-step returns in the joint replay buffer (``n_steps``): the same sums as SB3's
NStepReplayBuffer, per agent of a copy, windows that stop at an episode's end and at the
newest stored step, and MADDPG targets weighted by the batch's discounts."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer

from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG, JointReplayBuffer

OBS = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
GAMMA = 0.9


def _fill(buffers, n_envs: int, steps: int, seed: int = 0, ends_every: int = 7, timeout_at: int = 11):
    """The same random transitions into every buffer: copy-wide ends every ``ends_every``
    steps (terminations) and one truncation at step ``timeout_at``."""
    rng = np.random.default_rng(seed)
    for t in range(steps):
        obs = rng.normal(size=(n_envs, 3)).astype(np.float32)
        next_obs = rng.normal(size=(n_envs, 3)).astype(np.float32)
        action = rng.uniform(-1, 1, size=(n_envs, 2)).astype(np.float32)
        reward = rng.normal(size=n_envs).astype(np.float32)
        done = np.full(n_envs, (t + 1) % ends_every == 0 or t == timeout_at)
        infos = [{"TimeLimit.truncated": t == timeout_at} for _ in range(n_envs)]
        for b in buffers:
            b.add(obs, next_obs, action, reward, done, infos)


def _joint(buffer_size: int, n_envs: int, n_agents: int, n_steps: int, **kw) -> JointReplayBuffer:
    return JointReplayBuffer(
        buffer_size,
        OBS,
        ACT,
        device="cpu",
        n_envs=n_envs,
        n_agents=n_agents,
        n_steps=n_steps,
        gamma=GAMMA,
        **kw,
    )


@pytest.mark.parametrize("steps", [40, 75])  # not full, and wrapped around a 60-step buffer
def test_one_agent_samples_equal_sb3s_n_step_buffer(steps):
    ours = _joint(60, 1, 1, 4)
    sb3 = NStepReplayBuffer(60, OBS, ACT, device="cpu", n_envs=1, n_steps=4, gamma=GAMMA)
    _fill([ours, sb3], 1, steps)
    batch = np.arange(ours.size())
    np.random.seed(1)
    a = ours._get_samples(batch)
    np.random.seed(1)
    b = sb3._get_samples(batch)
    th.testing.assert_close(a.rewards, b.rewards)  # (B, 1): one agent
    th.testing.assert_close(a.discounts, b.discounts)
    th.testing.assert_close(a.dones, b.dones)
    th.testing.assert_close(a.next_observations[:, 0], b.next_observations)
    th.testing.assert_close(a.observations[:, 0], b.observations)
    th.testing.assert_close(a.actions[:, 0], b.actions)


def _reference(buf: JointReplayBuffer, step: int, copy: int) -> tuple[np.ndarray, float, np.ndarray, float]:
    """A sample written out by a loop: each agent's discounted rewards, the discount, the
    next observations and the done flag of ``(step, copy)``."""
    rows = copy * buf.n_agents + np.arange(buf.n_agents)
    total, k, t = np.zeros(buf.n_agents), 0, step
    newest = (buf.pos - 1) % buf.buffer_size
    while True:
        total += GAMMA**k * buf.rewards[t, rows]
        k += 1
        ended = buf.dones[t, rows[0]] or buf.timeouts[t, rows[0]]
        if ended or k == buf.n_steps or t == newest:
            break
        t = (t + 1) % buf.buffer_size
    done = float(buf.dones[t, rows[0]] and not buf.timeouts[t, rows[0]])
    return total, GAMMA**k, buf.next_observations[t, rows], done


def test_every_agent_of_a_copy_sums_its_own_rewards_over_the_copys_window():
    buf = _joint(300, 6, 3, 5)  # 2 copies x 3 agents, 50 steps
    _fill([buf], 6, 80, seed=3)  # wrapped: the newest step sits inside the buffer
    batch = np.arange(buf.buffer_size)
    np.random.seed(2)
    copies = np.random.randint(0, high=buf.n_copies, size=(len(batch),))
    np.random.seed(2)
    s = buf._get_samples(batch)
    for i, (step, copy) in enumerate(zip(batch, copies, strict=True)):
        total, discount, next_obs, done = _reference(buf, step, copy)
        np.testing.assert_allclose(s.rewards[i].numpy(), total, rtol=1e-5, atol=1e-6)
        assert float(s.discounts[i, 0]) == pytest.approx(discount)
        np.testing.assert_array_equal(s.next_observations[i].numpy(), next_obs)
        assert float(s.dones[i, 0]) == done


def test_the_newest_step_ends_its_window_and_is_left_as_stored():
    buf = _joint(60, 2, 1, 5)
    _fill([buf], 2, 45, ends_every=1000, timeout_at=-1)  # no episode end at all
    newest = buf.pos - 1
    timeouts = buf.timeouts.copy()
    s = buf._get_samples(np.array([newest, newest - 2]))
    assert s.discounts[:, 0].tolist() == pytest.approx(
        [GAMMA, GAMMA**3]
    )  # 1 and 3 steps, not into stale rows
    assert float(s.dones.abs().sum()) == 0.0  # bootstraps from the stored next observation
    np.testing.assert_array_equal(buf.timeouts, timeouts)  # the temporary end is undone


def test_reward_z_scores_are_taken_before_the_sum():
    raw, normed = _joint(80, 2, 2, 3), _joint(80, 2, 2, 3, normalize_rewards=True)
    _fill([raw, normed], 2, 40, seed=5)
    mean, std = normed.reward_stats()
    np.random.seed(0)
    s = normed._get_samples(np.arange(30))
    np.random.seed(0)
    r = raw._get_samples(np.arange(30))
    # sum of gamma^k (r_k - mean) / std = (raw sum - mean * sum of gamma^k) / std
    weight_sum = (1 - r.discounts.numpy()) / (1 - GAMMA)  # sum over the k summed steps
    expected = (r.rewards.numpy() - mean[None, :] * weight_sum) / std[None, :]
    np.testing.assert_allclose(s.rewards.numpy(), expected, rtol=1e-4, atol=1e-5)


def test_bad_n_steps_are_refused_naming_the_argument():
    with pytest.raises(ValueError, match="n_steps must be an int >= 1, got 0"):
        _joint(10, 1, 1, 0)
    venv = make_parallel_vec_env(n_copies=1, env_kwargs={"max_timesteps": 30}, seed=0)
    with pytest.raises(ValueError, match=r"n_steps must be an int >= 1, got 2\.5"):
        MADDPG("MlpPolicy", venv, buffer_size=600, n_steps=2.5)
    venv.close()


def test_maddpg_builds_an_n_step_buffer_weighs_q_by_its_discounts_and_saves_it(tmp_path):
    from sb3_pmc.maddpg.safe_load import load_maddpg

    venv = make_parallel_vec_env(n_copies=2, env_kwargs={"max_timesteps": 30}, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's "n_steps is ignored" warning must not fire
        model = MADDPG(
            "MlpPolicy", venv, seed=0, n_steps=3, gamma=0.9, learning_starts=20, batch_size=16,
            buffer_size=6_000, policy_kwargs={"net_arch": [16]},
        )  # fmt: skip
    assert (model.replay_buffer.n_steps, model.replay_buffer.gamma) == (3, 0.9)
    model.learn(12 * 40)
    np.random.seed(0)
    data = model.replay_buffer.sample(32)
    assert data.discounts is not None and float(data.discounts.min()) < 0.9**2.5 < float(data.discounts.max())
    targets = model.critic_targets(data)
    one_step = model.critic_targets(data._replace(discounts=None))  # weighs by gamma instead
    bootstrapping = (1 - data.dones[:, 0]) > 0
    th.testing.assert_close(
        (targets - data.rewards)[bootstrapping] / data.discounts[bootstrapping],
        (one_step - data.rewards)[bootstrapping] / 0.9,
    )
    model.save(tmp_path / "nstep.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        for loaded in (
            MADDPG.load(tmp_path / "nstep.zip", env=venv),
            load_maddpg(tmp_path / "nstep.zip", env=venv),
        ):
            assert loaded.n_steps == 3 and loaded.replay_buffer.n_steps == 3
    plain = MADDPG("MlpPolicy", venv, seed=0, buffer_size=600, policy_kwargs={"net_arch": [8]})
    assert plain.replay_buffer.n_steps == 1 and "n_steps" not in plain.replay_buffer_kwargs
    venv.close()


def test_the_yaml_key_n_steps_reaches_the_model_only_when_above_one():
    from sb3_pmc.zoo.config import validate_hyperparams

    block = {"n_timesteps": 10}
    assert validate_hyperparams({**block, "n_steps": "5"})["n_steps"] == 5
    with pytest.raises(ValueError, match="'n_steps'"):
        validate_hyperparams({**block, "n_steps": 0})
