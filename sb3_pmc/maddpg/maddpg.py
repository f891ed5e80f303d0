"""MADDPG (Lowe et al. 2017) as a subclass of SB3's TD3, the way ``ddpg/ddpg.py`` is.

Centralised training, decentralised execution on the agents-as-envs VecEnv of
:func:`sb3_pmc.common.vec_env.make_parallel_vec_env` (rows copy-major, agent-minor): each agent's actor sees
its own observation; each agent's critic sees every agent's observation and action of the
same env copy and step (:class:`~sb3_pmc.maddpg.buffers.JointReplayBuffer`) and is trained
on that agent's own reward. Time-limit truncations bootstrap, terminations do not.

Defaults reproduce MADDPG: one critic per agent, no target policy smoothing, no actor delay,
gradient-norm clipping 0.5. TD3's twin critics (``policy_kwargs=dict(n_critics=2)``),
target noise (``target_policy_noise``) and policy delay (``policy_delay``) give MATD3.

Exploration noise is SB3's ``action_noise``, one row per VecEnv row: SB3 copies a one-row
noise per row; :class:`~sb3_pmc.maddpg.noise.PerAgentActionNoise` (with the authors'
:class:`~sb3_pmc.maddpg.noise.DiscreteOUActionNoise`, or per-agent multipliers) is already
one. ``replay_buffer_kwargs=dict(normalize_rewards=True)`` trains the critics on per-agent
z-normalised rewards, as the authors' buffer does.

**The executed action** (``action_rule``, off by default): SB3 stores the per-component clip
of policy + noise, while an env may execute something else (Fugitive Escape scales every
vector longer than 1 to norm 1). With ``action_rule="unit_disc"`` the critics see only
executed actions: the buffer stores them, the TD3 target actions and the actor update's
fresh actions go through the same rule (differentiably,
:func:`sb3_pmc.common.actions.executed_actions_torch`). What the env receives is unchanged.

**The warm-up** (``warmup``, off by default): before ``learning_starts`` SB3 acts uniformly at
random; ``warmup="policy"`` acts with the policy instead (for a residual actor: its scripted
prior plus the untrained residual), a team label with ``warmup_team`` (any object with SB3's
``predict`` on the VecEnv's rows, e.g. a scripted team the zoo layer builds) with that
team. Each adds the action noise as SB3 adds it to its uniform warm-up.

**Behaviour cloning** (``bc_steps``, ``bc_alpha``; off by default): with a scripted team's
``warmup`` the buffer holds that team's actions (plus noise) when updates start.
``bc_steps`` supervised actor steps on them, once, before the first TD update, make the
actors a network copy of the team (the target actors are synced); ``bc_alpha`` keeps them
near the buffer's actions afterwards with TD3+BC's loss (Fujimoto & Gu 2021), so a critic
that is still wrong cannot pull them far. The actors are plain networks throughout: nothing
scripted is added at act time (unlike a residual actor's prior).

**A critic that knows more than the actors** (``privileged_critic``, off by default):
centralised training, decentralised execution as MADDPG intends it. The buffer keeps, per
transition and env copy, the evader's true position and velocity at the obs and at the next
obs (from the env's infos, ``evader_position`` / ``evader_velocity``; after an auto-reset the
reset's infos), scaled as the observation scales them (position / map size, velocity / the
evader's top speed: ``(x, y, vx, vy)``, :mod:`sb3_pmc.common.privileged`). The critics and target
critics read it after the observations' features (every ``critic_input`` and
``critic_trunk``); the critic step, the TD target and the actor update's Q all take it from
the batch. The actors never see it: ``predict`` and every evaluation run on observations
alone, also on an env whose infos do not carry it.

**Units.** MADDPG counts the way SB3 does: one VecEnv step advances ``num_timesteps`` by
``num_envs`` = copies x agents, so ``total_timesteps``, ``learning_starts`` and
``buffer_size`` are in *agent steps* (rows; one joint transition = ``n_agents`` rows), and
``train_freq`` counts VecEnv steps (each = ``n_copies`` env steps). ``env_steps`` gives the
count in env steps. The zoo layer (:mod:`sb3_pmc.zoo`) takes env steps in its YAML and
converts.

**The env it was trained on.** ``env_kwargs`` records the kwargs of the env the model was
built on, as the VecEnv says them (every config field, JSON values; ``None`` for an env that
says nothing), and is saved in the zip as plain JSON. ``load`` and ``set_env`` refuse an env
whose observations mean something else (another ``max_timesteps``, team size, map size,
number of known hideouts or evader top speed: :mod:`sb3_pmc.common.env_match`) unless
``allow_env_mismatch=True``; neither changes the record.
"""

