"""The oracle: a reference team told the evader's TRUE position (not observation-only).

Every searcher drives at full speed toward where the evader really is, routed like
PMC(Heu)+Highest-Prob (:class:`sb3_pmc.teams.FilterGuidedTeam` with ``highest_prob``):
the target clipped into the map and pushed out of mountains, a detour corner when a mountain
is in the way, then :func:`sb3_pmc.teams.steering.steer` at the searcher's top speed. The
only difference from that rule is the target: the true position instead of the filter's top
Gaussian. So its detection rate says how much a perfect filter would add to the rule (the
headroom of the learned part), not what a search team can do: no searcher ever sees the
evader's position.

How it gets the position: the team declares ``needs_true_state = True`` and the evaluation
harness (:func:`sb3_pmc.evaluation.evaluation.evaluate_policy_episodes`) then calls
:meth:`OracleTeam.observe_true_state` with each copy's ``info["evader_position"]`` (the
env's infos of the step that produced the observations) before every ``predict``; it never
does so for a team without the flag, so every observation-only team runs exactly as before.
A ``predict`` not preceded by ``observe_true_state`` is refused: an oracle fed nothing is
not silently another team. Its rows are labelled ``Oracle (true evader position; not
observation-only)`` and marked as reference rows in Table 3 and the generalisation grid.
"""

from __future__ import annotations

import numpy as np

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.teams.base import ScriptedTeam, TeamObservation
from sb3_pmc.teams.steering import steer

#: the row label of the oracle (Table 3, the generalisation grid, ``evaluate``)
ORACLE_LABEL = "Oracle (true evader position; not observation-only)"


class OracleTeam(ScriptedTeam):
    """Every searcher at full speed toward the evader's true position.

    :param config: the env's configuration.
    :param seed: seed of the team's generators (unused: the team is deterministic).
    """

    name = "oracle"
    needs_true_state = True

    def __init__(self, config: FugitiveConfig, seed: int | None = None) -> None:
        super().__init__(config, seed)
        self._true_position: np.ndarray | None = None

    def observe_true_state(self, evader_position: np.ndarray) -> None:
        """The evader's true position in each env copy, for the next :meth:`predict` only.

        :param evader_position: ``(n_copies, 2)`` cells (the env's ``info["evader_position"]``
            of the step whose observations the next ``predict`` gets), copies in batch order.
        :raises ValueError: not a finite ``(n_copies, 2)`` array.
        """
        pos = np.asarray(evader_position, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2 or not np.isfinite(pos).all():
            raise ValueError(f"evader_position must be finite with shape (n_copies, 2), got {pos.shape}")
        self._true_position = pos

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """As :meth:`ScriptedTeam.predict`, after :meth:`observe_true_state` for these copies.

        :raises ValueError: no true position given since the last call, or one for another
            number of copies than the observation holds.
        """
        if self._true_position is None:
            raise ValueError(
                "the oracle team needs the evader's true position before every predict "
                "(observe_true_state); evaluate it with sb3_pmc.evaluation.evaluation"
            )
        n_copies = np.asarray(observation).reshape(-1, self.layout.size).shape[0] // self.n_agents
        if self._true_position.shape[0] != n_copies:
            raise ValueError(
                f"the oracle got the evader's position for {self._true_position.shape[0]} copies, "
                f"the observation holds {n_copies}"
            )
        try:
            return super().predict(observation, state, episode_start, deterministic)
        finally:
            self._true_position = None  # one position per step: never act on a stale one

    def _act(self, obs: TeamObservation, ids: np.ndarray, speed: np.ndarray) -> np.ndarray:
        targets = np.repeat(self._true_position[:, None, :], ids.shape[1], axis=1)  # (C, N, 2)
        # routed as PMC(Heu)+Highest-Prob routes its target (see FilterGuidedTeam._act)
        flat = self.steering.push_out(self.steering.clip(targets.reshape(-1, 2)))
        waypoints = self.steering.waypoint(obs.position.reshape(-1, 2), flat).reshape(targets.shape)
        return steer(obs.position, waypoints, speed)
