"""A replay buffer that hands back whole joint transitions.

SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` already stores one row per
VecEnv step, all rows of the step side by side (``(buffer_size // n_envs, n_envs, ...)``).
On the agents-as-envs VecEnv of :mod:`sb3_pmc.common.vec_env`, the rows of env copy ``c`` are
``c * n_agents .. c * n_agents + n_agents - 1``. Storage is therefore unchanged; sampling
picks a (step, copy) pair and returns every agent of that copy at that step, which is what a
centralised critic needs.

With ``normalize_rewards=True`` each agent's sampled reward is z-normalised, as in the
authors' buffer: minus the mean of that agent's rewards over the filled part of the buffer,
divided by their std. The mean and std come from float64 running sums per agent kept by
``add`` (minus the rows a full buffer overwrites, and recomputed exactly at each
wrap-around so rounding does not build up), not from a pass over the buffer per sample.

With ``store_evader_position=True`` it also keeps, per transition, the true evader position
of the step's infos (``info["evader_position"]``, cells: the evader's position when the
next observation was made), for :class:`sb3_pmc.maddpg.online_filter.OnlineFilterLearner`;
it is never part of any observation and never in :meth:`sample`'s batches.

With ``privileged_dim=P > 0`` it keeps, per transition and env copy, a privileged state of
the obs and of the next obs (``(P,)`` each; :class:`~sb3_pmc.maddpg.maddpg.MADDPG`'s
``privileged_critic`` stages the evader's true position and velocity there before each
``add``, :meth:`stage_privileged`); :meth:`sample` returns them as the batch's
``privileged`` / ``next_privileged`` ``(B, P)``, for the critics only.

With ``n_steps=n > 1`` (SB3's :class:`~stable_baselines3.common.buffers.NStepReplayBuffer`
rule, here for joint transitions) each sample's rewards are the copy's discounted sum over
the next ``n`` steps, stopped at the first termination or truncation of the copy (inclusive)
and at the newest stored step; the next observation is the one after the window's last step
and the batch's ``discounts`` ``(B, 1)`` is ``gamma ** steps_summed``, what the target's ``Q'``
is weighted by. Each reward is z-normalised (``normalize_rewards``) before it is summed.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


class JointReplayBufferSamples(NamedTuple):
    """A batch of ``B`` joint transitions of ``A`` agents.

    ``observations``/``next_observations`` ``(B, A, D)``, ``actions`` ``(B, A, act_dim)``,
    ``rewards`` ``(B, A)`` (each agent's own reward), ``dones`` ``(B, 1)``: 1 for a
    termination, 0 for a time-limit truncation (which bootstraps) or no end.
    ``privileged`` / ``next_privileged`` ``(B, P)``: the copy's privileged state at the obs
    and the next obs (``None`` for a buffer without ``privileged_dim``).
    ``discounts`` ``(B, 1)``: the weight of the target's ``Q'`` (``gamma ** k`` for ``k``
    summed rewards; ``None`` for one-step samples, whose weight is ``gamma``).
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    privileged: th.Tensor | None = None
    next_privileged: th.Tensor | None = None
    discounts: th.Tensor | None = None


class JointReplayBuffer(ReplayBuffer):
    """SB3's replay buffer, sampled by (step, env copy) instead of (step, row).

    :param buffer_size: rows kept in total (SB3's unit: ``n_envs`` rows per VecEnv step).
    :param observation_space: one agent's observation space.
    :param action_space: one agent's action space.
    :param device: torch device of the samples.
    :param n_envs: rows of the VecEnv (copies x agents).
    :param n_agents: agents per env copy.
    :param optimize_memory_usage: not supported (the joint sampler reads next observations).
    :param handle_timeout_termination: time-limit truncations bootstrap (recommended).
    :param normalize_rewards: sample each agent's reward as ``(r - mean) / std`` over the
        transitions stored now (that agent's rewards, every copy); divided by 1 instead
        where the std is 0 or only one transition is stored. The stored rewards are not
        changed.
    :param store_evader_position: also keep each transition's true evader position (see the
        module docstring; :meth:`sample_filter_batch`).
    :param privileged_dim: also keep a ``(privileged_dim,)`` privileged state of each
        transition's obs and next obs per env copy, staged before each ``add`` by
        :meth:`stage_privileged` (0: none).
    :param n_steps: rewards summed per sample (1: one-step samples; see the module docstring).
    :param gamma: their discount (``n_steps > 1`` only; :class:`~sb3_pmc.maddpg.MADDPG` passes
        its own).
    """

    # class-level defaults: a buffer pickled before the option existed loads as "off"
    normalize_rewards: bool = False
    _reward_sum: np.ndarray | None = None
    _reward_sq_sum: np.ndarray | None = None
    evader_positions: np.ndarray | None = None
    privileged_states: np.ndarray | None = None
    next_privileged_states: np.ndarray | None = None
    _staged_privileged: tuple[np.ndarray, np.ndarray] | None = None
    n_steps: int = 1
    gamma: float = 0.99

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_agents: int = 1,
        normalize_rewards: bool = False,
        store_evader_position: bool = False,
        privileged_dim: int = 0,
        n_steps: int = 1,
        gamma: float = 0.99,
    ):
        if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
            raise ValueError(f"n_steps must be an int >= 1, got {n_steps!r}")
        if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        if optimize_memory_usage:
            raise ValueError("JointReplayBuffer does not support optimize_memory_usage=True")
        if n_agents < 1 or n_envs % n_agents:
            raise ValueError(f"n_envs={n_envs} rows is not a whole number of copies of n_agents={n_agents}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.n_agents = n_agents
        self.n_copies = n_envs // n_agents
        self.n_steps, self.gamma = n_steps, float(gamma)
        self.normalize_rewards = bool(normalize_rewards)
        self._reset_reward_sums()
        if store_evader_position:
            self.evader_positions = np.zeros((self.buffer_size, self.n_envs, 2), dtype=np.float32)
        if isinstance(privileged_dim, bool) or not isinstance(privileged_dim, int) or privileged_dim < 0:
            raise ValueError(f"privileged_dim must be an int >= 0, got {privileged_dim!r}")
        if privileged_dim:
            shape = (self.buffer_size, self.n_copies, privileged_dim)
            self.privileged_states = np.zeros(shape, dtype=np.float32)
            self.next_privileged_states = np.zeros(shape, dtype=np.float32)

    def stage_privileged(self, privileged: np.ndarray, next_privileged: np.ndarray) -> None:
        """The privileged states of the transition the next :meth:`add` stores.

        :param privileged: ``(n_copies, privileged_dim)`` at the obs.
        :param next_privileged: ``(n_copies, privileged_dim)`` at the next obs.
        :raises ValueError: the buffer keeps none, or the shapes are not those.
        """
        if self.privileged_states is None:
            raise ValueError("stage_privileged needs a JointReplayBuffer(privileged_dim > 0)")
        want = self.privileged_states.shape[1:]
        staged = (np.asarray(privileged, dtype=np.float32), np.asarray(next_privileged, dtype=np.float32))
        if any(a.shape != want for a in staged):
            raise ValueError(
                f"privileged states must have shape {want} (copies x privileged_dim), "
                f"got {staged[0].shape} and {staged[1].shape}"
            )
        self._staged_privileged = staged

    def _agent_sums(self, rewards: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-agent sums of ``rewards`` (``(..., n_envs)``) and of their squares, float64."""
        r = rewards.astype(np.float64).reshape(-1, self.n_copies, self.n_agents)
        return r.sum(axis=(0, 1)), (r * r).sum(axis=(0, 1))

    def _reset_reward_sums(self) -> None:
        self._reward_sum = np.zeros(self.n_agents)
        self._reward_sq_sum = np.zeros(self.n_agents)

    def _recompute_reward_sums(self) -> None:
        """The sums from the stored rewards (once per wrap-around: O(1) per ``add`` on average)."""
        self._reward_sum, self._reward_sq_sum = self._agent_sums(self.rewards[: self.size()])

    def reset(self) -> None:
        super().reset()
        self._reset_reward_sums()
        self._staged_privileged = None

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if self.evader_positions is not None:
            try:
                self.evader_positions[self.pos] = np.stack([info["evader_position"] for info in infos])
            except KeyError:
                raise ValueError(
                    "store_evader_position needs the env's infos to carry 'evader_position' "
                    "(the Fugitive Escape env's do)"
                ) from None
        if self.privileged_states is not None:
            if self._staged_privileged is None:
                raise ValueError(
                    "this buffer keeps privileged states: call stage_privileged() before each add() "
                    "(MADDPG(privileged_critic=True) does)"
                )
            self.privileged_states[self.pos], self.next_privileged_states[self.pos] = self._staged_privileged
            self._staged_privileged = None  # one staging per transition: never a stale one
        if not self.normalize_rewards:
            super().add(obs, next_obs, action, reward, done, infos)
            return
        if self._reward_sum is None:  # e.g. the flag set on a buffer built without it
            self._recompute_reward_sums()
        if self.full:  # this step's rows are about to be overwritten: take them out
            old_sum, old_sq = self._agent_sums(self.rewards[self.pos])
            self._reward_sum -= old_sum
            self._reward_sq_sum -= old_sq
        super().add(obs, next_obs, action, reward, done, infos)
        if self.pos == 0:  # wrapped around: exact sums again
            self._recompute_reward_sums()
        else:
            # what was stored (float32), so the statistics are those of the stored rewards
            new_sum, new_sq = self._agent_sums(self.rewards[self.pos - 1])
            self._reward_sum += new_sum
            self._reward_sq_sum += new_sq

    def reward_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-agent ``(mean, std)`` of the stored rewards, ``(n_agents,)`` each; the std is 1
        where it is 0 or at most one transition is stored (what the rewards are divided by).

        :raises ValueError: the buffer was built without ``normalize_rewards``.
        """
        if not self.normalize_rewards or self._reward_sum is None:
            raise ValueError("reward_stats needs a JointReplayBuffer(normalize_rewards=True)")
        n = self.size() * self.n_copies
        if n == 0:
            return np.zeros(self.n_agents), np.ones(self.n_agents)
        mean = self._reward_sum / n
        # population std, as numpy's default (the authors'); rounding can make it slightly < 0
        var = np.maximum(self._reward_sq_sum / n - mean * mean, 0.0)
        std = np.sqrt(var)
        std = np.where((std > 0) & (n > 1), std, 1.0)
        return mean, std

    def _sampled_rewards(self, rewards: np.ndarray, env: VecNormalize | None) -> np.ndarray:
        """Stored rewards ``(..., A)`` as a sample holds them: z-normalised per agent with
        ``normalize_rewards``, then by a VecNormalize ``env``."""
        if self.normalize_rewards:
            mean, std = self.reward_stats()
            rewards = ((rewards - mean) / std).astype(np.float32)  # agent k is column k
        return self._normalize_reward(rewards, env)

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> JointReplayBufferSamples:
        copies = np.random.randint(0, high=self.n_copies, size=(len(batch_inds),))
        rows = copies[:, None] * self.n_agents + np.arange(self.n_agents)[None, :]  # (B, A)
        if self.n_steps > 1:
            return self._n_step_samples(batch_inds, copies, rows, env)
        steps = batch_inds[:, None]
        obs = self._normalize_obs(self.observations[steps, rows], env)
        next_obs = self._normalize_obs(self.next_observations[steps, rows], env)
        # every agent of a copy ends together; a truncation is not a termination
        done = self.dones[batch_inds, rows[:, 0]] * (1 - self.timeouts[batch_inds, rows[:, 0]])
        rewards = self._sampled_rewards(self.rewards[steps, rows], env)
        data = (obs, self.actions[steps, rows], next_obs, done.reshape(-1, 1), rewards)
        if self.privileged_states is not None:  # the copy's, for the critics only
            data += (
                self.privileged_states[batch_inds, copies],
                self.next_privileged_states[batch_inds, copies],
            )
        return JointReplayBufferSamples(*tuple(map(self.to_torch, data)))

    def _n_step_samples(
        self, batch_inds: np.ndarray, copies: np.ndarray, rows: np.ndarray, env: VecNormalize | None
    ) -> JointReplayBufferSamples:
        """Samples of ``n_steps`` rewards each (the module docstring's rule; SB3's
        ``NStepReplayBuffer._get_samples`` for joint rows)."""
        first = rows[:, :1]  # (B, 1): every agent of a copy ends together
        # the newest step's successor is not stored yet: end every window there (for now)
        newest = (self.pos - 1) % self.buffer_size
        kept_timeouts = self.timeouts[newest].copy()
        self.timeouts[newest] = np.logical_or(kept_timeouts, np.logical_not(self.dones[newest]))
        try:
            window = (batch_inds[:, None] + np.arange(self.n_steps)[None, :]) % self.buffer_size  # (B, n)
            ends = np.logical_or(self.dones[window, first], self.timeouts[window, first])
            end_at = np.where(ends.any(axis=1), ends.argmax(axis=1), self.n_steps - 1)  # (B,)
            last = (batch_inds + end_at) % self.buffer_size
            done = self.dones[last, rows[:, 0]] * (1 - self.timeouts[last, rows[:, 0]])
        finally:
            self.timeouts[newest] = kept_timeouts
        counted = np.arange(self.n_steps)[None, :] <= end_at[:, None]  # (B, n)
        weights = (self.gamma ** np.arange(self.n_steps, dtype=np.float32))[None, :] * counted
        rewards_seq = self._sampled_rewards(
            self.rewards[window[:, :, None], rows[:, None, :]], env
        )  # (B, n, A)
        rewards = (rewards_seq * weights[:, :, None].astype(np.float32)).sum(axis=1)
        discounts = (self.gamma ** counted.sum(axis=1, keepdims=True)).astype(np.float32)
        obs = self._normalize_obs(self.observations[batch_inds[:, None], rows], env)
        next_obs = self._normalize_obs(self.next_observations[last[:, None], rows], env)
        privileged = next_privileged = None
        if self.privileged_states is not None:
            privileged = self.to_torch(self.privileged_states[batch_inds, copies])
            next_privileged = self.to_torch(self.next_privileged_states[last, copies])
        data = (obs, self.actions[batch_inds[:, None], rows], next_obs, done.reshape(-1, 1), rewards)
        return JointReplayBufferSamples(
            *tuple(map(self.to_torch, data)), privileged, next_privileged, self.to_torch(discounts)
        )

    def sample_filter_batch(
        self, batch_size: int, holdout: int = 0, held_out: bool = False
    ) -> tuple[th.Tensor, th.Tensor]:
        """``(observations (B, D), evader positions (B, 2) in cells)``: the next observation
        of one agent row of a random (step, copy), and the evader's true position then (the
        detection fields a filter reads are the same for every agent of a copy).

        :param holdout: ``k > 0`` sets every ``k``-th step slot of the buffer (``slot % k ==
            0``) apart as a validation split: drawn only with ``held_out``, never without.
        :param held_out: draw from that split instead of the rest.
        :raises ValueError: the buffer was built without ``store_evader_position``, is empty,
            or holds no slot of the split asked for.
        """
        if self.evader_positions is None:
            raise ValueError("sample_filter_batch needs a JointReplayBuffer(store_evader_position=True)")
        upper = self.buffer_size if self.full else self.pos
        if upper == 0:
            raise ValueError("sample_filter_batch: the buffer is empty")
        if holdout < 0:
            raise ValueError(f"sample_filter_batch: holdout must be >= 0, got {holdout}")
        if holdout <= 1:
            if held_out:
                raise ValueError("sample_filter_batch: held_out needs holdout >= 2")
            steps = np.random.randint(0, upper, size=batch_size)
        else:
            n_held = -(-upper // holdout)  # slots 0, k, 2k, ... below upper
            n = n_held if held_out else upper - n_held
            if n == 0:
                raise ValueError(f"sample_filter_batch: no {'held-out' if held_out else 'training'} slot yet")
            k = np.random.randint(0, n, size=batch_size)
            # the k-th slot of the split: k * holdout, or the k-th slot that is not a multiple
            steps = k * holdout if held_out else (k // (holdout - 1)) * holdout + 1 + k % (holdout - 1)
        rows = np.random.randint(0, self.n_copies, size=batch_size) * self.n_agents
        obs = self._normalize_obs(self.next_observations[steps, rows], None)
        return self.to_torch(obs), self.to_torch(self.evader_positions[steps, rows])
