"""MADDPG's policy: decentralised actors, centralised critics (``MlpPolicy``).

- :class:`MultiAgentActor`: one deterministic actor per agent (or one shared), each seeing
  only its own observation. A row is routed to its agent's actor by the observation's
  ``identity`` field (the env's one-hot), so the policy acts correctly on a whole VecEnv
  batch, on rows in any order, and on one agent's observation alone.
- :class:`CentralCritic`: per agent ``i`` a Q-network ``Q_i(o_1..o_N, a_1..a_N)`` on the
  features of every agent's observation and every agent's action of the same env copy and
  step; ``n_critics = 2`` gives twin critics (MATD3). With ``privileged_dim = P`` each
  critic also reads a ``(P,)`` privileged state of the copy (MADDPG's ``privileged_critic``:
  the evader's true position and velocity, at training time only), appended to the
  observations' part of its input; the actors never read it.

Networks follow the authors' code: actor MLP with tanh output, critic MLP, output layers
initialised in U(-3e-3, 3e-3). Both take SB3 features extractors (``features_extractor_class``
in ``policy_kwargs``), e.g. :class:`sb3_pmc.features.extractors.FilterFeaturesExtractor`.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from sb3_pmc.common.actions import executed_actions_torch

OUTPUT_INIT = 3e-3


class GroupedLinear(nn.Module):
    """``G`` independent linear layers applied in one batched matmul: ``(G, B, in) -> (G, B, out)``.

    One per-agent network per group; initialised like :class:`torch.nn.Linear`.

    :param groups: number of independent layers (agents).
    :param in_features: input size.
    :param out_features: output size.
    """

    def __init__(self, groups: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / in_features**0.5
        self.weight = nn.Parameter(th.empty(groups, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(th.empty(groups, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)

    def forward_shared(self, x: th.Tensor) -> th.Tensor:
        """The same as ``forward(x.expand(G, B, in))`` for one input ``(B, in)`` that every
        group reads (a centralised critic's joint input): one wide matmul instead of G."""
        g, i, o = self.weight.shape
        wide = self.weight.permute(1, 0, 2).reshape(i, g * o)
        return th.addmm(self.bias.reshape(1, g * o), x, wide).view(-1, g, o).transpose(0, 1)


class GroupedLayerNorm(nn.Module):
    """Layer norm over the last axis of ``(G, B, H)``, with its own gain and bias per group
    (one per agent network, as :class:`GroupedLinear` keeps its weights).

    :param groups: number of networks.
    :param features: the normalised width ``H``.
    :param eps: added to the variance, as :class:`torch.nn.LayerNorm`.
    """

    def __init__(self, groups: int, features: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(th.ones(groups, 1, features))
        self.bias = nn.Parameter(th.zeros(groups, 1, features))

    def forward(self, x: th.Tensor) -> th.Tensor:
        y = th.nn.functional.layer_norm(x, x.shape[-1:], eps=self.eps)
        return y * self.weight + self.bias


class GroupedMLP(nn.Sequential):
    """``G`` MLPs of the same shape (one per agent), evaluated together.

    :param groups: number of networks.
    :param in_dim: input size.
    :param out_dim: output size.
    :param net_arch: hidden layer sizes.
    :param activation_fn: hidden activation.
    :param squash: tanh on the output (actors).
    :param layer_norm: a :class:`GroupedLayerNorm` after each hidden layer, before its
        activation (what keeps critics stable at high replay ratios; off: the paper's MLPs).
    """

    def __init__(
        self,
        groups: int,
        in_dim: int,
        out_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        squash: bool,
        layer_norm: bool = False,
    ) -> None:
        layers: list[nn.Module] = []
        d = in_dim
        for h in net_arch:
            layers.append(GroupedLinear(groups, d, h))
            if layer_norm:
                layers.append(GroupedLayerNorm(groups, h))
            layers.append(activation_fn())
            d = h
        last = GroupedLinear(groups, d, out_dim)
        nn.init.uniform_(last.weight, -OUTPUT_INIT, OUTPUT_INIT)
        nn.init.uniform_(last.bias, -OUTPUT_INIT, OUTPUT_INIT)
        layers.append(last)
        if squash:
            layers.append(nn.Tanh())
        super().__init__(*layers)
        self.groups = groups

    def forward_shared(self, x: th.Tensor) -> th.Tensor:
        """``(G, B, out)`` of one input ``(B, in)`` shared by every group."""
        first, *rest = self
        y = first.forward_shared(x)
        for layer in rest:
            y = layer(y)
        return y

    def forward_split(self, shared: th.Tensor, own: th.Tensor) -> th.Tensor:
        """The same as ``forward(cat([shared.expand(G, B, S), own], dim=2))`` for an input whose
        first ``S`` columns ``shared (B, S)`` every group reads and whose last ones
        ``own (G, B, O)`` differ per group, without building the ``(G, B, S + O)`` input: the
        first layer is linear, so its shared part is one wide matmul (and gets no gradient
        when ``shared`` needs none) and only the ``O`` columns go through a batched one.
        """
        first, *rest = self
        g, _, o = first.weight.shape
        s = shared.shape[1]
        w_shared = first.weight[:, :s, :].permute(1, 0, 2).reshape(s, g * o)
        y = (shared @ w_shared).view(-1, g, o).transpose(0, 1)  # (G, B, o)
        y = th.baddbmm(first.bias + y, own, first.weight[:, s:, :])
        for layer in rest:
            y = layer(y)
        return y

    def clip_grad_norm_(self, max_norm: float) -> None:
        """Clip the gradient of each group's network to ``max_norm`` separately."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if not grads:
            return
        sq = sum(g.pow(2).flatten(1).sum(dim=1) for g in grads)
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))


class SharedTrunkQ(nn.Module):
    """Every agent's Q on one observation trunk: ``Q_i(s, a) = head_i([trunk(s), a])``.

    A departure from the paper's critics (``critic_trunk="shared"``): the first layer reads
    only the observations' features and is one network for every agent, so it runs once per
    sample instead of once per agent, and the joint action enters at the second layer, as in
    DDPG's critic (Lillicrap et al. 2015). Each agent keeps its own head (the remaining
    layers). The first layer is the widest matmul of an update (it reads every agent's
    features); with the action after it, the actor update's ``A`` action variants share one
    trunk pass too. It has :class:`GroupedMLP`'s ``forward_shared`` / ``forward_split`` /
    ``clip_grad_norm_`` interface.

    :param groups: agents (heads).
    :param obs_dim: width of the observation part of the critic input.
    :param act_dim: width of the joint action.
    :param net_arch: hidden sizes, at least two: the trunk's, then the heads'.
    :param activation_fn: hidden activation.
    :param layer_norm: layer norm after each hidden layer, trunk and heads (see :class:`GroupedMLP`).
    """

    def __init__(
        self,
        groups: int,
        obs_dim: int,
        act_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        layer_norm: bool = False,
    ) -> None:
        if len(net_arch) < 2:
            raise ValueError(f"critic_trunk='shared' needs at least two critic layers (qf), got {net_arch}")
        super().__init__()
        self.obs_dim, self.groups = obs_dim, groups
        norm = [nn.LayerNorm(net_arch[0])] if layer_norm else []
        self.trunk = nn.Sequential(nn.Linear(obs_dim, net_arch[0]), *norm, activation_fn())
        self.heads = GroupedMLP(
            groups, net_arch[0] + act_dim, 1, net_arch[1:], activation_fn, squash=False, layer_norm=layer_norm
        )

    def forward_shared(self, x: th.Tensor) -> th.Tensor:
        """``(G, B, 1)`` of ``x = [observation features, joint action] (B, obs + act)``."""
        trunk = self.trunk(x[:, : self.obs_dim])
        return self.heads.forward_shared(th.cat([trunk, x[:, self.obs_dim :]], dim=1))

    def forward_split(self, shared: th.Tensor, own: th.Tensor) -> th.Tensor:
        """``(G, B, 1)``: head ``g`` on the trunk of ``shared (B, obs)`` and its own joint
        action ``own[g] (B, act)``; the trunk runs once for every group."""
        return self.heads.forward_split(self.trunk(shared), own)

    def clip_grad_norm_(self, max_norm: float) -> None:
        """Clip each agent's head to ``max_norm`` separately, and the shared trunk on its own."""
        self.heads.clip_grad_norm_(max_norm)
        trunk = [q for q in self.trunk.parameters() if q.grad is not None]
        if trunk:
            th.nn.utils.clip_grad_norm_(trunk, max_norm)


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
    :param residual_scale: residual actors only: beta, the network's output (in [-1, 1]) is
        scaled by it before it is added to the prior (1: the residual may reach any action).
    :param residual_squash: residual actors only: how prior + residual becomes an action,
        one of :data:`RESIDUAL_SQUASHES`: ``"clip"`` (per component, the default), ``"disc"``
        (scaled into the unit disc as the env executes it, differentiably: outside the disc
        only the direction has a gradient) or ``"disc_st"`` (the same action, with a
        straight-through gradient, so the critic can also shorten an action outside the disc).
    :param residual_per_agent: residual actors only: ``"equal"`` (every agent's residual
        bounded by ``residual_scale`` in action units) or ``"speed"`` (agent i's by
        ``residual_scale x min_speed / max_speed_i``: the same bound in cells per step, so the
        helicopter, 127 cells a step at action 1, is not pushed 6x further than a party; the
        speeds are the extractor's ``agent_speeds``).

    An extractor that appends a scripted prior action to its features (a
    :class:`~sb3_pmc.features.extractors.FilterFeaturesExtractor` with ``prior_action``) makes the
    actors residual: action = squash(prior + beta x network output), by default
    clip(prior + network output, -1, 1). The output layer starts near 0, so an untrained team
    acts as the prior's scripted team; with beta < 1 no residual can take an action further
    than beta x sqrt(2) from its prior action (the learning issue's bounded residual; the disc
    squashes keep that, since the disc is convex and holds the prior). The actors' output
    is the policy's action as SB3 takes it; with MADDPG's ``action_rule`` the critics see it as
    the env executes it (:mod:`sb3_pmc.common.actions`).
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
        residual_scale: float = 1.0,
        residual_squash: str = "clip",
        residual_per_agent: str = "equal",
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
        self.mu = GroupedMLP(
            1 if share_parameters else n_agents, features_dim, action_dim, net_arch, activation_fn, True
        )
        self.residual = getattr(features_extractor, "prior_action", None) is not None
        if self.residual and features_extractor.prior_action_dim != action_dim:
            raise ValueError(
                f"the extractor's prior action has {features_extractor.prior_action_dim} numbers, "
                f"the action {action_dim}"
            )
        self.residual_scale, self.residual_squash = check_residual(
            residual_scale, residual_squash, self.residual
        )
        if residual_per_agent not in RESIDUAL_PER_AGENT:
            raise ValueError(
                f"residual_per_agent must be one of {', '.join(RESIDUAL_PER_AGENT)}, got {residual_per_agent!r}"
            )
        self.residual_per_agent = residual_per_agent
        #: each agent's residual bound over residual_scale, identity order (None: 1 for all)
        agent_residual = None
        if residual_per_agent == "speed":
            speeds = getattr(features_extractor, "agent_speeds", None) if self.residual else None
            if speeds is None or len(speeds) != n_agents:
                raise ValueError(
                    "residual_per_agent='speed' needs residual actors whose extractor has every "
                    f"agent's top speed (agent_speeds, {n_agents} values), got {speeds!r}"
                )
            speeds_t = th.as_tensor(speeds, dtype=th.float32)
            agent_residual = speeds_t.min() / speeds_t
        self.register_buffer("_agent_residual", agent_residual, persistent=False)  # None: a buffer slot

    def with_prior(
        self, actions: th.Tensor, features: th.Tensor, agent_ids: th.Tensor | None = None
    ) -> th.Tensor:
        """``squash(prior + residual_scale x actions)`` for residual actors (by default
        ``clip(prior + actions, -1, 1)``), else ``actions`` as they are.

        :param actions: the networks' outputs: rows ``(B, d)`` with ``agent_ids``, or joint
            ``(B, A, d)`` (slot k = agent k) without.
        :param features: their features, the same leading shape.
        :param agent_ids: ``(B,)`` agent of each row (rows only).
        """
        if not self.residual:
            return actions
        if self._agent_residual is not None:
            per_agent = self._agent_residual[agent_ids] if agent_ids is not None else self._agent_residual
            actions = actions * (self.residual_scale * per_agent).unsqueeze(-1)
        elif self.residual_scale != 1.0:
            actions = actions * self.residual_scale
        summed = actions + self.features_extractor.prior_actions(features)
        if self.residual_squash == "clip":
            return summed.clamp(-1.0, 1.0)
        on_disc = executed_actions_torch(summed, "unit_disc")
        if self.residual_squash == "disc":
            return on_disc
        return summed + (on_disc - summed).detach()  # disc_st: the disc's action, identity gradient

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
        data.update(non_default_residual(self.residual_scale, self.residual_squash, self.residual_per_agent))
        return data

    def agent_ids(self, obs: th.Tensor) -> th.Tensor:
        """``(B,)`` agent index of each row, from its identity one-hot."""
        return obs[:, self.identity[0] : self.identity[1]].argmax(dim=1)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """Actions ``(B, act_dim)`` for rows of any agents, each by its own actor."""
        features = self.extract_features(obs, self.features_extractor)
        b, ids = features.shape[0], self.agent_ids(obs)
        if self.share_parameters:
            return self.with_prior(self.mu(features.unsqueeze(0))[0], features, ids)
        every = self.mu(features.unsqueeze(0).expand(self.n_agents, b, -1))  # (A, B, d): all actors
        return self.with_prior(every[ids, th.arange(b, device=features.device)], features, ids)

    def forward_joint(self, obs: th.Tensor) -> th.Tensor:
        """Actions ``(B, A, act_dim)`` for joint observations ``(B, A, D)`` (slot k = agent k)."""
        return self.actions_from_features(joint_features(self.features_extractor, obs))

    def actions_from_features(self, features: th.Tensor) -> th.Tensor:
        """Actions ``(B, A, act_dim)`` from joint features ``(B, A, F)``."""
        return self.with_prior(self.outputs_from_features(features), features)

    def outputs_from_features(self, features: th.Tensor) -> th.Tensor:
        """The networks' outputs ``(B, A, act_dim)`` for joint features ``(B, A, F)``: the
        actions, or with a prior action (:attr:`residual`) what is added to it."""
        b, a, f = features.shape
        if self.share_parameters:
            return self.mu(features.reshape(1, b * a, f)).view(b, a, -1)
        return self.mu(features.transpose(0, 1)).transpose(0, 1)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self(observation)


#: how a residual actor turns prior + residual into an action (``residual_squash``)
RESIDUAL_SQUASHES = ("clip", "disc", "disc_st")
#: how the residual's bound differs between agents (``residual_per_agent``)
RESIDUAL_PER_AGENT = ("equal", "speed")


def non_default_residual(scale: float, squash: str, per_agent: str) -> dict[str, Any]:
    """The residual options that differ from their defaults, as constructor kwargs: what a
    saved actor or policy records (old ones, without them, save and load exactly as before).

    :param scale: ``residual_scale``.
    :param squash: ``residual_squash``.
    :param per_agent: ``residual_per_agent``.
    """
    out: dict[str, Any] = {}
    if (scale, squash) != (1.0, "clip"):
        out.update(residual_scale=scale, residual_squash=squash)
    if per_agent != "equal":
        out["residual_per_agent"] = per_agent
    return out


def check_residual(scale: float, squash: str, residual: bool) -> tuple[float, str]:
    """``(scale, squash)`` checked: ``0 < scale <= 2``, ``squash`` one of
    :data:`RESIDUAL_SQUASHES`, and either set away from its default only for residual actors.

    :param scale: ``residual_scale``.
    :param squash: ``residual_squash``.
    :param residual: whether the actors have a prior action.
    :raises ValueError: naming the argument that is wrong.
    """
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not 0.0 < scale <= 2.0:
        raise ValueError(f"residual_scale must be a number in (0, 2], got {scale!r}")
    if squash not in RESIDUAL_SQUASHES:
        raise ValueError(f"residual_squash must be one of {', '.join(RESIDUAL_SQUASHES)}, got {squash!r}")
    if not residual and (scale, squash) != (1.0, "clip"):
        raise ValueError(
            "residual_scale and residual_squash shape a residual actor's action; these actors have "
            "no prior action (give the features extractor prior_action, or leave them at 1 and clip)"
        )
    return float(scale), squash


def joint_features(extractor: BaseFeaturesExtractor, obs: th.Tensor) -> th.Tensor:
    """``(B, A, F)`` features of joint observations ``(B, A, D)``: the extractor's own
    ``forward_joint`` where it has one (it may share work across the agents of a copy),
    else its ``forward`` on every row."""
    if hasattr(extractor, "forward_joint"):
        return extractor.forward_joint(obs)
    b, a, d = obs.shape
    return extractor(obs.reshape(b * a, d)).view(b, a, -1)


#: what a centralised critic reads: every agent's features side by side (the paper's), or
#: the extractor's compact joint input (each shared field once; ``critic_input``)
CRITIC_INPUTS = ("concat", "compact")
#: how each agent's Q-network is built: its own MLP on the whole input (the paper's), or
#: heads on one observation trunk shared by every agent (:class:`SharedTrunkQ`)
CRITIC_TRUNKS = (None, "shared")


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
    :param critic_input: ``"concat"``: every agent's features side by side (``A * F``, the
        paper's); ``"compact"``: the extractor's ``critic_input`` (each shared field once,
        far narrower: see :meth:`sb3_pmc.features.extractors.FilterFeaturesExtractor.critic_input`).
    :param critic_trunk: ``None``: each agent's Q-network an MLP of its own on the whole input
        (the paper's); ``"shared"``: the first layer one trunk on the observations for every
        agent, the joint action and a head per agent after it (:class:`SharedTrunkQ`, a
        departure that makes an update cheaper).
    :param privileged_dim: width of a privileged state appended to the observations' part
        of the input (after the concat or compact features, so also into the shared trunk);
        every call then needs it (``privileged``). 0: none, the paper's critics.
    :param layer_norm: layer norm after each hidden layer of every Q-network (a departure
        for high replay ratios; see :class:`GroupedMLP`). False: the paper's critics.
    :raises ValueError: ``"compact"`` with an extractor that has no ``critic_input``; a
        ``critic_trunk`` with ``share_parameters``.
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
        critic_input: str = "concat",
        critic_trunk: str | None = None,
        privileged_dim: int = 0,
        layer_norm: bool = False,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        if not isinstance(layer_norm, bool):
            raise ValueError(f"critic_layer_norm must be true or false, got {layer_norm!r}")
        self.layer_norm = layer_norm
        if isinstance(privileged_dim, bool) or not isinstance(privileged_dim, int) or privileged_dim < 0:
            raise ValueError(f"privileged_dim must be an int >= 0, got {privileged_dim!r}")
        self.privileged_dim = privileged_dim
        if critic_trunk not in CRITIC_TRUNKS:
            raise ValueError(f"critic_trunk must be None or 'shared', got {critic_trunk!r}")
        if critic_trunk is not None and share_parameters:
            raise ValueError(
                "critic_trunk='shared' gives every agent its own head; it does not combine with share_parameters"
            )
        self.critic_trunk = critic_trunk
        if critic_input not in CRITIC_INPUTS:
            raise ValueError(f"critic_input must be one of {', '.join(CRITIC_INPUTS)}, got {critic_input!r}")
        if critic_input == "compact" and not hasattr(features_extractor, "critic_input"):
            raise ValueError(
                f"critic_input='compact' needs a features extractor with critic_input(); "
                f"{type(features_extractor).__name__} has none (use FilterFeaturesExtractor or 'concat')"
            )
        self.n_agents, self.n_critics, self.share_parameters = n_agents, n_critics, share_parameters
        self.share_features_extractor = share_features_extractor
        self.critic_input = critic_input
        self.action_dim = get_action_dim(action_space)
        obs_dim = (
            features_extractor.critic_input_dim(n_agents)
            if critic_input == "compact"
            else n_agents * features_dim
        ) + privileged_dim
        in_dim = obs_dim + n_agents * self.action_dim + (n_agents if share_parameters else 0)
        groups = 1 if share_parameters else n_agents
        if critic_trunk == "shared":
            self.q_networks = nn.ModuleList(
                SharedTrunkQ(groups, obs_dim, n_agents * self.action_dim, net_arch, activation_fn, layer_norm)
                for _ in range(n_critics)
            )
        else:
            self.q_networks = nn.ModuleList(
                GroupedMLP(groups, in_dim, 1, net_arch, activation_fn, squash=False, layer_norm=layer_norm)
                for _ in range(n_critics)
            )
        self.register_buffer("_agent_onehot", th.eye(n_agents), persistent=False)

    def features(self, obs: th.Tensor, privileged: th.Tensor | None = None) -> th.Tensor:
        """``(B, C)`` critic input of joint ``obs (B, A, D)``: every agent's features side by
        side (``C = A * F``) or the compact input (``critic_input="compact"``), then the
        ``privileged (B, P)`` state when the critic has one (:meth:`with_privileged`)."""
        if self.critic_input == "compact":
            with th.set_grad_enabled(not self.share_features_extractor):
                x = self.features_extractor.critic_input(obs)
            return self.with_privileged(x, privileged)
        return self.joint_features(obs, privileged)[1]

    def joint_features(
        self, obs: th.Tensor, privileged: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """``(every agent's features (B, A, F), critic input (B, C))`` of joint ``obs (B, A, D)``
        (and ``privileged``, as :meth:`features`); with a shared extractor the first are also
        the actors' features, so one call serves the critic and the actor update."""
        with th.set_grad_enabled(not self.share_features_extractor):
            f = joint_features(self.features_extractor, obs)
            x = self.features_extractor.critic_input(obs) if self.critic_input == "compact" else None
        if x is None:
            x = f.reshape(f.shape[0], -1)
        return f, self.with_privileged(x, privileged)

    def with_privileged(self, features: th.Tensor, privileged: th.Tensor | None) -> th.Tensor:
        """``features (B, C')`` with the privileged state ``(B, P)`` appended (``P`` =
        ``privileged_dim``), or as they are for a critic without one.

        :raises ValueError: a privileged critic given none (or of another width), or a plain
            critic given one.
        """
        if not self.privileged_dim:
            if privileged is not None:
                raise ValueError(
                    "this critic reads no privileged state (privileged_dim=0); pass privileged=None"
                )
            return features
        if privileged is None or privileged.shape != (features.shape[0], self.privileged_dim):
            got = None if privileged is None else tuple(privileged.shape)
            raise ValueError(
                f"this critic reads a privileged state (B, {self.privileged_dim}) with the observations "
                f"(MADDPG's privileged_critic: the buffer's privileged / next_privileged), got {got}"
            )
        return th.cat([features, privileged.to(features.dtype)], dim=1)

    def q_from_features(self, features: th.Tensor, actions: th.Tensor, critic: int = 0) -> th.Tensor:
        """``(B, A)``: critic ``critic``'s Q of every agent for joint ``actions (B, A, d)``."""
        x = th.cat([features, actions.reshape(actions.shape[0], -1)], dim=1)
        if not self.share_parameters:  # one wide first layer for the input every agent reads
            return self.q_networks[critic].forward_shared(x).squeeze(-1).T
        return self._q(x.unsqueeze(0).expand(self.n_agents, -1, -1), critic)

    def q_own(self, features: th.Tensor, joint: th.Tensor, critic: int = 0) -> th.Tensor:
        """``(B, A)``: ``Q_i`` of agent ``i`` on its own action variant ``joint[i] (B, A, d)``.

        :param features: ``(B, C)`` critic input (:meth:`features`).
        :param joint: ``(A, B, A, d)``, variant ``i`` for agent ``i``.
        """
        a, b = joint.shape[:2]
        if not self.share_parameters:  # the features once, not once per agent (forward_split)
            return self.q_networks[critic].forward_split(features, joint.reshape(a, b, -1)).squeeze(-1).T
        x = th.cat([features.unsqueeze(0).expand(a, -1, -1), joint.reshape(a, b, -1)], dim=2)
        return self._q(x, critic)

    def _q(self, x: th.Tensor, critic: int) -> th.Tensor:
        # x: (A, B, in), row block i is what agent i's critic sees
        net = self.q_networks[critic]
        if self.share_parameters:
            a, b = x.shape[:2]
            tagged = th.cat([x, self._agent_onehot[:, None, :].expand(a, b, a)], dim=2)
            return net(tagged.reshape(1, a * b, -1)).view(a, b).T
        return net(x).squeeze(-1).T

    def forward(
        self, obs: th.Tensor, actions: th.Tensor, privileged: th.Tensor | None = None
    ) -> tuple[th.Tensor, ...]:
        """Every critic's ``(B, A)`` Q-values of joint ``obs (B, A, D)``, ``actions (B, A, d)``
        (and the ``privileged (B, P)`` state of a privileged critic)."""
        features = self.features(obs, privileged)
        return tuple(self.q_from_features(features, actions, k) for k in range(self.n_critics))

    def q1_forward(
        self, obs: th.Tensor, actions: th.Tensor, privileged: th.Tensor | None = None
    ) -> th.Tensor:
        """The first critic's ``(B, A)`` Q-values (used by the actor update)."""
        return self.q_from_features(self.features(obs, privileged), actions, 0)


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
    :param share_features_extractor: share the extractor between actor and critic (default:
        yes, unlike TD3: our extractors have no trainable parameters, so the features of a
        batch are computed once and the frozen filter is stored twice instead of four times).
    :param n_agents: agents per env copy (set by :class:`MADDPG` from the env).
    :param layout: legacy: models saved before ``identity`` was set from the env's
        ``identity_field`` carry the Fugitive Escape layout's ``to_dict()`` here; only its
        identity field is read. New models leave it ``None``.
    :param share_parameters: one actor (and one critic per twin) for all agents.
    :param identity: ``(start, stop)`` of the one-hot agent identity in the observation (set
        by :class:`MADDPG` from the env's ``identity_field``).
    :param critic_input: ``"concat"`` (every agent's features, the paper's critic input) or
        ``"compact"`` (each shared field once; see :class:`CentralCritic`).
    :param critic_trunk: ``None`` (the paper's per-agent critics) or ``"shared"`` (one
        observation trunk, a head per agent; see :class:`SharedTrunkQ`).
    :param privileged_dim: width of the privileged state the critics read besides the
        observations (set by :class:`MADDPG` from ``privileged_critic``; 0: none). The
        actors, ``predict`` and evaluation never read it.
    :param residual_scale: residual actors only: beta, the residual's bound (see
        :class:`MultiAgentActor`; 1: today's unbounded residual).
    :param residual_squash: residual actors only: ``"clip"``, ``"disc"`` or ``"disc_st"`` (see
        :class:`MultiAgentActor`).
    :param critic_layer_norm: layer norm in the critics' hidden layers (see
        :class:`CentralCritic`; off: the paper's critics).
    :param residual_per_agent: residual actors only: ``"equal"`` or ``"speed"`` (see
        :class:`MultiAgentActor`).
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
        share_features_extractor: bool = True,
        n_agents: int | None = None,
        layout: dict | None = None,
        share_parameters: bool = False,
        identity: tuple[int, int] | None = None,
        critic_input: str = "concat",
        critic_trunk: str | None = None,
        privileged_dim: int = 0,
        residual_scale: float = 1.0,
        residual_squash: str = "clip",
        critic_layer_norm: bool = False,
        residual_per_agent: str = "equal",
    ):
        self.residual_scale, self.residual_squash = residual_scale, residual_squash
        self.residual_per_agent = residual_per_agent
        self.critic_layer_norm = critic_layer_norm
        if critic_input not in CRITIC_INPUTS:
            raise ValueError(f"critic_input must be one of {', '.join(CRITIC_INPUTS)}, got {critic_input!r}")
        if critic_trunk not in CRITIC_TRUNKS:
            raise ValueError(f"critic_trunk must be None or 'shared', got {critic_trunk!r}")
        self.critic_input, self.critic_trunk = critic_input, critic_trunk
        self.privileged_dim = privileged_dim
        if n_agents is None or (layout is None and identity is None):
            raise ValueError("MADDPGPolicy needs n_agents and identity (MADDPG sets them from the env)")
        self.n_agents, self.share_parameters = n_agents, share_parameters
        if identity is None:
            identity = _legacy_identity(layout)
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
            share_parameters=self.share_parameters,
            identity=self.identity,
            critic_input=self.critic_input,
            critic_trunk=self.critic_trunk,
        )
        if self.privileged_dim:  # only when on: a plain policy saves exactly what it did
            data["privileged_dim"] = self.privileged_dim
        data.update(non_default_residual(self.residual_scale, self.residual_squash, self.residual_per_agent))
        if self.critic_layer_norm:  # likewise
            data["critic_layer_norm"] = True
        return data

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> MultiAgentActor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return MultiAgentActor(
            n_agents=self.n_agents,
            identity=self.identity,
            share_parameters=self.share_parameters,
            residual_scale=self.residual_scale,
            residual_squash=self.residual_squash,
            residual_per_agent=self.residual_per_agent,
            **kwargs,
        ).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> CentralCritic:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return CentralCritic(
            n_agents=self.n_agents,
            share_parameters=self.share_parameters,
            critic_input=self.critic_input,
            critic_trunk=self.critic_trunk,
            privileged_dim=self.privileged_dim,
            layer_norm=self.critic_layer_norm,
            **kwargs,
        ).to(self.device)


def _legacy_identity(layout: dict) -> tuple[int, int]:
    """The identity field of a saved layout dict (``{"fields": {"identity": [start, size]}}``)."""
    try:
        start, size = layout["fields"]["identity"]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"the saved policy's layout has no identity field: {layout!r}") from None
    return (int(start), int(start) + int(size))


MlpPolicy = MADDPGPolicy