from __future__ import annotations

import io
import pathlib
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise, VectorizedActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.td3.td3 import TD3
from torch.nn import functional as F

from sb3_pmc.common.actions import check_action_rule, executed_actions, executed_actions_torch
from sb3_pmc.common.env_match import check_env_kwargs, env_kwargs_of, trained_env_kwargs
from sb3_pmc.common.model_card import verify_shipped
from sb3_pmc.common.privileged import PRIVILEGED_DIM, evader_states
from sb3_pmc.maddpg.buffers import JointReplayBuffer
from sb3_pmc.maddpg.online_filter import OnlineFilterLearner, filter_extractors
from sb3_pmc.maddpg.online_filter import check_options as check_online_filter
from sb3_pmc.maddpg.policies import MADDPGPolicy, MlpPolicy, joint_features

SelfMADDPG = TypeVar("SelfMADDPG", bound="MADDPG")


def _count(value: Any, name: str, minimum: int = 0) -> int:
    """``value`` if it is an int >= ``minimum`` (not a bool), else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return value


def _check_warmup(warmup: Any, warmup_team: Any) -> None:
    """Refuse a ``warmup`` that is not ``None``, ``"policy"`` or a team's label, a team label
    without its ``warmup_team``, and a ``warmup_team`` without a team label."""
    if warmup is not None and (not isinstance(warmup, str) or not warmup):
        raise ValueError(f"warmup must be None, 'policy' or a team's label, got {warmup!r}")
    if warmup not in (None, "policy") and not callable(getattr(warmup_team, "predict", None)):
        raise ValueError(
            f"warmup {warmup!r} names a team: pass it as warmup_team (an object with SB3's predict)"
        )
    if warmup_team is not None and warmup in (None, "policy"):
        raise ValueError(f"warmup_team is given but warmup is {warmup!r}: give warmup the team's label")


class MADDPG(TD3):
    """Multi-agent DDPG with centralised critics.

    Arguments are TD3's (see its docstring) with MADDPG defaults, plus:

    :param max_grad_norm: clip each agent's actor and critic gradient to this norm
        (``None``: no clipping).
    :param actor_learning_starts: no actor update before ``num_timesteps`` (agent rows, like
        ``learning_starts``) reaches this: the critics learn the actors' values first (a
        burn-in for residual actors on a scripted prior, which a random critic's gradients
        would otherwise pull off the prior). 0: the actors learn from the first update.
    :param residual_alpha: residual actors only (an extractor with ``prior_action``): agent
        i's actor loss becomes ``-residual_alpha * Q_i / mean|Q_i| + mean ||residual_i||^2``,
        TD3+BC's form (Fujimoto & Gu 2021) with the prior's action as the behaviour action:
        a residual moves off 0 only as far as the critic's gain outweighs it. ``None``: the
        plain MADDPG loss ``-Q_i``.
    :param bc_alpha: plain (non-residual) actors only: agent i's actor loss becomes
        ``-bc_alpha * Q_i / mean|Q_i| + mean ||mu_i(o_i) - a_i||^2`` with ``a_i`` the buffer's
        action (TD3+BC, Fujimoto & Gu 2021; their 2.5). ``None``: the plain MADDPG loss.
    :param bc_steps: supervised actor steps (mean squared error to the buffer's actions, one
        batch each) done once, when updates start, before the first TD update; the target
        actors are then synced. Meant for a scripted team's ``warmup``: the actors start as
        a copy of it. 0: none. Counted in the saved model, so a resumed run does not repeat them.
    :param n_steps: n-step returns for the critics' targets (SB3's TD3 argument, its
        ``NStepReplayBuffer`` rule in the joint buffer: the copy's rewards summed over up to
        ``n_steps`` steps, stopped at an episode's end, then ``gamma ** k`` times the target's
        ``Q'``). 1: one-step targets. Needs the :class:`JointReplayBuffer`.
    :param online_filter: ``None`` (the design card's frozen filter) or options of
        :class:`sb3_pmc.maddpg.online_filter.OnlineFilterLearner` (``learning_rate``,
        ``batch_size``, ``gradient_steps``, ``weight_decay``, ``max_grad_norm``; ``{}`` takes
        the defaults): the filter of the features extractor is fitted at every ``train()``
        on the replay buffer's true evader positions, with its own optimiser; RL gradients
        never reach it (a departure from the design card, the authors' own practice).
    :param action_rule: ``None`` (SB3's: the critics learn on the clipped policy + noise) or
        ``"unit_disc"``: the critics learn on the action the env executes, each component
        clipped to [-1, 1] and a vector longer than 1 scaled to norm 1 (Fugitive Escape's
        rule, :mod:`sb3_pmc.common.actions`): the buffer stores it, and the TD3 target
        actions and the actor update's fresh actions pass the same rule, differentiably.
        The env receives what it would without the rule (it applies the rule itself).
    :param warmup: how to act before ``learning_starts``: ``None`` (SB3's uniform random
        actions), ``"policy"`` (the policy, as after it: a residual actor's prior plus its
        untrained residual), or the label of ``warmup_team`` (e.g. ``"heuristic"``). Each
        adds ``action_noise`` and clips, as SB3 does to its random actions; what is stored
        follows ``action_rule``.
    :param warmup_team: with a team ``warmup``: the team, any object with SB3's
        ``predict(observation, state, episode_start, deterministic)`` on the VecEnv's
        ``(n_copies * n_agents, obs)`` rows. Not saved with the model: set
        ``model.warmup_team`` again after ``load`` to warm up with it once more.
    :param privileged_critic: the critics (not the actors) also read the evader's true
        position and velocity from the env's infos, stored in the buffer (see the module
        docstring); needs an env with ``layout`` (map size, evader top speed) and those infos
        to train. ``False``: the paper's observation-only critics.
    :param n_agents: agents per env copy; read from the env's ``n_agents`` when ``None``.

    The model's ``env_kwargs`` attribute is set from the env (see the module docstring).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: MADDPGPolicy

    def __init__(
        self,
        policy: str | type[MADDPGPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1_000,
        batch_size: int = 256,
        tau: float = 0.01,
        gamma: float = 0.95,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        policy_delay: int = 1,
        target_policy_noise: float = 0.0,
        target_noise_clip: float = 0.5,
        max_grad_norm: float | None = 0.5,
        actor_learning_starts: int = 0,
        residual_alpha: float | None = None,
        bc_alpha: float | None = None,
        bc_steps: int = 0,
        n_steps: int = 1,
        online_filter: dict[str, Any] | None = None,
        action_rule: str | None = None,
        warmup: str | None = None,
        warmup_team: Any | None = None,
        privileged_critic: bool = False,
        n_agents: int | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
            target_noise_clip=target_noise_clip,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self._set_training_options(
            max_grad_norm, actor_learning_starts, residual_alpha, bc_alpha, bc_steps, n_steps, online_filter
        )
        self._set_acting_options(action_rule, warmup, warmup_team, privileged_critic)
        self.n_agents = n_agents
        #: the kwargs of the env the model was built on (JSON values; ``None``: unknown)
        self.env_kwargs: dict[str, Any] | None = env_kwargs_of(self.env)
        if _init_setup_model:
            self._setup_model()

    def _set_training_options(
        self,
        max_grad_norm: float | None,
        actor_learning_starts: int,
        residual_alpha: float | None,
        bc_alpha: float | None,
        bc_steps: int,
        n_steps: int,
        online_filter: dict[str, Any] | None,
    ) -> None:
        """Check and set the options of :meth:`train` beyond TD3's (the ``__init__`` arguments)."""
        self.max_grad_norm = max_grad_norm
        self.actor_learning_starts = _count(actor_learning_starts, "actor_learning_starts")
        if residual_alpha is not None and not (
            isinstance(residual_alpha, int | float) and residual_alpha > 0
        ):
            raise ValueError(f"residual_alpha must be a number > 0 or None, got {residual_alpha!r}")
        self.residual_alpha = None if residual_alpha is None else float(residual_alpha)
        if bc_alpha is not None and (
            isinstance(bc_alpha, bool) or not isinstance(bc_alpha, int | float) or bc_alpha <= 0
        ):
            raise ValueError(f"bc_alpha must be a number > 0 or None, got {bc_alpha!r}")
        self.bc_alpha = None if bc_alpha is None else float(bc_alpha)
        self.bc_steps = _count(bc_steps, "bc_steps")
        #: behaviour-cloning steps done so far (saved: a resumed run does not repeat them)
        self.bc_updates = 0
        self.n_steps = _count(n_steps, "n_steps", minimum=1)
        self.online_filter = check_online_filter(online_filter)
        self._filter_learner: OnlineFilterLearner | None = None

    def _set_acting_options(
        self, action_rule: str | None, warmup: str | None, warmup_team: Any | None, privileged_critic: bool
    ) -> None:
        """Check and set how the model acts and what its critics read (the ``__init__`` arguments)."""
        self.action_rule = check_action_rule(action_rule)
        _check_warmup(warmup, warmup_team)
        self.warmup = warmup
        #: the team a team ``warmup`` acts with (not saved: see ``warmup_team``)
        self.warmup_team = warmup_team
        self._warmup_starts: np.ndarray | None = None
        if not isinstance(privileged_critic, bool):
            raise ValueError(f"privileged_critic must be true or false, got {privileged_critic!r}")
        self.privileged_critic = privileged_critic
        #: the privileged state of each copy at its last observation (``(n_copies, 4)``)
        self._last_privileged: np.ndarray | None = None
        #: (map size, map size, evader top speed x 2) of the env learn() runs on
        self._privileged_scale: tuple[float, ...] | None = None

    @classmethod
    def load(
        cls: type[SelfMADDPG],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        allow_env_mismatch: bool = False,
        **kwargs,
    ) -> SelfMADDPG:
        """SB3's ``load`` (arguments as there), refusing the zip of another algorithm by name,
        and an ``env`` whose observations mean something else than the one it was trained on.

        Like every SB3 ``load`` it unpickles fields of the zip, which runs any code a tampered
        file holds: use it on files you trust, :func:`sb3_pmc.maddpg.safe_load.load_maddpg` on others.

        A file listed in its folder's ``model_card.json`` must have the sha256 recorded there
        (as with :func:`~sb3_pmc.maddpg.safe_load.load_maddpg`).

        :param allow_env_mismatch: load it on such an ``env`` anyway (with a warning).
        :raises sb3_pmc.common.model_card.ShippedFileMismatch: its hash is not its card's.
        :raises ValueError: the zip has no ``n_agents`` field, e.g. a plain SB3 ``TD3`` model
            (the message names its algorithm and the ``load`` to use).
        :raises sb3_pmc.common.env_match.EnvMismatchError: ``env`` has another value of a kwarg
            that defines what an observation means (the message names both values).
        """
        from sb3_pmc.maddpg.zip_data import read_data, refuse_other_algorithms

        name = "the model" if isinstance(path, io.IOBase) else str(path)
        if not isinstance(path, io.IOBase):  # "x" is "x.zip", as SB3 reads it
            file = pathlib.Path(path)
            verify_shipped(file if file.is_file() or file.suffix == ".zip" else f"{file}.zip")
        data = read_data(path)
        # before SB3 builds the model, which without n_agents fails with "MADDPG needs 'n_agents'"
        refuse_other_algorithms(data, name)
        if env is not None:  # before SB3 compares the spaces (a traceback for another team size)
            check_env_kwargs(
                trained_env_kwargs(data), env_kwargs_of(env), name, allow_env_mismatch=allow_env_mismatch
            )
        model = super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
        if "env_kwargs" not in data:  # saved before the record: not the env given here
            model.env_kwargs = None
        return model

    def set_env(self, env: GymEnv, force_reset: bool = True, allow_env_mismatch: bool = False) -> None:
        """SB3's ``set_env``, refusing an env whose observations mean something else than the
        one the model was trained on (unless ``allow_env_mismatch``; the record is kept).

        :raises sb3_pmc.common.env_match.EnvMismatchError: see :meth:`load`.
        """
        check_env_kwargs(
            trained_env_kwargs(self), env_kwargs_of(env), "the model", allow_env_mismatch=allow_env_mismatch
        )
        super().set_env(env, force_reset=force_reset)

    def _setup_model(self) -> None:
        if self.n_agents is None:
            self.n_agents = self._env_attr("n_agents")
        if self.n_envs % self.n_agents:
            raise ValueError(
                f"the VecEnv has {self.n_envs} rows, not a whole number of copies of {self.n_agents} agents"
            )
        # SB3 keeps the caller's dict: fill in a copy, so one dict can build several models
        self.policy_kwargs = dict(self.policy_kwargs)
        if "layout" not in self.policy_kwargs and "identity" not in self.policy_kwargs:
            # the env says where its agent-identity one-hot is; nothing else of it is read here
            identity = self._env_attr("identity_field")
            if identity is None:
                raise ValueError(
                    "the env has no identity_field (its agent-identity one-hot): pass "
                    "policy_kwargs=dict(identity=(start, stop))"
                )
            self.policy_kwargs["identity"] = (int(identity[0]), int(identity[1]))
        self.policy_kwargs.setdefault("n_agents", self.n_agents)
        self.policy_kwargs.setdefault("n_critics", 1)
        if self.replay_buffer_class is None:
            self.replay_buffer_class = JointReplayBuffer
        if issubclass(self.replay_buffer_class, JointReplayBuffer):
            self.replay_buffer_kwargs = {**self.replay_buffer_kwargs, "n_agents": self.n_agents}
            if self.n_steps > 1:
                self.replay_buffer_kwargs.update(n_steps=self.n_steps, gamma=self.gamma)
            if self.online_filter is not None:
                self.replay_buffer_kwargs["store_evader_position"] = True
            if self.privileged_critic:
                self.replay_buffer_kwargs["privileged_dim"] = PRIVILEGED_DIM
        elif self.n_steps > 1:
            raise ValueError("n_steps > 1 needs the JointReplayBuffer (it sums a copy's rewards)")
        elif self.online_filter is not None:
            raise ValueError("online_filter needs the JointReplayBuffer (it keeps the true evader positions)")
        elif self.privileged_critic:
            raise ValueError("privileged_critic needs the JointReplayBuffer (it keeps the privileged states)")
        if self.privileged_critic:
            self.policy_kwargs["privileged_dim"] = PRIVILEGED_DIM
        # SB3 sets n-step returns up only for its own buffer (and warns for ours): the joint
        # buffer got them above, so SB3 sees one-step settings while it builds the model
        n_steps, self.n_steps = self.n_steps, 1
        try:
            super()._setup_model()
        finally:
            self.n_steps = n_steps
        if self.online_filter is not None:
            # one filter for every extractor copy (a random start differs between them)
            self._filter_learner = OnlineFilterLearner(
                filter_extractors(self.policy), self.online_filter, self.device
            )
        if self.residual_alpha is not None and not self.actor.residual:
            raise ValueError(
                "residual_alpha anchors residual actors to their prior action; these actors have "
                "none (give the features extractor prior_action, or leave residual_alpha None)"
            )
        if self.actor.residual and (self.bc_alpha is not None or self.bc_steps):
            raise ValueError(
                "bc_alpha and bc_steps train plain actors toward the buffer's actions; these actors "
                "are residual (their prior is the scripted action): use residual_alpha"
            )

    def set_parameters(self, *args: Any, **kwargs: Any) -> None:
        """SB3's ``set_parameters``; an online filter's learner then restarts from the loaded
        weights (at the next ``train()``)."""
        super().set_parameters(*args, **kwargs)
        self._filter_learner = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_filter_learner", "warmup_team", "_warmup_starts"]

    def _env_attr(self, name: str):
        if self.env is None:
            raise ValueError(
                f"MADDPG needs {name!r}: pass it, or an env from sb3_pmc.common.vec_env.make_parallel_vec_env"
            )
        try:
            return getattr(self.env, name)
        except AttributeError:
            raise ValueError(
                f"the env has no {name!r}: build it with sb3_pmc.common.vec_env.make_parallel_vec_env (agents as rows)"
            ) from None

    @property
    def n_copies(self) -> int:
        """Env copies in the VecEnv."""
        return self.n_envs // self.n_agents

    @property
    def env_steps(self) -> int:
        """Env steps done so far (``num_timesteps`` counts agent steps)."""
        return self.num_timesteps // self.n_agents

    def _frozen_shared_features(self) -> bool:
        # Extractors without trainable parameters (flatten, the frozen filter) shared by actor
        # and critic give the same features to both: compute them once per batch.
        fx = self.policy.actor.features_extractor
        return self.policy.share_features_extractor and not any(p.requires_grad for p in fx.parameters())

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses = [], []
        cache = self._frozen_shared_features()
        if self.bc_updates < self.bc_steps:
            self.logger.record(
                "train/bc_loss", self.behaviour_cloning(self.bc_steps - self.bc_updates, batch_size)
            )
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            n = data.rewards.shape[1]
            features = next_features = actor_features = next_actor_features = None
            if cache:
                with th.no_grad():
                    actor_features, features = self.critic.joint_features(data.observations, data.privileged)
                    next_actor_features, next_features = self.critic_target.joint_features(
                        data.next_observations, data.next_privileged
                    )
            target_q = self.critic_targets(data, next_features, next_actor_features)
            if features is None:
                current_q = self.critic(data.observations, data.actions, data.privileged)
            else:
                current_q = tuple(
                    self.critic.q_from_features(features, data.actions, k)
                    for k in range(self.critic.n_critics)
                )
            # each agent's critic on its own reward: the sum over agents of per-agent MSEs
            critic_loss = sum(F.mse_loss(q, target_q, reduction="none").mean(dim=0).sum() for q in current_q)
            critic_losses.append(critic_loss.item() / n)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self._clip(self.critic)
            self.critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:
                if self.num_timesteps >= self.actor_learning_starts:
                    actor_losses.append(self._actor_step(data, features, actor_features) / n)
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

        if self.online_filter is not None:
            if self._filter_learner is None:  # after set_parameters: start from the loaded weights
                self._filter_learner = OnlineFilterLearner(
                    filter_extractors(self.policy), self.online_filter, self.device
                )
            self.logger.record("train/filter_nll", self._filter_learner.step(self.replay_buffer))
            if self._filter_learner.gated:
                self.logger.record("train/filter_accepted", self._filter_learner.accepted)
                for name, value in self._filter_learner.last_check.items():
                    self.logger.record(f"train/filter_check_{name}", value)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))

    def behaviour_cloning(self, steps: int, batch_size: int) -> float:
        """``steps`` supervised actor steps toward the buffer's actions (each agent's mean
        squared error, as the env executes them under ``action_rule``); then the target
        actors are synced. Counted in :attr:`bc_updates`.

        :return: the last step's loss per agent.
        """
        loss_value = float("nan")
        for _ in range(steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            features = joint_features(self.actor.features_extractor, data.observations)
            fresh = executed_actions_torch(self.actor.actions_from_features(features), self.action_rule)
            loss = (fresh - data.actions).pow(2).sum(dim=2).mean(dim=0).sum()
            self.actor.optimizer.zero_grad()
            loss.backward()
            self._clip(self.actor)
            self.actor.optimizer.step()
            self.bc_updates += 1
            loss_value = loss.item() / data.actions.shape[1]
        polyak_update(self.actor.parameters(), self.actor_target.parameters(), 1.0)
        polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        return loss_value

    @th.no_grad()
    def critic_targets(
        self, data, next_features: th.Tensor | None = None, next_actor_features: th.Tensor | None = None
    ) -> th.Tensor:
        """``(B, A)`` TD targets ``r_i + gamma * (1 - terminated) * min_k Q'_k,i(o', mu'(o'))``.

        :param data: a :class:`JointReplayBufferSamples` batch (``dones`` is 0 for a
            time-limit truncation, so it bootstraps).
        :param next_features: the target critic's ``(B, C)`` input of the next observations,
            when already computed (with ``next_actor_features``, the ``(B, A, F)`` features
            the target actors read).
        :param next_actor_features: see ``next_features``.
        """
        next_obs = data.next_observations
        if next_features is None or next_actor_features is None:
            next_features = self.critic_target.features(next_obs, getattr(data, "next_privileged", None))
            next_actions = self.actor_target.forward_joint(next_obs)
        else:
            next_actions = self.actor_target.actions_from_features(next_actor_features)
        if self.target_policy_noise > 0:
            noise = th.randn_like(next_actions) * self.target_policy_noise
            next_actions = (
                next_actions + noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            ).clamp(-1, 1)
        # the next action as the env would execute it: what the critics learn on
        next_actions = executed_actions_torch(next_actions, self.action_rule)
        next_q = (
            th.stack(
                [
                    self.critic_target.q_from_features(next_features, next_actions, k)
                    for k in range(self.critic_target.n_critics)
                ]
            )
            .min(dim=0)
            .values
        )
        # n-step samples weigh Q' by gamma ** (rewards summed), one-step ones by gamma
        discounts = getattr(data, "discounts", None)
        return data.rewards + (1 - data.dones) * (self.gamma if discounts is None else discounts) * next_q

    def _actor_step(
        self, data, features: th.Tensor | None = None, actor_features: th.Tensor | None = None
    ) -> float:
        """One actor update: agent i's fresh action, every other agent's from the buffer.

        :param features: the critic's ``(B, C)`` input, when already computed (with
            ``actor_features``, the ``(B, A, F)`` features of the shared extractor).
        :param actor_features: see ``features``.
        """
        obs, actions = data.observations, data.actions
        n = actions.shape[1]
        if features is None or actor_features is None:
            actor_features = joint_features(self.actor.features_extractor, obs)
            with th.no_grad():
                features = self.critic.features(obs, getattr(data, "privileged", None))
        outputs = self.actor.outputs_from_features(actor_features)  # (B, A, d)
        fresh = executed_actions_torch(self.actor.with_prior(outputs, actor_features), self.action_rule)
        # variant i (first axis) replaces slot i only: (A, B, A, d)
        eye = th.eye(n, device=fresh.device).view(n, 1, n, 1)
        joint = eye * fresh.unsqueeze(0) + (1 - eye) * actions.unsqueeze(0)
        # The critics' weight gradients of the actor loss are never used (the critic step
        # zeroes them first): not computing them saves a third of this backward pass.
        critic_params = [p for p in self.critic.parameters() if p.requires_grad]
        for p in critic_params:
            p.requires_grad_(False)
        try:
            own_q = self.critic.q_own(features, joint, 0)  # (B, A): Q_i of variant i
            anchor = self.residual_alpha if self.residual_alpha is not None else self.bc_alpha
            if anchor is not None:
                scale = anchor / own_q.detach().abs().mean(dim=0).clamp(min=1e-6)
                # (A,): each agent's residual size, or its distance to the buffer's actions
                off = outputs if self.residual_alpha is not None else fresh - actions
                penalty = off.pow(2).sum(dim=2).mean(dim=0)
                actor_loss = (-scale * own_q.mean(dim=0) + penalty).sum()
            else:
                actor_loss = -own_q.mean(dim=0).sum()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
        finally:
            for p in critic_params:
                p.requires_grad_(True)
        self._clip(self.actor)
        self.actor.optimizer.step()
        return actor_loss.item()

    def _clip(self, module: th.nn.Module) -> None:
        if self.max_grad_norm is None:
            return
        # per agent network, so one agent's large gradient does not shrink the others'
        nets = [module.mu] if hasattr(module, "mu") else list(module.q_networks)
        for net in nets:
            net.clip_grad_norm_(self.max_grad_norm)
        trainable = [p for p in module.features_extractor.parameters() if p.requires_grad]
        if trainable:
            th.nn.utils.clip_grad_norm_(trainable, self.max_grad_norm)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        noise = self.action_noise
        if (
            isinstance(noise, VectorizedActionNoise)
            and self.env is not None
            and noise.n_envs != self.env.num_envs
        ):
            # SB3 would only fail at the first noisy step, on a shape mismatch
            raise ValueError(
                f"action_noise has {noise.n_envs} rows, the env {self.env.num_envs}: build the noise "
                "for this env (one row per copy and agent)"
            )
        resets = reset_num_timesteps or self._last_obs is None  # SB3 resets the env then
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if self.env is not None:
            # a warm-up team's episodes start with the env's (SB3's off-policy loop keeps no mask)
            self._warmup_starts = np.full(self.env.num_envs, resets, dtype=bool)
        if self.privileged_critic:
            self._setup_privileged(resets)
        return out

    def _setup_privileged(self, reset: bool) -> None:
        """The scale of the privileged state (the env's layout) and, after a reset, its value
        at the reset's observations.

        :raises ValueError: an env without ``layout``, or one reset without the infos.
        """
        self._set_privileged_scale()
        if reset or self._last_privileged is None:
            self._last_privileged = self.privileged_state(self._reset_infos())

    def _set_privileged_scale(self) -> None:
        layout = self._env_attr("layout")
        if layout is None:
            raise ValueError(
                "privileged_critic needs the env's observation layout (map size, evader top speed) "
                "to scale the evader's true state; this env has none"
            )
        if getattr(layout, "n_evaders", 1) > 1:
            raise ValueError(
                f"privileged_critic reads one evader's true state (x, y, vx, vy); this env has "
                f"{layout.n_evaders} evaders: train it without privileged_critic"
            )
        ms, vs = float(layout.map_size), float(layout.velocity_scale)
        self._privileged_scale = (ms, ms, vs, vs)

    def _reset_infos(self) -> list[dict[str, Any]]:
        # SB3's VecEnvWrappers (VecNormalize...) keep reset_infos of their own, never filled
        env = self.env
        while isinstance(env, VecEnvWrapper):
            if any("evader_position" in i for i in getattr(env, "reset_infos", [])):
                return list(env.reset_infos)
            env = env.venv
        return list(self.env.reset_infos)  # without the state: privileged_state says so

    def privileged_state(self, infos: list[dict[str, Any]]) -> np.ndarray:
        """``(n_copies, 4)`` float32: each copy's evader ``(x, y, vx, vy)`` from one info dict
        per VecEnv row, scaled as the observation scales positions and velocities
        (:func:`sb3_pmc.common.privileged.evader_states`; ``privileged_critic``, never an
        actor's input).

        :raises ValueError: the infos do not carry ``evader_position`` and ``evader_velocity``.
        """
        if self._privileged_scale is None:
            self._set_privileged_scale()
        map_size, _, velocity_scale, _ = self._privileged_scale
        state = evader_states(infos, self.n_agents, map_size, velocity_scale)
        if state.shape[0] != self.n_copies:
            raise ValueError(
                f"privileged_critic: {len(infos)} infos, not one per row of {self.n_copies} copies"
            )
        return state

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """SB3's ``(action for the env, action for the buffer)``, with the ``warmup`` before
        ``learning_starts`` and the buffer's action as the env executes it (``action_rule``).

        :raises ValueError: a team ``warmup`` before ``learning_starts`` without its
            ``warmup_team`` (as after ``load``).
        """
        if self.warmup is None or self.num_timesteps >= learning_starts:
            action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        elif self.warmup == "policy":  # SB3's own path after learning_starts: predict + noise
            action, buffer_action = super()._sample_action(0, action_noise, n_envs)
        else:
            if self.warmup_team is None:
                raise ValueError(
                    f"warmup {self.warmup!r} acts with a team before learning_starts, and none is set "
                    "(it is not saved with the model): set model.warmup_team, or model.warmup = None"
                )
            # a team reads the env's own observations (not VecNormalize's)
            obs = self._last_obs if self._vec_normalize_env is None else self._last_original_obs
            team_action, _ = self.warmup_team.predict(
                obs, episode_start=self._warmup_starts, deterministic=True
            )
            scaled = self.policy.scale_action(np.asarray(team_action).reshape(n_envs, -1))
            if action_noise is not None:  # as SB3 adds it to its uniform warm-up
                scaled = np.clip(scaled + action_noise(), -1, 1)
            buffer_action, action = scaled, self.policy.unscale_action(scaled)
        return action, executed_actions(buffer_action, self.action_rule)

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        if self.privileged_critic:  # a done row's infos are its final step's (the terminal obs)
            next_privileged = self.privileged_state(infos)
            replay_buffer.stage_privileged(self._last_privileged, next_privileged)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        if self.privileged_critic:  # a copy that ended starts from its reset's observation
            restarted = np.asarray(dones, dtype=bool)[:: self.n_agents]
            if restarted.any():
                next_privileged[restarted] = self.privileged_state(self._reset_infos())[restarted]
            self._last_privileged = next_privileged
        self._warmup_starts = np.asarray(dones, dtype=bool).copy()

    def learn(
        self: SelfMADDPG,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "MADDPG",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMADDPG:
        """Train for ``total_timesteps`` agent steps (``n_agents`` per env step)."""
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
