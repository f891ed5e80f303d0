"""Episode metrics used in every table (spec "Episode metrics").

- detection rate: fraction of steps in which a search party or the helicopter detects the
  evader (camera-only detections do not count);
- closest distance: mean over steps of the distance from the evader to the nearest search
  party or helicopter, divided by the map size;
- reward: mean over steps of the whole team's summed reward;
- length (steps) and whether the evader reached a hideout.
"""

from __future__ import annotations

METRIC_NAMES = ("detection_rate", "closest_distance", "reward", "length", "reached_hideout")


class EpisodeMetrics:
    """Accumulates one episode's metrics, one :meth:`update` per env step."""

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
