"""Datasets whose target is the evader's position some steps ahead.

The env moves the searchers, then the evader, then checks detection: a searcher acting on
the observation of step ``t`` is detected against (or detects) the evader at ``t + 1``. A
filter fitted to predict that position ("one step ahead", a departure from the paper's
filters, which estimate the current one) tells an actor where to be, not where the evader
was. :func:`shift_targets` makes such a dataset from a collected one: row ``t`` keeps its
inputs (detection fields, observations, ``detected``, ``t``) and takes the evader position
and velocity of row ``t + steps`` of the same episode; the last ``steps`` rows of each
episode, which have no such row, are dropped.

``python -m sb3_pmc.shift_dataset --data data/heuristic_train --out data/heuristic_train_ahead1``
writes the folder (``--steps``, default 1); its metadata says ``target_steps_ahead`` and
the source dataset's sha256.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sb3_pmc.data.dataset import ARRAYS, Dataset, load_dataset, save_dataset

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
    episode, t = np.asarray(dataset["episode"]), np.asarray(dataset["t"])
    n = len(t)
    ahead = np.arange(n) + steps
    valid = ahead < n
    valid[valid] = (episode[ahead[valid]] == episode[valid]) & (t[ahead[valid]] == t[valid] + steps)
    # every row but the last `steps` of an episode has its successor `steps` rows later
    starts = np.r_[True, episode[1:] != episode[:-1]]
    lengths = np.diff(np.r_[np.flatnonzero(starts), n])
    if int(valid.sum()) != int(np.maximum(lengths - steps, 0).sum()):
        raise ValueError("the dataset's rows are not consecutive steps of each episode")
    rows = np.flatnonzero(valid)
    out = {name: np.asarray(dataset[name])[rows] for name in ARRAYS}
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
