"""Datasets whose target is the evader's position some steps ahead.

The env moves the searchers, then the evader, then checks detection: a searcher acting on
the observation of step ``t`` is detected against (or detects) the evader at ``t + 1``. A
filter fitted to predict that position ("one step ahead", a departure from the paper's
filters, which estimate the current one) tells an actor where to be, not where the evader
was. :func:`shift_targets` makes such a dataset from a collected one: row ``t`` keeps its
inputs (detection fields, observations, ``detected``, ``t``) and takes the evader position
and velocity of row ``t + steps`` of the same episode; the last ``steps`` rows of each
episode, which have no such row, are dropped. In a dataset of several evaders the rows of
each (episode, evader) are shifted alike, within that evader's own rows.

``python -m sb3_pmc.shift_dataset --data data/heuristic_train --out data/heuristic_train_ahead1``
writes the folder (``--steps``, default 1); its metadata says ``target_steps_ahead`` and
the source dataset's sha256.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sb3_pmc.data.dataset import ARRAYS, EVADER_ARRAY, Dataset, load_dataset, save_dataset, sequence_starts

#: the arrays that take the value of the row ``steps`` ahead
TARGETS = ("evader_position", "evader_velocity")


def shift_targets(dataset: Dataset, steps: int = 1) -> dict[str, np.ndarray]:
    """The arrays of ``dataset`` with its targets ``steps`` steps ahead (see the module).

    :param dataset: a loaded dataset (rows in episode, then time order).
    :param steps: how far ahead, >= 1.
    :raises ValueError: ``steps < 1``, or rows that are not consecutive steps of an episode.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    t = np.asarray(dataset["t"])
    n = len(t)
    # a sequence: an episode, or (episode, evader) in a dataset of several evaders
    starts = sequence_starts(dataset.arrays)
    sequence = np.cumsum(starts)
    ahead = np.arange(n) + steps
    valid = ahead < n
    valid[valid] = (sequence[ahead[valid]] == sequence[valid]) & (t[ahead[valid]] == t[valid] + steps)
    # every row but the last `steps` of a sequence has its successor `steps` rows later
    lengths = np.diff(np.r_[np.flatnonzero(starts), n])
    if int(valid.sum()) != int(np.maximum(lengths - steps, 0).sum()):
        raise ValueError("the dataset's rows are not consecutive steps of each episode")
    rows = np.flatnonzero(valid)
    names = [*ARRAYS, *([EVADER_ARRAY] if EVADER_ARRAY in dataset.arrays else [])]
    out = {name: np.asarray(dataset[name])[rows] for name in names}
    for name in TARGETS:
        out[name] = np.asarray(dataset[name])[rows + steps]
    return out


def write_shifted(source: str | Path, out: str | Path, steps: int = 1, overwrite: bool = False) -> Path:
    """Write the ``steps``-ahead dataset of ``source`` to ``out`` (atomically, as any dataset).

    :raises FileExistsError: ``out`` is not empty and ``overwrite`` is not set.
    """
    dataset = load_dataset(source)
    meta = dataset.metadata
    return save_dataset(
        out,
        shift_targets(dataset, steps),
        meta["env_kwargs"],
        meta["policy"],
        meta["seeds"],
        overwrite=overwrite,
        extra_metadata={"target_steps_ahead": steps, "source_data_sha256": meta["data_sha256"]},
    )
