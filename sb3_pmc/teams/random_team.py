"""The random search team (spec "Baseline search policies"; it makes the "random" dataset).

Every step each searcher picks a uniformly random direction and a speed uniform in
``[0, v_max]``, i.e. an action of norm uniform in [0, 1]. It ignores its observation.
"""

from __future__ import annotations

import numpy as np

from sb3_pmc.teams.base import ScriptedTeam, TeamObservation


class RandomTeam(ScriptedTeam):
    """Random direction, uniform speed in ``[0, v_max]``, every step.

    :param config: the env's configuration.
    :param seed: seed of the team's generators (one per env copy).
    """

    name = "random"

    def _act(self, obs: TeamObservation, ids: np.ndarray, speed: np.ndarray) -> np.ndarray:
        n_copies, n = ids.shape
        out = np.empty((n_copies, n, 2))
        for c in range(n_copies):
            draw = self.rngs[c].random((n, 2))
            angle = 2.0 * np.pi * draw[:, 0]
            out[c, :, 0] = draw[:, 1] * np.cos(angle)
            out[c, :, 1] = draw[:, 1] * np.sin(angle)
        return out
