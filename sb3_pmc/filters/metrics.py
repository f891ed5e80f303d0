"""The filter metrics of the paper's Tables 1 and 2 (spec ``filters.md``), coordinates in [0, 1].

- LL: mean log-likelihood of the true position under the predicted mixture (higher better);
- ADE: ``sum_i lambda_i * ||mu_i - y||`` (lower better);
- CTP (confidence threshold percentage): for each Gaussian, the probability mass inside a
  +-0.05 box around the truth; ``CTP = sum_i lambda_i * [mass_i >= 0.5]``, averaged over steps;
- RT: forward time of one batch (:func:`forward_time`, median of repeats, batch size stated).
"""

from __future__ import annotations

import math
import statistics
import time

import torch

from sb3_pmc.filters.mixture import Mixture, log_likelihood

CTP_HALF_WIDTH = 0.05
CTP_THRESHOLD = 0.5


def ade(mixture: Mixture, y: torch.Tensor) -> torch.Tensor:
    """``(B,)`` weighted average displacement ``sum_i lambda_i ||mu_i - y||``."""
    distance = torch.linalg.vector_norm(mixture.means - y[:, None, :], dim=-1)
    return (mixture.weights * distance).sum(dim=-1)


def box_mass(mixture: Mixture, y: torch.Tensor, half_width: float = CTP_HALF_WIDTH) -> torch.Tensor:
    """``(B, K)`` probability mass of each Gaussian inside the box ``y +- half_width``."""
    upper = (y[:, None, :] + half_width - mixture.means) / mixture.sigmas
    lower = (y[:, None, :] - half_width - mixture.means) / mixture.sigmas
    per_axis = 0.5 * (torch.erf(upper / math.sqrt(2.0)) - torch.erf(lower / math.sqrt(2.0)))
    return per_axis.prod(dim=-1)


def ctp(mixture: Mixture, y: torch.Tensor) -> torch.Tensor:
    """``(B,)`` confidence threshold percentage of each step."""
    confident = (box_mass(mixture, y) >= CTP_THRESHOLD).to(mixture.log_weights.dtype)
    return (mixture.weights * confident).sum(dim=-1)


def evaluate_mixture(mixture: Mixture, y: torch.Tensor) -> dict[str, float]:
    """Mean LL, ADE and CTP over a batch."""
    return {
        "ll": float(log_likelihood(mixture, y).mean()),
        "ade": float(ade(mixture, y).mean()),
        "ctp": float(ctp(mixture, y).mean()),
    }


def forward_time(model: torch.nn.Module, x: torch.Tensor, repeats: int = 50, warmup: int = 5) -> float:
    """Median seconds of one no-grad forward pass of ``model`` on the batch ``x``."""
    model.eval()
    times = []
    with torch.no_grad():
        for _ in range(warmup):
            model(x)
        for _ in range(repeats):
            t0 = time.perf_counter()
            model(x)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)
