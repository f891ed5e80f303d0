"""Search teams guided by a learned filter, without learning (the paper's ablations).

- ``highest_prob`` (PMC(Heu)+Highest-Prob): every searcher drives to the mean of the
  filter's most probable Gaussian.
- ``search`` (PMC(Heu)+Search): the searchers are split among the Gaussians in proportion
  to their weights (largest remainders; the heaviest Gaussian first, each taking its
  nearest free searchers), and each searches around its Gaussian's mean on a circle whose
  radius follows the Gaussian's spread (at least ``min_radius`` cells), moving around it
  step by step.
- ``highest_prob`` with ``spread_k > 1`` (``highest-prob-spread:CKPT``, a departure, issue 23
  item 6): the helicopters and the ``spread_leaders`` search parties nearest to it drive to
  the heaviest Gaussian's mean, the other parties to the next ``spread_k - 1`` Gaussians
  (counts by largest remainders of their weights, the heavier first, each taking its
  nearest free parties); a Gaussian lighter than ``spread_min_weight`` gets none (its
  parties stay with the heaviest).
- ``slow_radius > 0`` (``highest-prob-slow:CKPT``, a departure): a searcher within
  ``slow_radius`` cells of its target moves at most ``slow_speed`` cells a step (the evader
  sees a searcher from farther the faster it moves, and then evades).
- ``straight=True`` (``highest-prob-straight:CKPT``): every searcher heads for its target
  in a straight line, as the features extractor's ``prior_action`` does (no detour around
  mountains, the target not pushed out of them): the scripted team that residual actors
  start from, measured on its own.

The filter reads the detection fields of the team's observation, like the features
extractor does; the team never sees ``infos``.
"""

from __future__ import annotations

import numpy as np
import torch

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.teams.base import ScriptedTeam, TeamObservation
from sb3_pmc.teams.steering import steer


