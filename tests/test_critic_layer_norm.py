"""Layer norm in the critics (``policy_kwargs.critic_layer_norm``): per agent network, in
every Q-network shape, saved and loaded, and off by default."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.maddpg.policies import GroupedLayerNorm, GroupedMLP, SharedTrunkQ

TINY = {"max_timesteps": 30}


def test_grouped_layer_norm_is_one_layer_norm_per_group():
    th.manual_seed(0)
    norm = GroupedLayerNorm(3, 5)
    with th.no_grad():
        norm.weight.normal_()
        norm.bias.normal_()
    x = th.randn(3, 7, 5)
    for g in range(3):
        ref = th.nn.LayerNorm(5)
        with th.no_grad():
            ref.weight.copy_(norm.weight[g, 0])
            ref.bias.copy_(norm.bias[g, 0])
        th.testing.assert_close(norm(x)[g], ref(x[g]))


def test_the_mlps_put_a_norm_after_each_hidden_layer_and_keep_their_shared_paths_exact():
    th.manual_seed(0)
    mlp = GroupedMLP(4, 10, 1, [8, 6], th.nn.ReLU, squash=False, layer_norm=True)
    kinds = [type(m).__name__ for m in mlp]
    assert kinds == [
        "GroupedLinear",
        "GroupedLayerNorm",
        "ReLU",
        "GroupedLinear",
        "GroupedLayerNorm",
        "ReLU",
        "GroupedLinear",
    ]
    x = th.randn(9, 10)
    th.testing.assert_close(mlp.forward_shared(x), mlp(x.expand(4, 9, 10)))
    own = th.randn(4, 9, 3)
    th.testing.assert_close(
        mlp.forward_split(x[:, :7], own),
        mlp(th.cat([x[:, :7].expand(4, 9, 7), own], dim=2)),
        rtol=1e-5,
        atol=1e-6,
    )
    trunk = SharedTrunkQ(4, 7, 3, [8, 6], th.nn.ReLU, layer_norm=True)
    assert [type(m).__name__ for m in trunk.trunk] == ["Linear", "LayerNorm", "ReLU"]
    th.testing.assert_close(trunk.forward_split(x[:, :7], own), th.stack([
        trunk.forward_shared(th.cat([x[:, :7], own[g]], dim=1))[g] for g in range(4)
    ]), rtol=1e-5, atol=1e-6)  # fmt: skip
    plain = GroupedMLP(4, 10, 1, [8, 6], th.nn.ReLU, squash=False)
    assert "GroupedLayerNorm" not in [type(m).__name__ for m in plain]


@pytest.mark.parametrize("trunk", [None, "shared"])
def test_a_model_with_critic_layer_norm_learns_saves_and_loads(tmp_path, trunk):
    from sb3_pmc.maddpg.safe_load import load_maddpg

    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    model = MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=20, batch_size=16, buffer_size=6_000,
        policy_kwargs={"net_arch": [16, 16], "critic_layer_norm": True, "critic_trunk": trunk},
    )  # fmt: skip
    norms = [m for m in model.critic.modules() if isinstance(m, GroupedLayerNorm | th.nn.LayerNorm)]
    assert len(norms) == 2 and model.critic_target.layer_norm
    before = [p.detach().clone() for m in norms for p in m.parameters()]
    model.learn(12 * 40)
    after = [p.detach() for m in norms for p in m.parameters()]
    assert all(not th.equal(p, q) for p, q in zip(after, before, strict=True))  # every norm learns
    model.save(tmp_path / "ln.zip")
    np.random.seed(0)
    data = model.replay_buffer.sample(8)
    for loaded in (MADDPG.load(tmp_path / "ln.zip", env=venv), load_maddpg(tmp_path / "ln.zip", env=venv)):
        assert loaded.critic.layer_norm
        th.testing.assert_close(
            loaded.critic(data.observations, data.actions)[0],
            model.critic(data.observations, data.actions)[0],
        )
    plain = MADDPG("MlpPolicy", venv, seed=0, buffer_size=600, policy_kwargs={"net_arch": [8]})
    assert (
        not plain.critic.layer_norm and "critic_layer_norm" not in plain.policy._get_constructor_parameters()
    )
    venv.close()


def test_the_yaml_key_and_a_bad_value():
    from sb3_pmc.zoo.config import validate_hyperparams

    block = {"n_timesteps": 10}
    assert validate_hyperparams({**block, "policy_kwargs": {"critic_layer_norm": True}})["policy_kwargs"] == {
        "critic_layer_norm": True
    }
    with pytest.raises(ValueError, match=r"policy_kwargs\.critic_layer_norm"):
        validate_hyperparams({**block, "policy_kwargs": {"critic_layer_norm": "maybe"}})
