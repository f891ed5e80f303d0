"""``action_rule="unit_disc"``: MADDPG's critics learn on the action Fugitive Escape executes.

The env clips each component to [-1, 1] and scales a vector longer than 1 to norm 1
(``World.step``); the buffer, the TD3 target actions and the actor update must see that action,
not SB3's per-component clip of policy + noise.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from meet_env import MeetEnv
from stable_baselines3.common.noise import NormalActionNoise

from fugitive_escape.world import World
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.zoo.config import resolve, validate_hyperparams

TINY = {"max_timesteps": 30}
STEPS = 25
#: the world's own move, before a test records it
MOVE = World._move_searchers


def _record_the_world(monkeypatch) -> list[dict]:
    """Every ``World.step`` from now on: the actions it got, the velocity it applied (after its
    own rescale), a shallow copy of the world before the move and the positions after it."""
    steps: list[dict] = []
    step, move = World.step, World._move_searchers

    def recording_step(self, actions):
        steps.append({"given": np.array(actions, dtype=np.float64)})
        step(self, actions)

    def recording_move(self, vel):
        # _move_searchers replaces self.positions, never writes into it: a shallow copy keeps
        # the world as it was before the move
        steps[-1].update(vel=vel.copy(), before=copy.copy(self))
        move(self, vel)
        steps[-1]["after"] = self.positions.copy()

    monkeypatch.setattr(World, "step", recording_step)
    monkeypatch.setattr(World, "_move_searchers", recording_move)
    return steps


def _stored_actions(monkeypatch, **kwargs) -> tuple[np.ndarray, list[dict]]:
    """``STEPS`` env steps of a warm-up with wide noise (no update); the stored actions
    ``(STEPS, 6, 2)`` and the world's record of the same steps."""
    venv = make_parallel_vec_env(1, TINY, seed=0)
    steps = _record_the_world(monkeypatch)
    model = MADDPG(
        "MlpPolicy",
        venv,
        learning_starts=10_000,
        buffer_size=600,
        action_noise=NormalActionNoise(np.zeros(2), 0.5 * np.ones(2)),
        policy_kwargs={"net_arch": [8]},
        seed=0,
        **kwargs,
    )
    model.learn(STEPS * model.n_agents)
    venv.close()
    assert len(steps) == STEPS
    return model.replay_buffer.actions[:STEPS].copy(), steps


def test_unit_disc_stores_the_action_the_env_executes_inside_and_outside_the_disc(monkeypatch):
    stored, steps = _stored_actions(monkeypatch, action_rule="unit_disc")
    given = np.stack([s["given"] for s in steps])  # what the VecEnv handed the env: SB3's clip
    norm = np.linalg.norm(given, axis=2)
    outside, inside = norm > 1 + 1e-6, norm < 1 - 1e-6
    assert outside.sum() >= 20 and inside.sum() >= 20  # both kinds, many of each
    # the velocity the env applied is the stored action times the searcher's top speed
    # (zero for a grounded helicopter, whatever its action)
    moved = []
    for k, s in enumerate(steps):
        world = s["before"]
        expected = stored[k] * world.max_speed[:, None]
        expected[world.grounded()] = 0.0
        np.testing.assert_allclose(expected, s["vel"], rtol=0, atol=1e-4)
        # and moving that step's world by the stored action lands where the env did
        replay = copy.copy(world)
        MOVE(replay, expected)
        moved.append(replay.positions - world.positions)
    np.testing.assert_array_equal(
        np.stack(moved), np.stack([s["after"] - s["before"].positions for s in steps])
    )
    # (SB3 hands the env the action unscaled from [-1, 1]: the same up to rounding)
    np.testing.assert_allclose(stored[inside], given[inside], rtol=0, atol=1e-6)
    assert (np.linalg.norm(stored, axis=2) <= 1 + 1e-6).all()
    np.testing.assert_allclose(stored[outside], (given / norm[..., None])[outside], rtol=0, atol=1e-6)

    # the default stores SB3's clip, as before: what the env got, norms above 1 included
    plain, plain_steps = _stored_actions(monkeypatch)
    plain_given = np.stack([s["given"] for s in plain_steps])
    np.testing.assert_allclose(plain, plain_given, rtol=0, atol=1e-6)
    assert (np.linalg.norm(plain, axis=2) > 1 + 1e-3).sum() >= 20


