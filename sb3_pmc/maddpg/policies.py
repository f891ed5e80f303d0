"""MADDPG's policy: decentralised actors, centralised critics (``MlpPolicy``).

- :class:`MultiAgentActor`: one deterministic actor per agent (or one shared), each seeing
  only its own observation. A row is routed to its agent's actor by the observation's
  ``identity`` field (the env's one-hot), so the policy acts correctly on a whole VecEnv
  batch, on rows in any order, and on one agent's observation alone.
- :class:`CentralCritic`: per agent ``i`` a Q-network ``Q_i(o_1..o_N, a_1..a_N)`` on the
  features of every agent's observation and every agent's action of the same env copy and
  step; ``n_critics = 2`` gives twin critics (MATD3).

Networks follow the authors' code: actor MLP with tanh output, critic MLP, output layers
initialised in U(-3e-3, 3e-3). Both take SB3 features extractors (``features_extractor_class``
in ``policy_kwargs``), e.g. :class:`sb3_pmc.extractor.FilterFeaturesExtractor`.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from fugitive_escape.observation import ObservationLayout

OUTPUT_INIT = 3e-3


def _mlp(
    in_dim: int, out_dim: int, net_arch: list[int], activation_fn: type[nn.Module], squash: bool
) -> nn.Sequential:
    net = nn.Sequential(*create_mlp(in_dim, out_dim, net_arch, activation_fn, squash_output=squash))
    last = [m for m in net if isinstance(m, nn.Linear)][-1]
    nn.init.uniform_(last.weight, -OUTPUT_INIT, OUTPUT_INIT)
    nn.init.uniform_(last.bias, -OUTPUT_INIT, OUTPUT_INIT)
    return net


class MultiAgentActor(BasePolicy):
    """Decentralised deterministic actors.

    :param observation_space: one agent's observation space.
    :param action_space: one agent's action space ([-1, 1]^d).
    :param net_arch: hidden layer sizes.
    :param features_extractor: the (per-row) features extractor.
    :param features_dim: its output size.
    :param n_agents: agents per env copy.
    :param identity: ``(start, stop)`` of the observation's one-hot agent identity.
    :param share_parameters: one actor network for every agent.
    :param activation_fn: hidden activation.
    :param normalize_images: SB3's flag (unused for flat observations).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        n_agents: int,
        identity: tuple[int, int],
        share_parameters: bool = False,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
            squash_output=True,
        )
        self.net_arch, self.features_dim, self.activation_fn = net_arch, features_dim, activation_fn
        self.n_agents, self.identity, self.share_parameters = n_agents, tuple(identity), share_parameters
        action_dim = get_action_dim(action_space)
        self.action_dim = action_dim
        self.mu = nn.ModuleList(
            _mlp(features_dim, action_dim, net_arch, activation_fn, squash=True)
            for _ in range(1 if share_parameters else n_agents)
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            features_dim=self.features_dim,
            activation_fn=self.activation_fn,
            features_extractor=self.features_extractor,
            n_agents=self.n_agents,
            identity=self.identity,
            share_parameters=self.share_parameters,
        )
        return data

    def agent_ids(self, obs: th.Tensor) -> th.Tensor:
        """``(B,)`` agent index of each row, from its identity one-hot."""
        return obs[:, self.identity[0] : self.identity[1]].argmax(dim=1)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """Actions ``(B, act_dim)`` for rows of any agents, each by its own actor."""
        features = self.extract_features(obs, self.features_extractor)
        if self.share_parameters:
            return self.mu[0](features)
        ids = self.agent_ids(obs)
        out = features.new_zeros((features.shape[0], self.action_dim))
        for k, net in enumerate(self.mu):
            rows = ids == k
            if rows.any():
                out[rows] = net(features[rows])
        return out

    def forward_joint(self, obs: th.Tensor) -> th.Tensor:
        """Actions ``(B, A, act_dim)`` for joint observations ``(B, A, D)`` (slot k = agent k)."""
        b, a, d = obs.shape
        features = self.extract_features(obs.reshape(b * a, d), self.features_extractor).view(b, a, -1)
        if self.share_parameters:
            return self.mu[0](features)
        return th.stack([net(features[:, k]) for k, net in enumerate(self.mu)], dim=1)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self(observation)


