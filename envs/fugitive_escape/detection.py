"""The detection model, vectorised over detectors (spec "Detection").

For a detector D and a target T at distance d::

    r100 = detection_factor * c(cell of D) * k(type of D) * speed(T) + 1
    d <  r100            -> detected with probability 1
    r100 <= d <= 3 r100  -> detected with probability 1 - (d - r100) / (2 r100)
    d >  3 r100          -> not detected

The terrain coefficient ``c`` is read at the detector's cell. The same formula serves the
evader looking for searchers (terrain read at the evader's cell, the searcher's speed).
"""

from __future__ import annotations

import numpy as np


def certain_range(
    detection_factor: float, visibility: np.ndarray | float, k: np.ndarray | float, speed
) -> np.ndarray:
    """``r100``: the distance within which detection is certain.

    :param detection_factor: the domain's detection factor (4.0 moderate).
    :param visibility: terrain coefficient at each detector's cell.
    :param k: type factor of each detector (camera 1.0, helicopter 0.5, search party 0.75).
    :param speed: the target's speed (cells / step), scalar or per detector.
    """
    return detection_factor * visibility * k * speed + 1.0


def detection_probability(distance: np.ndarray, r100: np.ndarray) -> np.ndarray:
    """Probability of detection at ``distance`` given the certain range ``r100`` (same shape).

    1 inside ``r100``, falling linearly to 0 at ``3 r100``, 0 beyond.
    """
    p = 1.0 - (np.asarray(distance, dtype=np.float64) - r100) / (2.0 * r100)
    return np.minimum(np.maximum(p, 0.0), 1.0)


def detect(
    detector_xy: np.ndarray,
    target_xy: np.ndarray,
    r100: np.ndarray,
    rng: np.random.Generator,
    active: np.ndarray | None = None,
) -> np.ndarray:
    """Draw which detectors see the target this step.

    :param detector_xy: ``(n, 2)`` detector positions in cells.
    :param target_xy: ``(2,)`` target position in cells.
    :param r100: ``(n,)`` certain range of each detector.
    :param rng: the episode's random generator (one uniform draw per detector, always, so
        the random stream does not depend on who is active).
    :param active: optional ``(n,)`` mask; inactive detectors (a grounded helicopter) never
        detect.
    :return: ``(n,)`` boolean array.
    """
    d = np.sqrt(((detector_xy - target_xy) ** 2).sum(axis=1))
    seen = rng.random(d.shape[0]) < detection_probability(d, r100)
    if active is not None:
        seen &= active
    return seen
