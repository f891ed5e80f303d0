"""A one-evader team against several evaders: the searchers split, each follows one evader.

The paper defines its teams (the heuristic, EED, PMC+Highest-Prob, and the oracle reference)
for one evader. With ``n_evaders > 1`` (a departure: the paper's first future-work item),
:class:`EvaderSplitTeam` plays one copy of the one-evader team per evader, each reading that
evader's view of the observations (:meth:`fugitive_escape.ObservationLayout.single_evader_view`,
laid out as the one-evader game), and every step splits the searchers among the evaders by the
optimal balanced assignment of :mod:`sb3_pmc.common.assignment` (each evader followed by
``floor(N / E)`` or ``ceil(N / E)`` searchers: 3 + 3 for two evaders, 2 + 2 + 2 for three),
the cost of a searcher for an evader being its distance to where that evader is thought to be:

- filter-guided teams: the mean of the filter's most probable Gaussian for that evader (what
  PMC+Highest-Prob drives to), so the split is the one the features extractor's prior action
  uses for several evaders;
- the heuristic, EED and the random team: the evader's latest detection (its start before one);
- the oracle: the evader's true position, split among the evaders still in the game only (the
  oracle is told which have left; an observation-only team is not, and keeps following an
  evader's last records after it has reached a hideout).

A searcher then takes the action its evader's copy of the team gives it. Every copy acts for
every searcher at every step, so its memory (spiral progress, targets) is that of the
one-evader team and stays consistent when a searcher changes evader. With one evader the
wrapper is not used (:func:`sb3_pmc.teams.make_team` returns the team itself).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import ObservationLayout, record_exists, record_position
from sb3_pmc.common.assignment import assign
from sb3_pmc.teams.base import ScriptedTeam, observation_batch

#: builds a one-evader team: (config with n_evaders 1, seed) -> team
TeamFactory = Callable[[FugitiveConfig, "int | None"], ScriptedTeam]


class EvaderSplitTeam:
    """One copy of a one-evader team per evader, the searchers split among them.

    :param config: the env's configuration (``n_evaders`` > 1).
    :param seed: the team's seed (each evader's copy gets its own seed derived from it).
    :param make_team: builds the one-evader team from a one-evader config and a seed.
    """

    def __init__(self, config: FugitiveConfig, seed: int | None, make_team: TeamFactory) -> None:
        if config.n_evaders < 2:
            raise ValueError(f"EvaderSplitTeam is for several evaders, got n_evaders={config.n_evaders}")
        self.config = config
        self.layout = ObservationLayout.for_config(config)
        self.n_evaders = config.n_evaders
        self.n_agents = config.n_searchers
        one = config.replace(n_evaders=1, evader_starts=config.evader_starts[:1])
        self.teams: list[ScriptedTeam] = [
            make_team(one, _evader_seed(seed, e)) for e in range(self.n_evaders)
        ]
        first = self.teams[0]
        self.name = f"{first.name}_split"
        self.needs_true_state: bool = bool(getattr(first, "needs_true_state", False))
        self._single = self.layout.single_evader_layout()
        self._true: tuple[np.ndarray, np.ndarray] | None = None
        #: ``(n_copies, n_agents)`` the evader each searcher followed at the last step,
        #: in identity order (for diagnostics: how the searchers split over time)
        self.last_assignment = np.zeros((0, self.n_agents), dtype=np.int64)

    @property
    def filter(self):
        """The filter of a filter-guided team (every evader's copy shares it), else None."""
        return getattr(self.teams[0], "filter", None)

    # -- SB3-style interface ---------------------------------------------------------------
    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for a batch of searcher observations (see :meth:`ScriptedTeam.predict`).

        :param observation: ``(n_copies * n_agents, obs_dim)`` rows, copy-major, agent-minor.
        :param state: returned unchanged.
        :param episode_start: ``(n_copies,)`` or ``(n_copies * n_agents,)`` booleans.
        :param deterministic: ignored.
        """
        obs = observation_batch(observation, self.layout.size, self.n_agents)
        n_copies = obs.shape[0] // self.n_agents
        true = self._take_true_state(n_copies)
        per_evader = []
        for e, team in enumerate(self.teams):
            if true is not None:
                team.observe_true_state(true[0][:, e])
            actions, _ = team.predict(
                self.layout.single_evader_view(obs, e), None, episode_start, deterministic
            )
            per_evader.append(actions.reshape(n_copies, self.n_agents, 2))
        ids = np.argmax(obs.reshape(n_copies, self.n_agents, -1)[:, :, self.layout["identity"]], axis=2)
        chosen = self._split(obs, ids, true)  # (C, N) identity order
        self.last_assignment = chosen
        row_evader = np.take_along_axis(chosen, ids, axis=1)  # (C, N) row order
        stacked = np.stack(per_evader, axis=0)  # (E, C, N, 2)
        out = np.take_along_axis(stacked, row_evader[None, :, :, None], axis=0)[0]
        return out.reshape(-1, 2).astype(np.float32), state

    def observe_true_state(
        self, evader_position: np.ndarray, evader_in_game: np.ndarray | None = None
    ) -> None:
        """The evaders' true positions (the oracle only), for the next :meth:`predict`.

        :param evader_position: ``(n_copies, n_evaders, 2)`` cells.
        :param evader_in_game: ``(n_copies, n_evaders)`` booleans (all in the game if None).
        :raises ValueError: arrays of the wrong shape, or a team that is observation-only.
        """
        if not self.needs_true_state:
            raise ValueError(f"{self.name} is observation-only: it takes no true state")
        pos = np.asarray(evader_position, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[1:] != (self.n_evaders, 2) or not np.isfinite(pos).all():
            raise ValueError(
                f"evader_position must be finite with shape (n_copies, {self.n_evaders}, 2), got {pos.shape}"
            )
        playing = (
            np.ones(pos.shape[:2], dtype=bool) if evader_in_game is None else np.asarray(evader_in_game, bool)
        )
        if playing.shape != pos.shape[:2]:
            raise ValueError(f"evader_in_game must have shape {pos.shape[:2]}, got {playing.shape}")
        self._true = (pos, playing)

    def reset(self) -> None:
        """Forget every copy's memory."""
        for team in self.teams:
            team.reset()

    def seed_copies(self, episode_seeds: Sequence[int]) -> None:
        """Seed each evader's copy of the team per episode (see :meth:`ScriptedTeam.seed_copies`).

        :param episode_seeds: one seed per env copy.
        """
        for team in self.teams:
            team.seed_copies(episode_seeds)

    # -- the split -------------------------------------------------------------------------
    def estimates(self, obs: np.ndarray) -> np.ndarray:
        """``(C, E, 2)`` where each evader is thought to be, cells (see the module docstring).

        :param obs: ``(C * N, obs_dim)`` observations (called after the teams acted on them).
        """
        n_copies = obs.shape[0] // self.n_agents
        first = obs.reshape(n_copies, self.n_agents, -1)[:, 0]
        out = np.empty((n_copies, self.n_evaders, 2))
        for e, team in enumerate(self.teams):
            mixture = getattr(team, "mixture", None)
            if callable(mixture):  # a filter-guided team: its top Gaussian's mean
                weights, means, _ = mixture()
                out[:, e] = np.take_along_axis(means, np.argmax(weights, axis=1)[:, None, None], axis=1)[:, 0]
                continue
            view = self.layout.single_evader_view(first, e)
            last = self._single.get(view, "last_detection")
            start = self._single.get(view, "evader_start") * self.config.map_size
            seen = record_position(self._single.denormalise_detection(last))
            out[:, e] = np.where(record_exists(last, keepdims=True), seen, start)
        return out

    def _split(self, obs: np.ndarray, ids: np.ndarray, true) -> np.ndarray:
        n_copies = ids.shape[0]
        rows = obs.reshape(n_copies, self.n_agents, -1)
        own = np.empty((n_copies, self.n_agents, 2))
        np.put_along_axis(
            own, ids[:, :, None], self.layout.get(rows, "own_position") * self.config.map_size, axis=1
        )
        targets = self.estimates(obs) if true is None else true[0]
        cost = np.linalg.norm(own[:, :, None, :] - targets[:, None, :, :], axis=-1)  # (C, N, E)
        if true is None or true[1].all():
            return assign(cost)
        chosen = np.empty((n_copies, self.n_agents), dtype=np.int64)
        for c in range(n_copies):  # the oracle splits among the evaders still in the game
            playing = np.flatnonzero(true[1][c])
            if playing.size == 0:
                playing = np.arange(self.n_evaders)
            chosen[c] = playing[assign(cost[c][:, playing])]
        return chosen

    def _take_true_state(self, n_copies: int):
        if not self.needs_true_state:
            return None
        if self._true is None or self._true[0].shape[0] != n_copies:
            raise ValueError(
                f"{self.name} needs the evaders' true positions for {n_copies} copies before every "
                "predict (observe_true_state); evaluate it with sb3_pmc.evaluation.evaluation"
            )
        true, self._true = self._true, None  # one state per step: never act on a stale one
        return true


def _evader_seed(seed: int | None, evader: int) -> int | None:
    """Evader ``evader``'s copy's seed: the team's own for evader 0, a derived one otherwise."""
    if seed is None or evader == 0:
        return seed
    return int(np.random.SeedSequence([int(seed), evader]).generate_state(1)[0])
