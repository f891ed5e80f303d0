"""Schedules of a value over training, in SB3's ``progress_remaining`` (1 at the start, 0 at the end).

A leaf (stdlib only): the zoo's config builds them from ``lin_<start>`` and the safe loader
(:mod:`sb3_pmc.maddpg.safe_load`) rebuilds them from a zip's JSON.
"""

from __future__ import annotations


class LinearSchedule:
    """A schedule ``start -> end`` linear in SB3's ``progress_remaining`` (1 at the start of
    training, 0 at the end); what ``lin_<start>`` in the YAML means (``end`` = 0).

    A class, not a lambda, so the saved model pickles it by reference.

    :param start: value at the start of training.
    :param end: value at the end.
    """

    def __init__(self, start: float, end: float = 0.0) -> None:
        self.start = float(start)
        self.end = float(end)

    def __call__(self, progress_remaining: float) -> float:
        return self.end + (self.start - self.end) * float(progress_remaining)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LinearSchedule) and (self.start, self.end) == (other.start, other.end)

    def __hash__(self) -> int:
        return hash((self.start, self.end))

    def __repr__(self) -> str:
        return f"LinearSchedule(start={self.start!r}, end={self.end!r})"
