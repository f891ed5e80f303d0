"""Recurrent sequence baselines: LSTM and VRNN over the team's recent observations.

Both read windows ``(B, W, A, D)`` from :class:`sb3_pmc.filters.training_data.FilterData`:
the last ``W = 16`` steps of every searcher's observation, oldest first. Each step is the
whole team's observations flattened (``A * D`` values, detection fields included), encoded
by a linear layer, and the recurrent state after the last step goes to the shared
:class:`MixtureDecoder`.

- LSTM: ``relu(linear)`` encoder, a one-layer LSTM (hidden 32), its last hidden state.
- VRNN (Chung et al. 2015, hidden 32, latent 8): per step a prior ``p(z_t | h_{t-1})`` and
  an encoder ``q(z_t | x_t, h_{t-1})``, both diagonal Gaussians, and
  ``h_t = GRU([phi_x(x_t), phi_z(z_t)], h_{t-1})``; the decoder reads ``h_T`` (which already
  depends on ``z_T``). The loss is the mixture NLL plus ``kl_weight`` (0.01) times the KL
  summed over steps. There is no reconstruction term for ``x``: the latent only has to
  help predict the evader's position.

The VRNN's recurrence (:class:`VRNNCell`, :class:`VRNNCore`) takes already-encoded
per-step features, so :mod:`sb3_pmc.filters.graph` reuses it with a graph encoder
(VRNN-GNN) through :class:`VariationalRecurrentFilter`.
"""

from __future__ import annotations

import torch
from torch import nn

from fugitive_escape.observation import ObservationLayout
from sb3_pmc.filters.base import BaseFilter, mlp, register_filter
from sb3_pmc.filters.mixture import N_GAUSSIANS, Mixture, MixtureDecoder, mixture_nll

WINDOW = 16
STD_MIN = 1e-3  # keeps the KL's log(sigma) finite


def check_window(model: BaseFilter, x: torch.Tensor, fixed_length: bool = False) -> None:
    """Refuse anything but a ``(B, W, A, D)`` window of ``model.layout``'s observations.

    :param model: the filter (its layout and window).
    :param x: the input batch.
    :param fixed_length: also require ``W == model.window`` (models with a layer over time).
    """
    lay = model.layout
    ok = x.dim() == 4 and x.shape[2] == lay.n_searchers and x.shape[3] == lay.size
    if ok and fixed_length:
        ok = x.shape[1] == model.window
    if not ok:
        steps = model.window if fixed_length else "W"
        raise ValueError(
            f"{model.arch} expects windows of shape (B, {steps}, {lay.n_searchers}, {lay.size}) "
            f"(steps, searchers, observation), got {tuple(x.shape)}"
        )


def diagonal_gaussian(params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean, std)`` from a ``(..., 2 * L)`` tensor of means and pre-softplus stds."""
    mean, raw = params.chunk(2, dim=-1)
    return mean, nn.functional.softplus(raw) + STD_MIN


def gaussian_kl(
    mean_q: torch.Tensor, std_q: torch.Tensor, mean_p: torch.Tensor, std_p: torch.Tensor
) -> torch.Tensor:
    """``KL(q || p)`` of diagonal Gaussians, summed over the last axis."""
    var_ratio = (std_q / std_p).pow(2)
    mahalanobis = ((mean_q - mean_p) / std_p).pow(2)
    return 0.5 * (var_ratio + mahalanobis - 1.0 - var_ratio.log()).sum(dim=-1)


@register_filter
class LSTMFilter(BaseFilter):
    """Linear encoder of the flattened team observation per step, an LSTM, the decoder.

    :param layout: the env's observation layout.
    :param hidden: encoder width and LSTM hidden size (published: 32).
    :param n_gaussians: mixture components.
    """

    arch = "lstm"
    input_kind = "sequence"
    window = WINDOW

    def __init__(self, layout: ObservationLayout, hidden: int = 32, n_gaussians: int = N_GAUSSIANS) -> None:
        super().__init__(layout, n_gaussians)
        self.hparams["hidden"] = hidden
        self.encoder = nn.Linear(layout.n_searchers * layout.size, hidden)
        self.lstm = nn.LSTM(hidden, hidden, batch_first=True)
        self.decoder = MixtureDecoder(hidden, n_gaussians)

    def forward(self, x: torch.Tensor) -> Mixture:
        check_window(self, x)
        steps = torch.relu(self.encoder(x.flatten(start_dim=2)))
        # nn.LSTM runs the whole window in one fused call: no Python loop over time
        _, (h_last, _) = self.lstm(steps)
        return self.decoder(h_last[-1])


class VRNNCell(nn.Module):
    """One VRNN step on an already-encoded input ``phi_x(x_t)``.

    :param feature_dim: size of ``phi_x(x_t)``.
    :param hidden: recurrent state size (and width of the prior/encoder/phi_z layers).
    :param latent: size of ``z_t``.
    """

    def __init__(self, feature_dim: int, hidden: int, latent: int) -> None:
        super().__init__()
        self.hidden_size, self.latent = hidden, latent
        self.prior = mlp(hidden, hidden, 2 * latent, layers=1)
        # the encoder's first layer is split so the x part runs once for the whole window
        self.encoder_x = nn.Linear(feature_dim, hidden)
        self.encoder_h = nn.Linear(hidden, hidden, bias=False)
        self.encoder_out = nn.Linear(hidden, 2 * latent)
        self.phi_z = nn.Sequential(nn.Linear(latent, hidden), nn.ReLU())
        self.gru = nn.GRUCell(feature_dim + hidden, hidden)

    def forward(
        self, feature: torch.Tensor, encoded_x: torch.Tensor, h: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(h_t, z_t, KL_t (B,))`` from ``phi_x(x_t)``, ``encoder_x(phi_x(x_t))`` and ``h_{t-1}``."""
        mean_p, std_p = diagonal_gaussian(self.prior(h))
        mean_q, std_q = diagonal_gaussian(self.encoder_out(torch.relu(encoded_x + self.encoder_h(h))))
        # reparameterised sample while training; the posterior mean makes eval deterministic
        z = mean_q + std_q * torch.randn_like(std_q) if self.training else mean_q
        h = self.gru(torch.cat([feature, self.phi_z(z)], dim=-1), h)
        return h, z, gaussian_kl(mean_q, std_q, mean_p, std_p)


