"""PMC, the paper's prior-motion combined filter, and FC, its closest baseline.

PMC (paper section "PMC Filter System Design"):

- prior network: an MLP on (x0, y0, t), what past trajectories say about where evaders go;
- motion model: constant velocity from the last detection,
  ``x_hat = x_last + dt * v_last``, computed inside the model from the detection fields,
  then an MLP on (x_hat, y_hat, dt);
- confidence network: an MLP on the six inputs (t, x0, y0, x_hat, y_hat, dt) gives one
  scalar ``alpha`` (softmax over two; the paper's scalar weight, not the authors' code's one
  alpha per head), and ``G = alpha * prior + (1 - alpha) * motion``;
- the shared mixture decoder on ``G``.

FC gets the same raw information, (t, x0, y0, last two detections (t, x, y, vx, vy), dt),
through a plain MLP and the same decoder.
"""

from __future__ import annotations

import torch

from fugitive_escape.observation import ObservationLayout
from sb3_pmc.filters.base import BaseFilter, mlp, register_filter
from sb3_pmc.filters.mixture import N_GAUSSIANS, Mixture, MixtureDecoder


@register_filter
class PMCFilter(BaseFilter):
    """Prior network + constant-velocity motion model + confidence weight.

    :param layout: the env's observation layout.
    :param hidden: width of every hidden layer (published: 16).
    :param n_gaussians: mixture components (published: 8).
    """

    arch = "pmc"

    def __init__(self, layout: ObservationLayout, hidden: int = 16, n_gaussians: int = N_GAUSSIANS) -> None:
        super().__init__(layout, n_gaussians)
        self.hparams["hidden"] = hidden
        self.prior = mlp(3, hidden, hidden)
        self.motion = mlp(3, hidden, hidden)
        self.confidence = mlp(6, hidden, 2)
        self.decoder = MixtureDecoder(hidden, n_gaussians)

    def embed(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The fused embedding ``G`` and ``alpha`` (weight of the prior), from observations."""
        f = self.fields.decode(self.fields.of(x))
        prior = self.prior(torch.cat([f["start"], f["t"]], dim=-1))
        motion = self.motion(torch.cat([f["motion"], f["dt"]], dim=-1))
        inputs = torch.cat([f["t"], f["start"], f["motion"], f["dt"]], dim=-1)
        alpha = torch.softmax(self.confidence(inputs), dim=-1)[..., :1]
        return alpha * prior + (1.0 - alpha) * motion, alpha

    def forward(self, x: torch.Tensor) -> Mixture:
        return self.decoder(self.embed(x)[0])


@register_filter
class FCFilter(BaseFilter):
    """An MLP on the raw detection information PMC sees.

    :param layout: the env's observation layout.
    :param hidden: width of the hidden layers (published: 32).
    :param n_gaussians: mixture components.
    """

    arch = "fc"

    def __init__(self, layout: ObservationLayout, hidden: int = 32, n_gaussians: int = N_GAUSSIANS) -> None:
        super().__init__(layout, n_gaussians)
        self.hparams["hidden"] = hidden
        self.encoder = mlp(14, hidden, hidden)
        self.decoder = MixtureDecoder(hidden, n_gaussians)

    def forward(self, x: torch.Tensor) -> Mixture:
        f = self.fields.decode(self.fields.of(x))
        raw = torch.cat([f["t"], f["start"], f["last"], f["previous"], f["dt"]], dim=-1)
        return self.decoder(torch.relu(self.encoder(raw)))