class CentralCritic(BaseModel):
    """Centralised critics: ``Q_i`` of every agent on the joint observation and action.

    :param observation_space: one agent's observation space.
    :param action_space: one agent's action space.
    :param net_arch: hidden layer sizes.
    :param features_extractor: the (per-row) features extractor.
    :param features_dim: its output size.
    :param n_agents: agents per env copy.
    :param n_critics: critics per agent (2: twin critics, as MATD3).
    :param share_parameters: one network per critic for all agents, told the agent by a one-hot.
    :param activation_fn: hidden activation.
    :param normalize_images: SB3's flag.
    :param share_features_extractor: the extractor is the actor's (then no gradient from here).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        n_agents: int,
        n_critics: int = 1,
        share_parameters: bool = False,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        share_features_extractor: bool = False,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        self.n_agents, self.n_critics, self.share_parameters = n_agents, n_critics, share_parameters
        self.share_features_extractor = share_features_extractor
        self.action_dim = get_action_dim(action_space)
        in_dim = n_agents * (features_dim + self.action_dim) + (n_agents if share_parameters else 0)
        per_critic = 1 if share_parameters else n_agents
        self.q_networks = nn.ModuleList(
            nn.ModuleList(_mlp(in_dim, 1, net_arch, activation_fn, squash=False) for _ in range(per_critic))
            for _ in range(n_critics)
        )
        self.register_buffer("_agent_onehot", th.eye(n_agents), persistent=False)

    def features(self, obs: th.Tensor) -> th.Tensor:
        """``(B, A * F)`` features of every agent's observation of joint ``obs (B, A, D)``."""
        b, a, d = obs.shape
        with th.set_grad_enabled(not self.share_features_extractor):
            f = self.extract_features(obs.reshape(b * a, d), self.features_extractor)
        return f.reshape(b, -1)

    def q_from_features(self, features: th.Tensor, actions: th.Tensor, critic: int = 0) -> th.Tensor:
        """``(B, A)``: critic ``critic``'s Q of every agent."""
        x = th.cat([features, actions.reshape(actions.shape[0], -1)], dim=1)
        nets = self.q_networks[critic]
        if self.share_parameters:
            b, a = x.shape[0], self.n_agents
            tagged = th.cat([x.unsqueeze(1).expand(b, a, -1), self._agent_onehot.expand(b, a, a)], dim=2)
            return nets[0](tagged).squeeze(-1)
        return th.cat([net(x) for net in nets], dim=1)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """Every critic's ``(B, A)`` Q-values of joint ``obs (B, A, D)``, ``actions (B, A, d)``."""
        features = self.features(obs)
        return tuple(self.q_from_features(features, actions, k) for k in range(self.n_critics))

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The first critic's ``(B, A)`` Q-values (used by the actor update)."""
        return self.q_from_features(self.features(obs), actions, 0)


class MADDPGPolicy(TD3Policy):
    """TD3's policy with decentralised actors and centralised critics.

    :param observation_space: one agent's observation space.
    :param action_space: one agent's action space.
    :param lr_schedule: learning rate schedule.
    :param net_arch: hidden sizes, a list for both or ``dict(pi=[...], qf=[...])``; default
        the authors' actor [256, 256] and critic [256, 256, 256].
    :param activation_fn: hidden activation.
    :param features_extractor_class: SB3 features extractor applied to each agent's row.
    :param features_extractor_kwargs: its keyword arguments.
    :param normalize_images: SB3's flag.
    :param optimizer_class: optimizer (Adam).
    :param optimizer_kwargs: its keyword arguments.
    :param n_critics: critics per agent (1: MADDPG; 2: MATD3's twin critics).
    :param share_features_extractor: share the extractor between actor and critic.
    :param n_agents: agents per env copy (set by :class:`MADDPG` from the env).
    :param layout: the env's observation layout (``ObservationLayout.to_dict()``), for the
        agent identity field; set by :class:`MADDPG` from the env.
    :param share_parameters: one actor (and one critic per twin) for all agents.
    :param identity: ``(start, stop)`` of the one-hot agent identity in the observation, for
        envs without an :class:`ObservationLayout` (else read from ``layout``).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 1,
        share_features_extractor: bool = False,
        n_agents: int | None = None,
        layout: dict | None = None,
        share_parameters: bool = False,
        identity: tuple[int, int] | None = None,
    ):
        if n_agents is None or (layout is None and identity is None):
            raise ValueError(
                "MADDPGPolicy needs n_agents and a layout or identity (MADDPG sets them from the env)"
            )
        self.n_agents, self.layout, self.share_parameters = n_agents, layout, share_parameters
        if identity is None:
            field = ObservationLayout.from_dict(layout)["identity"]
            identity = (field.start, field.stop)
        if identity[1] - identity[0] != n_agents:
            raise ValueError(f"the identity field {identity} must be a one-hot over the {n_agents} agents")
        self.identity = (int(identity[0]), int(identity[1]))
        if net_arch is None:
            net_arch = {"pi": [256, 256], "qf": [256, 256, 256]}
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_agents=self.n_agents,
            layout=self.layout,
            share_parameters=self.share_parameters,
            identity=self.identity,
        )
        return data

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> MultiAgentActor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return MultiAgentActor(
            n_agents=self.n_agents, identity=self.identity, share_parameters=self.share_parameters, **kwargs
        ).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> CentralCritic:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return CentralCritic(n_agents=self.n_agents, share_parameters=self.share_parameters, **kwargs).to(
            self.device
        )


MlpPolicy = MADDPGPolicy
