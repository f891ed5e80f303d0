"""Learned filters: where is the evader, given the team's sparse detections?

Every filter maps what the search team knows to a mixture of 8 diagonal Gaussians over the
evader's position in [0, 1]^2 (:mod:`sb3_pmc.filters.mixture`). Architectures: ``pmc``
(the paper's, as the authors' code builds it), ``pmc_v1`` (this package's first PMC, which
old checkpoints load as), ``fc``, ``lstm``, ``gnn``, ``vrnn``, ``vrnn_gnn``; load any
checkpoint with :func:`load_filter`.
"""

from sb3_pmc.filters.base import (
    FILTERS,
    BaseFilter,
    FilterCheckpointError,
    ShippedFilterMismatch,
    UnfinishedFitError,
    load_filter,
)
from sb3_pmc.filters.graph import GNNFilter, GraphEncoder, VRNNGNNFilter
from sb3_pmc.filters.mixture import Mixture, MixtureDecoder, log_likelihood, mixture_nll
from sb3_pmc.filters.pmc import FCFilter, PMCFilter, PMCv1Filter
from sb3_pmc.filters.recurrent import LSTMFilter, VRNNFilter

__all__ = [
    "FILTERS",
    "BaseFilter",
    "FCFilter",
    "FilterCheckpointError",
    "GNNFilter",
    "GraphEncoder",
    "LSTMFilter",
    "Mixture",
    "MixtureDecoder",
    "PMCFilter",
    "PMCv1Filter",
    "ShippedFilterMismatch",
    "UnfinishedFitError",
    "VRNNFilter",
    "VRNNGNNFilter",
    "load_filter",
    "log_likelihood",
    "make_filter",
    "mixture_nll",
]


def make_filter(arch: str, layout, **hparams) -> BaseFilter:
    """A new filter of architecture ``arch`` for ``layout``.

    :raises ValueError: an unknown architecture or argument.
    """
    if arch not in FILTERS:
        raise ValueError(f"unknown filter {arch!r}; choose from {sorted(FILTERS)}")
    try:
        return FILTERS[arch](layout, **hparams)
    except TypeError as err:
        raise ValueError(f"bad arguments for filter {arch!r}: {err}") from None
