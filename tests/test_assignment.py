"""The balanced assignment of searchers to evaders (sb3_pmc.common.assignment)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from sb3_pmc.common.assignment import assign, balanced_assignments, group_sizes


@pytest.mark.parametrize(("n", "e", "count"), [(6, 1, 1), (6, 2, 20), (6, 3, 90), (6, 4, 1080), (2, 3, 6)])
def test_every_split_is_balanced_and_each_is_enumerated_once(n, e, count):
    splits = balanced_assignments(n, e)
    assert splits.shape == (count, n)
    assert len({tuple(s) for s in splits}) == count
    sizes = group_sizes(splits, e)
    assert (sizes.max(axis=1) - sizes.min(axis=1) <= 1).all() and (sizes.sum(axis=1) == n).all()


def _scipy_optimum(cost: np.ndarray) -> float:
    """linear_sum_assignment with each evader's column repeated by its capacity; the
    ``floor(N / E)`` first copies made mandatory by a large discount (every evader gets them)."""
    n, e = cost.shape
    low, extra = divmod(n, e)
    big = 1e6
    cols = [cost[:, k] - big for k in range(e) for _ in range(low)] + [cost[:, k] for k in range(e)] * (
        extra > 0
    )
    rows, chosen = linear_sum_assignment(np.stack(cols, axis=1))
    return float(np.stack(cols, axis=1)[rows, chosen].sum() + big * low * e)


@pytest.mark.parametrize(("n", "e"), [(6, 2), (6, 3), (6, 4), (5, 2)])
def test_the_split_is_the_optimum_of_linear_sum_assignment(n, e):
    rng = np.random.default_rng(7)
    cost = rng.uniform(0, 100, size=(40, n, e))
    chosen = assign(cost)
    totals = np.take_along_axis(cost, chosen[..., None], axis=-1)[..., 0].sum(axis=-1)
    np.testing.assert_allclose(totals, [_scipy_optimum(c) for c in cost], rtol=0, atol=1e-6)
    sizes = group_sizes(chosen, e)
    assert (sizes.max(axis=-1) - sizes.min(axis=-1) <= 1).all()


def test_torch_and_numpy_agree_over_a_batch():
    cost = np.random.default_rng(3).uniform(0, 1, size=(4, 5, 6, 3))
    out = assign(torch.as_tensor(cost))
    assert isinstance(out, torch.Tensor)
    np.testing.assert_array_equal(out.numpy(), assign(cost))


def test_near_searchers_follow_their_evader():
    # searchers 0-2 sit on evader 0, 3-5 on evader 1: the split keeps them there
    cost = np.array([[0.0, 9.0]] * 3 + [[9.0, 0.0]] * 3)
    np.testing.assert_array_equal(assign(cost), [0, 0, 0, 1, 1, 1])
    # all six nearer evader 0: three must still go to evader 1
    cost = np.array([[0.0, 5.0], [0.0, 1.0], [0.0, 9.0], [0.0, 2.0], [0.0, 3.0], [0.0, 8.0]])
    np.testing.assert_array_equal(assign(cost), [0, 1, 0, 1, 1, 0])


def test_bad_counts_are_refused():
    with pytest.raises(ValueError, match="at least one searcher"):
        balanced_assignments(0, 2)
    with pytest.raises(ValueError, match="too many splits"):
        balanced_assignments(20, 5)
