"""Search teams guided by a learned filter, without learning (the paper's ablations).

- ``highest_prob`` (PMC(Heu)+Highest-Prob): every searcher drives to the mean of the
  filter's most probable Gaussian.
- ``search`` (PMC(Heu)+Search): the searchers are split among the Gaussians in proportion
  to their weights (largest remainders; the heaviest Gaussian first, each taking its
  nearest free searchers), and each searches around its Gaussian's mean on a circle whose
  radius follows the Gaussian's spread (at least ``min_radius`` cells), moving around it
  step by step.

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
    :param filter_checkpoint: a ``detections`` filter checkpoint (PMC or FC).
    :param mode: ``"highest_prob"`` or ``"search"``.
    :param min_radius: smallest search circle, cells.
    :param orbit_step: how far around the circle a searcher moves per step, in radians.
    """

    name = "filter_guided"

    def __init__(
        self,
        config: FugitiveConfig,
        seed: int | None = None,
        filter_checkpoint: str | None = None,
        mode: str = "highest_prob",
        min_radius: float = 40.0,
        orbit_step: float = 0.15,
    ) -> None:
        super().__init__(config, seed)
        if mode not in ("highest_prob", "search"):
            raise ValueError(f"mode must be 'highest_prob' or 'search', got {mode!r}")
        if filter_checkpoint is None:
            raise ValueError("a filter-guided team needs filter_checkpoint (a PMC or FC checkpoint)")
        from sb3_pmc.filters import load_filter

        self.filter = load_filter(filter_checkpoint, expected_layout=self.layout)
        if self.filter.input_kind != "detections":
            raise ValueError(f"a {self.filter.arch!r} filter reads observation windows; use pmc or fc")
        self.mode, self.min_radius, self.orbit_step = mode, min_radius, orbit_step
        self.filter_checkpoint = filter_checkpoint
        self._raw: np.ndarray | None = None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        # the filter needs the raw detection fields; the base class decodes the rest
        self._raw = np.asarray(observation, dtype=np.float32).reshape(-1, self.layout.size)
        return super().predict(observation, state, episode_start, deterministic)

    def _allocate_state(self, n_copies: int) -> None:
        self.phase = np.zeros((n_copies, self.n_agents))

    def _reset_state(self, copies: np.ndarray) -> None:
        self.phase[copies] = np.linspace(0.0, 2.0 * np.pi, self.n_agents, endpoint=False)

    def mixture(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per copy: weights ``(C, K)``, means ``(C, K, 2)`` and sigmas ``(C, K, 2)`` in cells."""
        first_rows = self._raw.reshape(self.n_copies, self.n_agents, -1)[:, 0]
        m = self.filter.predict(torch.from_numpy(first_rows))
        size = self.config.map_size
        return m.weights.numpy(), m.means.numpy() * size, m.sigmas.numpy() * size

    def _act(self, obs: TeamObservation, ids: np.ndarray, speed: np.ndarray) -> np.ndarray:
        weights, means, sigmas = self.mixture()
        n_copies, n = ids.shape
        targets = np.empty((n_copies, n, 2))
        for c in range(n_copies):
            if self.mode == "highest_prob":
                targets[c] = means[c, int(np.argmax(weights[c]))]
                continue
            k_of = self._split(weights[c], means[c], obs.position[c])
            radius = np.maximum(np.sqrt((sigmas[c, k_of] ** 2).sum(axis=1)), self.min_radius)
            self.phase[c] += self.orbit_step
            offset = np.stack([np.cos(self.phase[c]), np.sin(self.phase[c])], axis=1) * radius[:, None]
            targets[c] = means[c, k_of] + offset
        flat = self.steering.push_out(self.steering.clip(targets.reshape(-1, 2)))
        waypoints = self.steering.waypoint(obs.position.reshape(-1, 2), flat).reshape(targets.shape)
        return steer(obs.position, waypoints, speed)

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