class VRNNCore(nn.Module):
    """A :class:`VRNNCell` run over a window of per-step features ``(B, W, F)``.

    :param feature_dim: size of the per-step features.
    :param hidden: recurrent state size.
    :param latent: size of ``z_t``.
    """

    def __init__(self, feature_dim: int, hidden: int, latent: int) -> None:
        super().__init__()
        self.cell = VRNNCell(feature_dim, hidden, latent)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(h_T (B, hidden), KL summed over steps (B,))``."""
        encoded = self.cell.encoder_x(features)  # all steps in one matmul
        h = features.new_zeros(features.shape[0], self.cell.hidden_size)
        kl = features.new_zeros(features.shape[0])
        for t in range(features.shape[1]):
            h, _, kl_t = self.cell(features[:, t], encoded[:, t], h)
            kl = kl + kl_t
        return h, kl


class VariationalRecurrentFilter(BaseFilter):
    """A VRNN over per-step features from :meth:`step_features`, then the decoder.

    Subclasses define ``step_features(x) -> (B, W, feature_dim)`` and build
    ``self.core`` / ``self.decoder`` with :meth:`build_vrnn`.

    :param layout: the env's observation layout.
    :param hidden: recurrent state size.
    :param n_gaussians: mixture components.
    :param latent: size of ``z_t``.
    :param kl_weight: weight of the KL term in :meth:`training_loss`.
    """

    input_kind = "sequence"
    window = WINDOW

    def __init__(
        self,
        layout: ObservationLayout,
        hidden: int = 32,
        n_gaussians: int = N_GAUSSIANS,
        latent: int = 8,
        kl_weight: float = 0.01,
    ) -> None:
        super().__init__(layout, n_gaussians)
        self.hparams.update(hidden=hidden, latent=latent, kl_weight=kl_weight)
        self.kl_weight = kl_weight

    def build_vrnn(self, feature_dim: int) -> None:
        """Create the recurrence and decoder for per-step features of ``feature_dim``."""
        hidden = self.hparams["hidden"]
        self.core = VRNNCore(feature_dim, hidden, self.hparams["latent"])
        self.decoder = MixtureDecoder(hidden, self.n_gaussians)

    def step_features(self, x: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def mixture_and_kl(self, x: torch.Tensor) -> tuple[Mixture, torch.Tensor]:
        """The mixture and each window's KL summed over steps ``(B,)``."""
        h, kl = self.core(self.step_features(x))
        return self.decoder(h), kl

    def forward(self, x: torch.Tensor) -> Mixture:
        return self.mixture_and_kl(x)[0]

    def training_loss(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(NLL + kl_weight * mean over the batch of the KL summed over steps, NLL)``."""
        mixture, kl = self.mixture_and_kl(x)
        nll = mixture_nll(mixture, y)
        return nll + self.kl_weight * kl.mean(), nll


@register_filter
class VRNNFilter(VariationalRecurrentFilter):
    """VRNN whose per-step input is ``relu(linear)`` of the flattened team observation.

    :param layout: the env's observation layout.
    :param hidden: encoder width and recurrent state size (published: 32).
    :param n_gaussians: mixture components.
    :param latent: size of ``z_t`` (published: 8).
    :param kl_weight: weight of the KL term (published: 0.01).
    """

    arch = "vrnn"

    def __init__(
        self,
        layout: ObservationLayout,
        hidden: int = 32,
        n_gaussians: int = N_GAUSSIANS,
        latent: int = 8,
        kl_weight: float = 0.01,
    ) -> None:
        super().__init__(layout, hidden, n_gaussians, latent, kl_weight)
        self.phi_x = nn.Linear(layout.n_searchers * layout.size, hidden)
        self.build_vrnn(hidden)

    def step_features(self, x: torch.Tensor) -> torch.Tensor:
        check_window(self, x)
        return torch.relu(self.phi_x(x.flatten(start_dim=2)))
