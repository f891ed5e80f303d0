"""The mixture-density decoder every filter shares, and its negative log-likelihood.

A filter outputs ``N_g`` (default 8) diagonal 2-D Gaussians over the evader's position in
``[0, 1]^2``: weights ``lambda_i``, means ``mu_i`` and standard deviations ``sigma_i``.

- **Weights**: a softmax mixed with a small floor :data:`WEIGHT_FLOOR`, renormalised so they
  still sum to 1 (the authors' code adds 1e-4 to the softmax without renormalising).
- **Means** (:data:`MEAN_MODES`): ``"sigmoid"`` squashes into ``(0, 1)`` (it never reaches 0
  or 1, and copying an input position needs the network to learn its logit);
  ``"clip"`` is the authors' ``torch.clip(linear, 0, 1)``: the identity inside ``[0, 1]``,
  so a linear path can copy the motion estimate, but zero gradient outside it;
  ``"linear"`` leaves them unbounded (only the PMC prior network's auxiliary heads, as in
  the authors' ``MixtureDensityMLP``).
- **Sigmas** (:data:`SIGMA_MODES`): ``"softplus"`` or the authors' ``"exp"``, plus the
  floor :data:`SIGMA_MIN`, capped at :data:`SIGMA_MAX`.

**One sigma floor for every model**: :data:`SIGMA_MIN` = 1e-3 (2.4 cells), for all six
architectures and every mean / sigma mode. The log-likelihood of a 2-D Gaussian is at most
``-2 log(sigma) - log(2 pi)`` = 11.98 with it, so the LL columns are bounded by the same
number for every model. (The authors' code uses 1e-4, bound 16.6; keeping 1e-3 also keeps
every checkpoint written before the floor was made explicit exactly as it was.)

The NLL is computed in log space with ``logsumexp``, so it stays finite for a far-away truth
and for sigma at its floor.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

N_GAUSSIANS = 8
SIGMA_MIN = 1e-3  # 2.4 cells: the one floor of every model; it bounds the log-likelihood
SIGMA_MAX = 1.0  # the whole map
WEIGHT_FLOOR = 1e-4
MEAN_MODES = ("sigmoid", "clip", "linear")
SIGMA_MODES = ("softplus", "exp")
_LOG_2PI = math.log(2.0 * math.pi)
# exp(raw) + SIGMA_MIN reaches the cap at raw = log(SIGMA_MAX - SIGMA_MIN): clamping raw there
# first gives the same values and gradients as capping afterwards, without exp overflowing
# to inf (whose clamped gradient, 0 * inf, is NaN)
_EXP_RAW_MAX = math.log(SIGMA_MAX - SIGMA_MIN)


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


def check_mode(name: str, value: str, choices: tuple[str, ...]) -> str:
    """``value`` if it is one of ``choices``, else a ValueError naming ``name``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}; got {value!r}")
    return value


def mixture_weights(logits: torch.Tensor) -> torch.Tensor:
    """``(B, K)`` weights: softmax of ``logits`` with the floor, still summing to 1."""
    k = logits.shape[-1]
    return torch.softmax(logits, dim=-1) * (1.0 - k * WEIGHT_FLOOR) + WEIGHT_FLOOR


def mixture_means(raw: torch.Tensor, mode: str) -> torch.Tensor:
    """Means from the linear head's output ``raw``, by ``mode`` (:data:`MEAN_MODES`)."""
    if mode == "sigmoid":
        return torch.sigmoid(raw)
    if mode == "clip":
        return torch.clip(raw, 0.0, 1.0)  # the authors' decoder.py; gradient 0 outside [0, 1]
    return raw


def mixture_sigmas(raw: torch.Tensor, mode: str) -> torch.Tensor:
    """Standard deviations in ``[SIGMA_MIN, SIGMA_MAX]`` from ``raw``, by ``mode``."""
    if mode == "exp":
        return torch.exp(raw.clamp(max=_EXP_RAW_MAX)) + SIGMA_MIN
    return (nn.functional.softplus(raw) + SIGMA_MIN).clamp(max=SIGMA_MAX)


class MixtureDecoder(nn.Module):
    """Linear heads from an embedding (or one embedding per head) to the mixture parameters.

    :param in_dim: size of the embedding.
    :param n_gaussians: number of components N_g.
    :param means: how the mean head's output becomes a mean (:data:`MEAN_MODES`).
    :param sigmas: how the sigma head's output becomes a sigma (:data:`SIGMA_MODES`).
    """

    def __init__(
        self, in_dim: int, n_gaussians: int = N_GAUSSIANS, means: str = "sigmoid", sigmas: str = "softplus"
    ) -> None:
        super().__init__()
        self.n_gaussians = n_gaussians
        self.means_mode = check_mode("means", means, MEAN_MODES)
        self.sigmas_mode = check_mode("sigmas", sigmas, SIGMA_MODES)
        self.logits = nn.Linear(in_dim, n_gaussians)
        self.mean = nn.Linear(in_dim, 2 * n_gaussians)
        self.sigma = nn.Linear(in_dim, 2 * n_gaussians)

    def forward(self, embedding: torch.Tensor) -> Mixture:
        """The mixture from one embedding ``(B, in_dim)`` read by all three heads."""
        return self.heads(embedding, embedding, embedding)

    def heads(self, weights_in: torch.Tensor, means_in: torch.Tensor, sigmas_in: torch.Tensor) -> Mixture:
        """The mixture from one embedding per head (the authors' PMC has three)."""
        k = self.n_gaussians
        weights = mixture_weights(self.logits(weights_in))
        means = mixture_means(self.mean(means_in), self.means_mode).view(-1, k, 2)
        sigmas = mixture_sigmas(self.sigma(sigmas_in), self.sigmas_mode).view(-1, k, 2)
        return Mixture(weights.log(), means, sigmas)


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
