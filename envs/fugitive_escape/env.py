"""The PettingZoo ``ParallelEnv`` shell of Fugitive Escape: reset, step, spaces, render.

The game logic lives in :mod:`fugitive_escape.world`; this module only converts between the
multi-agent API (dicts keyed by agent name) and the world's arrays, validates actions, and
assembles ``infos``. See :mod:`fugitive_escape.fugitive_escape_v0` for the documented
spaces, arguments, rewards and version history.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.world import World

TRAIL_LENGTH = 60


class EpisodeOverError(RuntimeError, ValueError):
    """``step()`` after the episode ended, before the next ``reset()``.

    A ``RuntimeError`` like ``step()`` before the first ``reset()``; also a ``ValueError``,
    which is what this case raised before (code that catches that keeps working).
    """


class FugitiveEscapeEnv(ParallelEnv):
    """A search team (search parties, helicopters; cameras are static) tracks a scripted
    evader on a 2428 x 2428 map with sparse detections.

    :param render_mode: ``None``, ``"rgb_array"`` (:meth:`render` returns the frame) or
        ``"human"`` (every ``reset`` and ``step`` draws the same frame in a matplotlib window,
        :class:`fugitive_escape.render.Window`; :meth:`render` redraws it and returns ``None``).
    :param kwargs: any field of :class:`fugitive_escape.config.FugitiveConfig`.
    """

    metadata = {
        "name": "fugitive_escape_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.config = FugitiveConfig.from_kwargs(**kwargs)
        if self.config.map_seeds:
            from fugitive_escape import planner, terrain

            for cache in (terrain._CACHE, planner._CACHE):  # every map of the pool stays built
                cache.ensure_capacity(len(set(self.config.map_seeds)) + 1)
        self.world = World(self.config)
        self.layout = self.world.layout
        c = self.config
        self.possible_agents = [f"party_{i}" for i in range(c.n_search_parties)] + [
            f"helicopter_{i}" for i in range(c.n_helicopters)
        ]
        self.agent_index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._started = False
        self.trail: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=TRAIL_LENGTH)
        self.window: Any = None  # render_mode="human": the Window, opened by the first frame

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["window"] = None  # a copy opens its own window
        return state

    # -- spaces --------------------------------------------------------------------------
    @functools.cache  # noqa: B019 (PettingZoo's documented pattern)
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """The same flat Box for every searcher; see :class:`ObservationLayout`."""
        self._check_known(agent)
        return gymnasium.spaces.Box(self.layout.low, self.layout.high, dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """A velocity command in [-1, 1]^2 (times the searcher's max speed)."""
        self._check_known(agent)
        return gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    @property
    def identity_field(self) -> tuple[int, int]:
        """``(start, stop)`` of the observation's agent-identity one-hot (row ``i`` of the
        one-hot is ``possible_agents[i]``): how agent-generic learners such as
        :class:`sb3_pmc.maddpg.MADDPG` tell the agents apart without knowing this env."""
        f = self.layout.fields["identity"]
        return (f.start, f.start + f.size)

    def _check_known(self, agent: str) -> None:
        if agent not in self.agent_index:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    @property
    def np_random(self) -> np.random.Generator:
        """The episode generator (seeded by :meth:`reset`)."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    # -- API -----------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode. ``seed`` seeds everything random in it; with ``None`` the
        generator continues (or is seeded from OS entropy the first time). ``options`` are
        accepted for API compatibility and unused."""
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        if self.config.map_seeds:  # a distribution of maps: this episode's, from its generator
            map_seed = int(self.np_random.choice(self.config.map_seeds))
            if map_seed != self.world.config.map_seed:
                self.world = World(self.config.replace(map_seed=map_seed))
        self.world.reset(self.np_random)
        self.agents = list(self.possible_agents)
        self._started = True
        self.trail.clear()
        self._record_trail()
        obs = self.world.observations()
        infos = self._infos(final=False)
        if self.render_mode == "human":
            self.render()
        return {a: obs[i] for i, a in enumerate(self.agents)}, infos

    def step(self, actions: Mapping[str, Any]):
        """One minute of the world: every searcher's action, then the evader, then detection.

        :param actions: one action per live agent, each a finite, real array of shape (2,).
        :raises ValueError: an action for an unknown agent, a missing action, or an action of
            the wrong shape, not numeric, complex or with NaN / inf; the env is left unchanged.
        :raises RuntimeError: ``step()`` before ``reset()``.
        :raises EpisodeOverError: ``step()`` after the episode ended (all agents terminated or
            truncated together); call ``reset()``. (The AEC version instead warns and ignores
            the call, as PettingZoo's ``OrderEnforcingWrapper`` does.)
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise EpisodeOverError(
                "step() called after the episode is over (all agents terminated or truncated); "
                "call reset() to start a new one"
            )
        world = self.world
        world.step(self._action_array(actions))
        self._record_trail()
        obs = world.observations()
        done = world.terminated or world.truncated
        agents = self.agents
        observations = {a: obs[i] for i, a in enumerate(agents)}
        rewards = {a: float(world.rewards[i]) for i, a in enumerate(agents)}
        terminations = dict.fromkeys(agents, world.terminated)
        truncations = dict.fromkeys(agents, world.truncated)
        infos = self._infos(final=done)
        if done:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _action_array(self, actions: Mapping[str, Any]) -> np.ndarray:
        # Runs every step (thousands a second): no per-agent conversion copies, and the rare
        # cases (not real numbers) are sorted out only when the dtype says so.
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict of agent -> action, got {type(actions).__name__}")
        agents = self.agents
        for agent in actions:
            if agent not in self.agent_index or agent not in agents:
                raise ValueError(f"action for unknown agent {agent!r}; live agents: {agents}")
        out = np.empty((len(agents), 2))
        for i, agent in enumerate(agents):
            if agent not in actions:
                raise ValueError(f"no action for agent {agent!r}")
            a = np.asarray(actions[agent])
            if a.dtype.kind not in "biuf":  # bool, int, unsigned, float: real numbers
                a = _real_action(agent, a)
            if a.shape != (2,):
                raise ValueError(f"action for agent {agent!r} must have shape (2,), got {a.shape}")
            out[i] = a
        if not np.isfinite(out).all():
            bad = agents[int(np.flatnonzero(~np.isfinite(out).all(axis=1))[0])]
            raise ValueError(f"action for agent {bad!r} contains NaN or inf: {actions[bad]!r}")
        return out

    def _infos(self, final: bool) -> dict[str, dict]:
        w = self.world
        if w.n_evaders > 1:
            common = self._multi_evader_infos()
        else:
            common = {
                "t": w.t,
                "evader_position": w.evader.position.copy(),
                "evader_velocity": w.evader.velocity.copy(),
                "detected_by": w.searcher_detected.copy(),
                "camera_detected": bool(w.camera_detected.any()),
                "evader_mode": w.evader.mode,
            }
        for value in common.values():  # shared by every agent's dict: make them read-only
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
        if final:
            common["episode_metrics"] = w.metrics.summary(w.reached_hideout())
        return {a: dict(common) for a in self.agents}

    def _multi_evader_infos(self) -> dict[str, Any]:
        """The infos of several evaders: each of today's keys with a leading evader axis,
        and ``evader_in_game``."""
        w = self.world
        return {
            "t": w.t,
            "evader_position": w.evader_xy.copy(),
            "evader_velocity": np.array([ev.velocity for ev in w.evaders]),
            "detected_by": w.detected.copy(),
            "camera_detected": w.camera_detections.any(axis=1),
            "evader_mode": tuple(ev.mode for ev in w.evaders),
            "evader_in_game": w.in_game.copy(),
        }

    def _record_trail(self) -> None:
        if self.render_mode is not None:
            w = self.world
            evader = w.evader.position if w.n_evaders == 1 else np.array([ev.position for ev in w.evaders])
            self.trail.append((evader.copy(), w.positions.copy()))

    def render(self) -> np.ndarray | None:
        """An RGB frame of the map (``render_mode="rgb_array"``); with ``"human"`` the same
        frame drawn in the window and ``None``; without a render mode ``None`` and a warning."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        from fugitive_escape import render

        frame = render.draw_frame(self.world, list(self.trail))
        if self.render_mode != "human":
            return frame
        if self.window is None:
            self.window = render.Window(self.metadata["name"], self.metadata["render_fps"])
        self.window.show(frame)
        return None

    def close(self) -> None:
        """Close the window of ``render_mode="human"`` (nothing else to release)."""
        if self.window is not None:
            self.window.close()
            self.window = None

    def state(self) -> np.ndarray:
        """Global state for centralised critics: every searcher's observation, concatenated
        (no hidden evader information)."""
        return self.world.observations().ravel()


def _real_action(agent: str, a: np.ndarray) -> np.ndarray:
    """``a`` (of a dtype other than bool / int / float) as float64, or a ValueError naming
    ``agent``: complex actions are refused, not silently cast to their real part."""
    if a.dtype.kind == "c":
        raise ValueError(
            f"action for agent {agent!r} is complex ({a.dtype}); actions must be real numbers, got {a!r}"
        )
    if a.dtype.kind != "O":  # strings, bytes, dates...
        raise ValueError(f"action for agent {agent!r} is not numeric: dtype {a.dtype}, got {a!r}")
    try:  # an object array of Python numbers; complex ones raise TypeError here
        return a.astype(np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"action for agent {agent!r} is not a real number array: {err}") from None
