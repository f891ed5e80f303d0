"""One searcher of Fugitive Escape as a single-agent gymnasium env, the rest scripted.

:class:`SingleSearcherEnv` lets any single-agent SB3 algorithm (TD3, SAC, PPO...) control
one searcher of ``fugitive_escape.parallel_env(**env_kwargs)`` while the other searchers
follow a scripted team (:func:`sb3_pmc.teams.make_team`). Its spaces, reward,
termination, truncation and info are that agent's.

Importing this module registers the gymnasium id ``FugitiveEscapeSingle-v0``::

    import gymnasium
    env = gymnasium.make("sb3_pmc.evaluation.single_agent:FugitiveEscapeSingle-v0", max_timesteps=200)

(the ``module:`` prefix imports the module, and so registers the id, on the fly).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

import fugitive_escape
from sb3_pmc.teams import make_team

ENV_ID = "FugitiveEscapeSingle-v0"


class SingleSearcherEnv(gymnasium.Env):
    """One learning searcher; every other searcher follows a scripted team.

    :param agent: the searcher to control (a name of ``possible_agents``).
    :param team: the scripted team of the others (``"heuristic"``, ``"eed"``, ``"random"``).
    :param team_seed: seed of the team's generators; with ``reset(seed=s)`` each episode's
        team generators derive from (``team_seed``, ``s``), so an episode is reproducible.
    :param render_mode: ``None`` or ``"rgb_array"`` (passed to the multi-agent env).
    :param env_kwargs: any field of :class:`fugitive_escape.FugitiveConfig`.
    :raises ValueError: an unknown agent or team, or a bad env argument.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        agent: str = "party_0",
        team: str = "heuristic",
        team_seed: int = 0,
        render_mode: str | None = None,
        **env_kwargs: Any,
    ) -> None:
        self.par_env = fugitive_escape.parallel_env(render_mode=render_mode, **env_kwargs)
        agents = self.par_env.possible_agents
        if agent not in agents:
            raise ValueError(f"unknown agent {agent!r}; agents are {agents}")
        self.agent = agent
        self.agent_index = agents.index(agent)
        self.config = self.par_env.config
        self.layout = self.par_env.layout
        self.render_mode = render_mode
        self.team = make_team(team, self.config, seed=team_seed)
        self.observation_space = self.par_env.observation_space(agent)
        self.action_space = self.par_env.action_space(agent)
        self._batch: np.ndarray | None = None  # (n_agents, D): everyone's latest observation
        self._episode_start = True

    def _stack(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([observations[a] for a in self.par_env.possible_agents])

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode; ``seed`` seeds the env and the scripted team."""
        super().reset(seed=seed)
        observations, infos = self.par_env.reset(seed=seed, options=options)
        if seed is not None:
            self.team.seed_copies([seed])
        self._batch = self._stack(observations)
        self._episode_start = True
        return observations[self.agent], infos[self.agent]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """The controlled searcher's action; the team decides for the others from the same
        observations, then the multi-agent env steps."""
        if self._batch is None:
            raise RuntimeError("call reset() before step()")
        team_actions, _ = self.team.predict(self._batch, episode_start=np.array([self._episode_start]))
        self._episode_start = False
        names = self.par_env.possible_agents
        actions = {a: team_actions[i] for i, a in enumerate(names)}
        actions[self.agent] = np.asarray(action, dtype=np.float32)
        observations, rewards, terminations, truncations, infos = self.par_env.step(actions)
        self._batch = self._stack(observations)
        a = self.agent
        return observations[a], float(rewards[a]), bool(terminations[a]), bool(truncations[a]), infos[a]

    def render(self) -> np.ndarray | None:
        """The multi-agent env's frame (``render_mode="rgb_array"``)."""
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()


if ENV_ID not in gymnasium.registry:  # re-imports (e.g. by gymnasium.make) must not re-register
    gymnasium.register(id=ENV_ID, entry_point="sb3_pmc.evaluation.single_agent:SingleSearcherEnv")
