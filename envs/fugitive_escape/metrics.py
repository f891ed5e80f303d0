"""Episode metrics used in every table (spec "Episode metrics").

- detection rate: fraction of steps in which a search party or the helicopter detects the
  evader (camera-only detections do not count);
- closest distance: mean over steps of the distance from the evader to the nearest search
  party or helicopter, divided by the map size;
- reward: mean over steps of the whole team's summed reward;
- length (steps) and whether the evader reached a hideout.

With several evaders (``n_evaders > 1``) each evader's detection rate and closest distance
are taken over the steps it is in the game (until it reaches a hideout); the summary's
``detection_rate`` and ``closest_distance`` are their means over the evaders,
``any_detection_rate`` the fraction of the episode's steps in which a searcher detects at
least one evader, ``reached_hideout`` whether all reached one, ``evaders_reached_hideout``
how many did, and ``per_evader`` one dict per evader (``detection_rate``,
``closest_distance``, ``length``: its steps in the game, ``reached_hideout``).
"""

from __future__ import annotations

import numpy as np

METRIC_NAMES = ("detection_rate", "closest_distance", "reward", "length", "reached_hideout")
#: the summary's further keys with several evaders
MULTI_EVADER_METRIC_NAMES = ("any_detection_rate", "evaders_reached_hideout", "per_evader")
#: the keys of each ``per_evader`` dict
PER_EVADER_METRIC_NAMES = ("detection_rate", "closest_distance", "length", "reached_hideout")


class EpisodeMetrics:
    """Accumulates one episode's metrics, one :meth:`update` per env step (one evader)."""

    def __init__(self) -> None:
        self.length = 0
        self._detected_steps = 0
        self._closest_sum = 0.0
        self._reward_sum = 0.0

    def update(self, searcher_detected: bool, closest_distance: float, team_reward: float) -> None:
        """Record one step.

        :param searcher_detected: a search party or helicopter detected the evader this step.
        :param closest_distance: distance from the evader to the nearest searcher / map size.
        :param team_reward: sum of all searchers' rewards this step.
        """
        self.length += 1
        self._detected_steps += bool(searcher_detected)
        self._closest_sum += float(closest_distance)
        self._reward_sum += float(team_reward)

    def summary(self, reached_hideout: bool) -> dict[str, float | int | bool]:
        """The metrics of the episode so far (means over its steps)."""
        n = max(self.length, 1)
        return {
            "detection_rate": self._detected_steps / n,
            "closest_distance": self._closest_sum / n,
            "reward": self._reward_sum / n,
            "length": self.length,
            "reached_hideout": bool(reached_hideout),
        }


class MultiEvaderMetrics:
    """One episode's metrics with several evaders, one :meth:`update` per env step.

    :param n_evaders: evaders of the game.
    """

    def __init__(self, n_evaders: int) -> None:
        self.n_evaders = n_evaders
        self.length = 0
        self._reward_sum = 0.0
        self._any_detected_steps = 0
        # Python lists: a few evaders, updated thousands of times a second
        self._in_game_steps = [0] * n_evaders
        self._detected_steps = [0] * n_evaders
        self._closest_sum = [0.0] * n_evaders

    def update(
        self,
        in_game: list[bool],
        searcher_detected: list[bool],
        closest_distance: list[float],
        team_reward: float,
    ) -> None:
        """Record one step.

        :param in_game: ``n_evaders`` flags: the evaders that were in the game this step.
        :param searcher_detected: ``n_evaders`` flags: a searcher detected that evader.
        :param closest_distance: ``n_evaders`` distances from each evader to its nearest
            searcher / map size (read for the evaders in the game only).
        :param team_reward: sum of all searchers' rewards this step.
        """
        self.length += 1
        self._reward_sum += float(team_reward)
        any_detected = False
        for e, playing in enumerate(in_game):
            if playing:
                self._in_game_steps[e] += 1
                self._closest_sum[e] += float(closest_distance[e])
                if searcher_detected[e]:
                    self._detected_steps[e] += 1
                    any_detected = True
        self._any_detected_steps += any_detected

    def summary(self, reached_hideout: np.ndarray) -> dict:
        """The metrics of the episode so far (see the module docstring).

        :param reached_hideout: ``(n_evaders,)`` which evaders reached a hideout.
        """
        steps = np.maximum(self._in_game_steps, 1)
        rates = np.array(self._detected_steps) / steps
        closest = np.array(self._closest_sum) / steps
        reached = np.asarray(reached_hideout, dtype=bool)
        per_evader = [
            {
                "detection_rate": float(rates[e]),
                "closest_distance": float(closest[e]),
                "length": int(self._in_game_steps[e]),
                "reached_hideout": bool(reached[e]),
            }
            for e in range(self.n_evaders)
        ]
        n = max(self.length, 1)
        return {
            "detection_rate": float(rates.mean()),
            "closest_distance": float(closest.mean()),
            "reward": self._reward_sum / n,
            "length": self.length,
            "reached_hideout": bool(reached.all()),
            "any_detection_rate": self._any_detected_steps / n,
            "evaders_reached_hideout": int(reached.sum()),
            "per_evader": per_evader,
        }
