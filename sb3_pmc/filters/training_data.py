"""Tensors for fitting and scoring filters, cut from a :class:`sb3_pmc.data.dataset.Dataset`.

``"detections"`` filters get the detection fields of each row; ``"sequence"`` filters get
the window of the team's observations over the last ``window`` steps of the same episode
(oldest first), the first step repeated before the episode's start; in a dataset of
several evaders, of the same episode and evader (each its own sequence:
:func:`sb3_pmc.data.dataset.sequence_starts`). Windows are gathered per batch, so memory
stays that of the dataset.
"""

from __future__ import annotations

import numpy as np
import torch

from sb3_pmc.data.dataset import Dataset, sequence_starts


class FilterData:
    """Inputs and targets of one dataset for one kind of filter.

    :param dataset: a loaded dataset.
    :param kind: ``"detections"`` or ``"sequence"``.
    :param window: steps per sequence window.
    """

    def __init__(self, dataset: Dataset, kind: str, window: int = 16) -> None:
        if kind not in ("detections", "sequence"):
            raise ValueError(f"kind must be 'detections' or 'sequence', got {kind!r}")
        self.kind, self.window = kind, window
        self.episode = np.asarray(dataset["episode"])
        self.y = torch.from_numpy(np.asarray(dataset["evader_position"], dtype=np.float32))
        if kind == "detections":
            self.x = torch.from_numpy(np.asarray(dataset["detection_fields"], dtype=np.float32))
        else:
            self.x = torch.from_numpy(np.asarray(dataset["observations"], dtype=np.float32))
            # index of each row's sequence start: windows never reach into another episode
            # (nor another evader's rows of the same episode)
            n = len(self.episode)
            first = sequence_starts(dataset.arrays)
            self._episode_start = np.maximum.accumulate(np.where(first, np.arange(n), 0))

    def __len__(self) -> int:
        return int(self.y.shape[0])

    def batch(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x, y)`` for the given row indices."""
        rows = np.asarray(rows)
        if self.kind == "detections":
            return self.x[rows], self.y[rows]
        offsets = np.arange(self.window - 1, -1, -1)
        idx = np.maximum(rows[:, None] - offsets[None, :], self._episode_start[rows][:, None])
        return self.x[torch.from_numpy(idx)], self.y[rows]

    def split_by_episode(self, val_fraction: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Row indices ``(train, validation)``, whole episodes on each side."""
        episodes = np.unique(self.episode)
        rng = np.random.default_rng(seed)
        n_val = max(1, round(val_fraction * len(episodes))) if len(episodes) > 1 else 0
        val_eps = rng.choice(episodes, size=n_val, replace=False) if n_val else np.array([])
        is_val = np.isin(self.episode, val_eps)
        return np.flatnonzero(~is_val), np.flatnonzero(is_val)
