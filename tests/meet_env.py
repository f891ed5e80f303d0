"""A tiny cooperative PettingZoo task for MADDPG tests: two agents must meet.

Each agent sees its identity one-hot, its own position and the other's position relative
to it; both get the same reward, minus their distance. 20 steps an episode.
"""

from __future__ import annotations

import functools

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

IDENTITY = (0, 2)


class MeetEnv(ParallelEnv):
    """Build VecEnvs of it with ``make_parallel_vec_env(env_id=MeetEnv)``: no registry needed."""

    metadata = {"name": "meet_v0", "render_modes": [], "is_parallelizable": True}
    identity_field = IDENTITY  # where the agent one-hot is, for MADDPG

    def __init__(self, max_steps: int = 20, render_mode=None):
        self.possible_agents = ["walker_0", "walker_1"]
        self.agents = []
        self.max_steps = max_steps
        self.render_mode = None
        self.rng = np.random.default_rng()

    @functools.cache  # noqa: B019
    def observation_space(self, agent):
        return gymnasium.spaces.Box(-3.0, 3.0, shape=(6,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def _obs(self):
        out = {}
        for i, a in enumerate(self.possible_agents):
            o = np.zeros(6, dtype=np.float32)
            o[i] = 1.0
            o[2:4] = self.pos[i]
            o[4:6] = self.pos[1 - i] - self.pos[i]
            out[a] = o
        return out

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.pos = self.rng.uniform(-1, 1, size=(2, 2))
        self.t = 0
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def distance(self) -> float:
        return float(np.linalg.norm(self.pos[0] - self.pos[1]))

    def step(self, actions):
        for i, a in enumerate(self.possible_agents):
            self.pos[i] = np.clip(self.pos[i] + 0.1 * np.clip(actions[a], -1, 1), -1.5, 1.5)
        self.t += 1
        r = -self.distance()
        trunc = self.t >= self.max_steps
        obs = self._obs()
        agents = self.agents
        if trunc:
            self.agents = []
        info = {"distance": self.distance()}
        return (
            obs,
            dict.fromkeys(agents, r),
            dict.fromkeys(agents, False),
            dict.fromkeys(agents, trunc),
            {a: dict(info) for a in agents},
        )