class FilterGuidedTeam(ScriptedTeam):
    """Drive the searchers by a filter's mixture over the evader position.

    :param config: the env's configuration.
    :param seed: seed of the team's generators (unused: the team is deterministic).
    :param filter: a loaded ``detections`` filter (PMC or FC) of the env's observation layout;
        :func:`sb3_pmc.evaluation.evaluation.filter_guided_team` loads it from a checkpoint
        (teams sit below the filters: they take one, they do not load one).
    :param mode: ``"highest_prob"`` or ``"search"``.
    :param min_radius: smallest search circle, cells.
    :param orbit_step: how far around the circle a searcher moves per step, in radians.
    :param spread_k: ``highest_prob`` only: the searchers are spread over the ``spread_k``
        heaviest Gaussians (1: all to the heaviest, the paper's rule).
    :param spread_leaders: search parties sent with the helicopters to the heaviest Gaussian
        when spreading.
    :param spread_min_weight: a Gaussian lighter than this gets no searcher when spreading.
    :param slow_radius: within this many cells of its target a searcher slows down (0: never).
    :param slow_speed: the speed cap there, cells / step (a searcher's own top speed if lower).
    :param straight: head for the target in a straight line (no detour, no push out of the
        mountains), as the features extractor's ``prior_action``.
    :param filter_checkpoint: the file ``filter`` was loaded from (kept as the team's record).
    """

    name = "filter_guided"

    def __init__(
        self,
        config: FugitiveConfig,
        seed: int | None = None,
        filter: torch.nn.Module | None = None,
        mode: str = "highest_prob",
        min_radius: float = 40.0,
        orbit_step: float = 0.15,
        spread_k: int = 1,
        spread_leaders: int = 2,
        spread_min_weight: float = 0.05,
        slow_radius: float = 0.0,
        slow_speed: float = 15.0,
        straight: bool = False,
        filter_checkpoint: str | None = None,
    ) -> None:
        super().__init__(config, seed)
        if mode not in ("highest_prob", "search"):
            raise ValueError(f"mode must be 'highest_prob' or 'search', got {mode!r}")
        if spread_k < 1 or spread_leaders < 0 or not 0.0 <= spread_min_weight <= 1.0:
            raise ValueError(
                f"spread_k must be >= 1, spread_leaders >= 0 and spread_min_weight in [0, 1]; got "
                f"{spread_k}, {spread_leaders}, {spread_min_weight}"
            )
        if spread_k > 1 and mode != "highest_prob":
            raise ValueError(f"spread_k applies to mode 'highest_prob', not {mode!r}")
        if not slow_radius >= 0.0 or not slow_speed > 0.0:
            raise ValueError(f"slow_radius must be >= 0 and slow_speed > 0; got {slow_radius}, {slow_speed}")
        self.spread_k, self.spread_leaders, self.spread_min_weight = (
            spread_k,
            spread_leaders,
            spread_min_weight,
        )
        self.slow_radius, self.slow_speed = slow_radius, slow_speed
        self.straight = bool(straight)
        if filter is None:
            raise ValueError(
                "a filter-guided team needs a filter (filter_guided_team loads one from "
                "filter_checkpoint, a PMC or FC checkpoint)"
            )
        self.filter = filter
        if self.filter.input_kind != "detections":
            raise ValueError(f"a {self.filter.arch!r} filter reads observation windows; use pmc or fc")
        self.mode, self.min_radius, self.orbit_step = mode, min_radius, orbit_step
        self.filter_checkpoint = filter_checkpoint
        self._raw: np.ndarray | None = None
        self._mixture: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        # the filter needs the raw detection fields; the base class decodes the rest
        self._raw = np.asarray(observation, dtype=np.float32).reshape(-1, self.layout.size)
        self._mixture = None
        return super().predict(observation, state, episode_start, deterministic)

    def _allocate_state(self, n_copies: int) -> None:
        self.phase = np.zeros((n_copies, self.n_agents))

    def _reset_state(self, copies: np.ndarray) -> None:
        self.phase[copies] = np.linspace(0.0, 2.0 * np.pi, self.n_agents, endpoint=False)

    def mixture(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per copy: weights ``(C, K)``, means ``(C, K, 2)`` and sigmas ``(C, K, 2)`` in cells, of
        the last :meth:`predict`'s observations (computed once per call)."""
        if self._mixture is None:
            first_rows = self._raw.reshape(self.n_copies, self.n_agents, -1)[:, 0]
            m = self.filter.predict(torch.from_numpy(first_rows))
            size = self.config.map_size
            self._mixture = (m.weights.numpy(), m.means.numpy() * size, m.sigmas.numpy() * size)
        return self._mixture

    def _act(self, obs: TeamObservation, ids: np.ndarray, speed: np.ndarray) -> np.ndarray:
        weights, means, sigmas = self.mixture()
        n_copies, n = ids.shape
        targets = np.empty((n_copies, n, 2))
        for c in range(n_copies):
            if self.mode == "highest_prob" and self.spread_k > 1:
                targets[c] = means[c, self._spread(weights[c], means[c], obs.position[c], ids[c])]
                continue
            if self.mode == "highest_prob":
                targets[c] = means[c, int(np.argmax(weights[c]))]
                continue
            k_of = self._split(weights[c], means[c], obs.position[c])
            radius = np.maximum(np.sqrt((sigmas[c, k_of] ** 2).sum(axis=1)), self.min_radius)
            self.phase[c] += self.orbit_step
            offset = np.stack([np.cos(self.phase[c]), np.sin(self.phase[c])], axis=1) * radius[:, None]
            targets[c] = means[c, k_of] + offset
        if self.straight:
            flat, waypoints = targets.reshape(-1, 2), targets
        else:
            flat = self.steering.push_out(self.steering.clip(targets.reshape(-1, 2)))
            waypoints = self.steering.waypoint(obs.position.reshape(-1, 2), flat).reshape(targets.shape)
        actions = steer(obs.position, waypoints, speed)
        if self.slow_radius > 0.0:
            # a searcher near its target moves at most slow_speed (action norm = speed / top speed)
            near = np.linalg.norm(flat.reshape(targets.shape) - obs.position, axis=-1) <= self.slow_radius
            cap = np.where(near, np.minimum(self.slow_speed / speed, 1.0), 1.0)
            norm = np.linalg.norm(actions, axis=-1)
            actions = actions * np.minimum(1.0, cap / np.maximum(norm, 1e-12))[..., None]
        return actions

    def _spread(
        self, weights: np.ndarray, means: np.ndarray, positions: np.ndarray, ids: np.ndarray
    ) -> np.ndarray:
        """The Gaussian each searcher drives to when spreading over the ``spread_k`` heaviest:
        the helicopters and the ``spread_leaders`` parties nearest to the heaviest mean go
        there; the other parties are split over the next ones by largest remainders of their
        weights (a Gaussian under ``spread_min_weight`` gets none), the heavier first, each
        taking its nearest free parties; the rest stay with the heaviest.

        :param weights: ``(K,)`` mixture weights.
        :param means: ``(K, 2)`` means, cells.
        :param positions: ``(N, 2)`` searcher positions, cells, rows in identity order.
        :param ids: ``(N,)`` agent identities.
        :return: ``(N,)`` Gaussian index of each searcher.
        """
        order = np.argsort(-weights, kind="stable")
        top = order[0]
        k_of = np.full(len(positions), top, dtype=np.int64)
        parties = np.flatnonzero(~self.is_helicopter[ids])
        d_top = np.linalg.norm(positions[parties] - means[top], axis=1)
        free = parties[np.argsort(d_top, kind="stable")][self.spread_leaders :]
        others = [k for k in order[1 : self.spread_k] if weights[k] >= self.spread_min_weight]
        if not others or not len(free):
            return k_of
        quota = weights[others] / weights[others].sum() * len(free)
        counts = np.floor(quota).astype(int)
        for j in np.argsort(-(quota - counts), kind="stable")[: len(free) - counts.sum()]:
            counts[j] += 1
        for k, count in zip(others, counts, strict=True):
            if count == 0:
                continue
            d = np.linalg.norm(positions[free] - means[k], axis=1)
            chosen = np.argsort(d, kind="stable")[:count]
            k_of[free[chosen]] = k
            free = np.delete(free, chosen)
        return k_of

    def _split(self, weights: np.ndarray, means: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """The Gaussian each searcher searches: counts by largest remainders, nearest first."""
        n = len(positions)
        quota = weights * n
        counts = np.floor(quota).astype(int)
        for k in np.argsort(-(quota - counts), kind="stable")[: n - counts.sum()]:
            counts[k] += 1
        free = np.ones(n, dtype=bool)
        k_of = np.zeros(n, dtype=np.int64)
        for k in np.argsort(-weights, kind="stable"):
            if counts[k] == 0:
                continue
            d = np.where(free, np.linalg.norm(positions - means[k], axis=1), np.inf)
            chosen = np.argsort(d, kind="stable")[: counts[k]]
            k_of[chosen] = k
            free[chosen] = False
        return k_of
