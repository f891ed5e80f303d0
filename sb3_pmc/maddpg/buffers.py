"""A replay buffer that hands back whole joint transitions.

SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` already stores one row per
VecEnv step, all rows of the step side by side (``(buffer_size // n_envs, n_envs, ...)``).
On the agents-as-envs VecEnv of :mod:`sb3_pmc.vec_env`, the rows of env copy ``c`` are
``c * n_agents .. c * n_agents + n_agents - 1``. Storage is therefore unchanged; sampling
picks a (step, copy) pair and returns every agent of that copy at that step, which is what a
centralised critic needs.
"""

from __future__ import annotations

from typing import NamedTuple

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
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor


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
    """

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
    ):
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

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> JointReplayBufferSamples:
        copies = np.random.randint(0, high=self.n_copies, size=(len(batch_inds),))
        rows = copies[:, None] * self.n_agents + np.arange(self.n_agents)[None, :]  # (B, A)
        steps = batch_inds[:, None]
        obs = self._normalize_obs(self.observations[steps, rows], env)
        next_obs = self._normalize_obs(self.next_observations[steps, rows], env)
        # every agent of a copy ends together; a truncation is not a termination
        done = self.dones[batch_inds, rows[:, 0]] * (1 - self.timeouts[batch_inds, rows[:, 0]])
        rewards = self._normalize_reward(self.rewards[steps, rows], env)
        data = (obs, self.actions[steps, rows], next_obs, done.reshape(-1, 1), rewards)
        return JointReplayBufferSamples(*tuple(map(self.to_torch, data)))
