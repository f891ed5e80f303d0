"""Balanced assignment of searchers to evaders: which evader each searcher follows.

With several evaders a team must split. The rule here is the optimal *balanced* assignment:
every evader gets ``floor(N / E)`` or ``ceil(N / E)`` of the ``N`` searchers (so none is left
alone while there are searchers enough: 3 + 3 for two evaders and six searchers, 2 + 2 + 2
for three), and among those splits the one with the least total cost (a searcher's cost for
an evader: its distance to where that evader is thought to be) is taken.

It is solved exactly by enumerating the balanced splits once (:func:`balanced_assignments`:
20 for six searchers and two evaders, 90 for three) and taking the cheapest per row
(:func:`assign`), which gives the optimum of ``scipy.optimize.linear_sum_assignment`` on the
same problem (each evader's column repeated by its capacity; tested) but vectorised over a
batch, in numpy or torch, and stateless: a features extractor can compute it from one
observation row, as a scripted team computes it from the same numbers. Ties go to the
first split in enumeration order (lexicographic in the searchers' evader indices).
"""

from __future__ import annotations

import itertools
from functools import lru_cache
from typing import TypeVar

import numpy as np

ArrayT = TypeVar("ArrayT")  # a numpy array or a torch tensor


@lru_cache(maxsize=32)
def _enumerate(n_searchers: int, n_evaders: int) -> np.ndarray:
    low, extra = divmod(n_searchers, n_evaders)
    rows = [
        split
        for split in itertools.product(range(n_evaders), repeat=n_searchers)
        if all(low <= c <= low + 1 for c in np.bincount(split, minlength=n_evaders))
        and int((np.bincount(split, minlength=n_evaders) == low + 1).sum()) == extra
    ]
    out = np.asarray(rows, dtype=np.int64).reshape(-1, n_searchers)
    out.setflags(write=False)
    return out


def balanced_assignments(n_searchers: int, n_evaders: int) -> np.ndarray:
    """Every balanced split of ``n_searchers`` among ``n_evaders``: ``(K, n_searchers)``
    evader indices, each evader followed by ``floor(N / E)`` or ``ceil(N / E)`` searchers
    (read-only, lexicographic order).

    :param n_searchers: searchers to split (at least 1).
    :param n_evaders: evaders (at least 1).
    :raises ValueError: a count below 1, or more splits than this rule enumerates
        (``n_evaders ** n_searchers`` over 10 million).
    """
    if n_searchers < 1 or n_evaders < 1:
        raise ValueError(f"need at least one searcher and one evader, got {n_searchers} and {n_evaders}")
    if n_evaders**n_searchers > 10_000_000:
        raise ValueError(f"{n_evaders} evaders and {n_searchers} searchers: too many splits to enumerate")
    return _enumerate(int(n_searchers), int(n_evaders))


def assign(cost: ArrayT) -> ArrayT:
    """The cheapest balanced split per row.

    :param cost: ``(..., N, E)`` the cost of searcher ``i`` following evader ``e`` (numpy or
        torch; a torch input gives a torch output on its device).
    :return: ``(..., N)`` int64 evader index per searcher.
    """
    n, e = cost.shape[-2], cost.shape[-1]
    splits = balanced_assignments(n, e)  # (K, N)
    searchers = np.arange(n)
    if isinstance(cost, np.ndarray):
        total = cost[..., searchers, splits].sum(axis=-1)  # (..., K)
        return splits[np.argmin(total, axis=-1)]
    import torch

    idx = torch.as_tensor(splits.copy(), device=cost.device)
    total = cost[..., torch.as_tensor(searchers, device=cost.device), idx].sum(dim=-1)
    return idx[torch.argmin(total, dim=-1)]


def group_sizes(assignment: np.ndarray, n_evaders: int) -> np.ndarray:
    """``(..., E)`` how many searchers follow each evader in ``(..., N)`` assignments.

    :param assignment: evader index per searcher.
    :param n_evaders: evaders.
    """
    a = np.asarray(assignment)
    return (a[..., None] == np.arange(n_evaders)).sum(axis=-2)