def _meet_model(action_rule: str | None, seed: int = 0) -> tuple[MADDPG, object]:
    """A model on the two-agent MeetEnv with a filled buffer, its target actors pushed to
    full speed along the diagonal (tanh(4) on both components: norm 1.41), and one batch."""
    venv = make_parallel_vec_env(n_copies=2, seed=seed, env_id=MeetEnv)
    model = MADDPG("MlpPolicy", venv, learning_starts=10_000, buffer_size=2_000, batch_size=32,
                   policy_kwargs={"net_arch": [8]}, seed=seed, action_rule=action_rule)  # fmt: skip
    model.learn(40 * venv.num_envs)
    with th.no_grad():
        for actor in (model.actor, model.actor_target):
            actor.mu[-2].bias.fill_(4.0)
    th.manual_seed(seed)
    np.random.seed(seed)
    return model, model.replay_buffer.sample(32)


def test_unit_disc_target_actions_are_executed_actions():
    model, data = _meet_model("unit_disc")
    with th.no_grad():
        raw = model.actor_target.forward_joint(data.next_observations)
        assert (raw.norm(dim=2) > 1.4).all()
        executed = raw / raw.norm(dim=2, keepdim=True)
        q = model.critic_target(data.next_observations, executed)[0]
        expected = data.rewards + (1 - data.dones) * model.gamma * q
        plain_q = model.critic_target(data.next_observations, raw)[0]
    th.testing.assert_close(model.critic_targets(data), expected)
    assert not th.allclose(plain_q, q)  # the rule changes the target on these actions
    model.action_rule = None  # the default: the actor's clip, as before
    th.testing.assert_close(
        model.critic_targets(data), data.rewards + (1 - data.dones) * model.gamma * plain_q
    )


def test_unit_disc_actor_update_scores_the_executed_fresh_action():
    model, data = _meet_model("unit_disc")
    n = data.actions.shape[1]
    with th.no_grad():
        fresh = model.actor.forward_joint(data.observations)
        fresh = fresh / fresh.norm(dim=2, keepdim=True).clamp(min=1.0)
        expected = 0.0
        for i in range(n):  # agent i's fresh action, the others' from the buffer
            joint = data.actions.clone()
            joint[:, i] = fresh[:, i]
            expected -= model.critic(data.observations, joint)[0][:, i].mean().item()
    assert model._actor_step(data) == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_the_rule_is_differentiable_and_the_identity_inside_the_disc():
    from sb3_pmc.common.actions import executed_actions, executed_actions_torch  # new in this change

    # inside the disc; outside it; zero; clipped to (1, 1) first, as the env does
    a = th.tensor([[0.3, -0.4], [0.8, -0.9], [0.0, 0.0], [3.0, 4.0]], requires_grad=True)
    out = executed_actions_torch(a, "unit_disc")
    want = np.array([[0.3, -0.4], [0.8 / 1.45**0.5, -0.9 / 1.45**0.5], [0.0, 0.0], [2**-0.5, 2**-0.5]])
    np.testing.assert_allclose(out.detach().numpy(), want, rtol=1e-6)
    np.testing.assert_allclose(executed_actions(a.detach().numpy(), "unit_disc"), want, rtol=1e-6)
    out.sum().backward()
    assert th.isfinite(a.grad).all()
    np.testing.assert_allclose(a.grad[0].numpy(), [1.0, 1.0])  # inside: the identity
    with pytest.raises(ValueError, match="action_rule must be None or one of unit_disc, got 'disc'"):
        MADDPG("MlpPolicy", make_parallel_vec_env(n_copies=1, seed=0, env_id=MeetEnv), action_rule="disc")


def test_action_rule_is_a_yaml_key_saved_with_the_model(tmp_path):
    venv = make_parallel_vec_env(1, TINY, seed=0)
    block = {"n_timesteps": 10, "action_rule": "unit_disc"}
    resolved = resolve(validate_hyperparams(block), venv.n_agents, venv.layout, 2)
    assert resolved.model_kwargs["action_rule"] == resolved.describe()["action_rule"] == "unit_disc"
    assert (
        "action_rule"
        not in resolve(validate_hyperparams({"n_timesteps": 10}), 6, venv.layout, 2).model_kwargs
    )
    with pytest.raises(ValueError, match="'action_rule': expected one of None, 'unit_disc', got 'disc'"):
        validate_hyperparams({"n_timesteps": 10, "action_rule": "disc"})
    model = MADDPG(env=venv, seed=0, **resolved.model_kwargs | {"buffer_size": 60})
    model.save(tmp_path / "m.zip")
    from sb3_pmc.common.safe_load import load_maddpg

    assert MADDPG.load(tmp_path / "m.zip").action_rule == "unit_disc"
    assert load_maddpg(tmp_path / "m.zip").action_rule == "unit_disc"
    venv.close()
