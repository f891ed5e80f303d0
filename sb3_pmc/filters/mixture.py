"""The mixture-density decoder every filter shares, and its negative log-likelihood.

A filter outputs ``N_g`` (default 8) diagonal 2-D Gaussians over the evader's position in
``[0, 1]^2``: weights ``lambda_i`` (a softmax mixed with a small floor), means ``mu_i``
(squashed into ``[0, 1]`` by a sigmoid) and standard deviations ``sigma_i`` (softplus,
floored and capped). The NLL is computed in log space with ``logsumexp``, so it stays
finite for a far-away truth and for sigma at its floor.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

N_GAUSSIANS = 8
SIGMA_MIN = 1e-3  # 2.4 cells: a floor that keeps the log-likelihood bounded
SIGMA_MAX = 1.0  # the whole map
WEIGHT_FLOOR = 1e-4
_LOG_2PI = math.log(2.0 * math.pi)


class Mixture(NamedTuple):
    """Parameters of a batch of mixtures: ``log_weights (B, K)``, ``means (B, K, 2)``,
    ``sigmas (B, K, 2)``."""

    log_weights: torch.Tensor
    means: torch.Tensor
    sigmas: torch.Tensor

    @property
    def weights(self) -> torch.Tensor:
        """``(B, K)`` mixture weights lambda_i (sum to 1)."""
        return self.log_weights.exp()


class MixtureDecoder(nn.Module):
    """Linear heads from an embedding to the mixture parameters.

    :param in_dim: size of the embedding.
    :param n_gaussians: number of components N_g.
    """

    def __init__(self, in_dim: int, n_gaussians: int = N_GAUSSIANS) -> None:
        super().__init__()
        self.n_gaussians = n_gaussians
        self.logits = nn.Linear(in_dim, n_gaussians)
        self.mean = nn.Linear(in_dim, 2 * n_gaussians)
        self.sigma = nn.Linear(in_dim, 2 * n_gaussians)

    def forward(self, embedding: torch.Tensor) -> Mixture:
        k = self.n_gaussians
        weights = torch.softmax(self.logits(embedding), dim=-1)
        weights = weights * (1.0 - k * WEIGHT_FLOOR) + WEIGHT_FLOOR
        means = torch.sigmoid(self.mean(embedding)).view(-1, k, 2)
        sigmas = nn.functional.softplus(self.sigma(embedding)).view(-1, k, 2) + SIGMA_MIN
        return Mixture(weights.log(), means, sigmas.clamp(max=SIGMA_MAX))


def component_log_prob(mixture: Mixture, y: torch.Tensor) -> torch.Tensor:
    """``(B, K)`` log density of ``y (B, 2)`` under each diagonal Gaussian."""
    z = (y[:, None, :] - mixture.means) / mixture.sigmas
    return -(mixture.sigmas.log() + 0.5 * _LOG_2PI + 0.5 * z * z).sum(dim=-1)


def log_likelihood(mixture: Mixture, y: torch.Tensor) -> torch.Tensor:
    """``(B,)`` log-likelihood of ``y`` under each mixture (log-space, logsumexp)."""
    return torch.logsumexp(mixture.log_weights + component_log_prob(mixture, y), dim=-1)


def mixture_nll(mixture: Mixture, y: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood of ``y (B, 2)`` (the training loss)."""
    return -log_likelihood(mixture, y).mean()
