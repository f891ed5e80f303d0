"""Graph sequence baselines: GNN and VRNN-GNN over the team's recent observations.

Both read windows ``(B, W, A, D)`` (the last ``W = 16`` steps of every searcher's
observation, oldest first). At each step the searchers form a complete graph: node ``i``
starts from ``relu(W_in o_i)`` of its own observation, then two rounds of message passing
``h_i' = relu(W_self h_i + mean_{j != i} W_msg h_j)``, and the nodes are mean-pooled into
one step embedding (:class:`GraphEncoder`, plain torch, batched over windows, steps and
agents at once).

- GNN: the 16 step embeddings are concatenated and mixed by one linear layer over time —
  deliberately not recurrent, so it differs from the LSTM — then the mixture decoder.
- VRNN-GNN: the VRNN of :mod:`sb3_pmc.filters.recurrent` with the step embedding as its
  per-step input ``phi_x(x_t)``.
"""

from __future__ import annotations

import torch
from torch import nn

from fugitive_escape.observation import ObservationLayout
from sb3_pmc.filters.base import BaseFilter, register_filter
from sb3_pmc.filters.mixture import N_GAUSSIANS, Mixture, MixtureDecoder
from sb3_pmc.filters.recurrent import WINDOW, VariationalRecurrentFilter, check_window


class GraphEncoder(nn.Module):
    """Message passing on the complete graph of agents, mean-pooled: ``(..., A, D) -> (..., hidden)``.

    :param node_dim: size of one agent's observation.
    :param hidden: node and embedding size.
    :param rounds: message-passing rounds.
    """

    def __init__(self, node_dim: int, hidden: int = 32, rounds: int = 2) -> None:
        super().__init__()
        self.node_in = nn.Linear(node_dim, hidden)
        self.w_self = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(rounds))
        self.w_msg = nn.ModuleList(nn.Linear(hidden, hidden, bias=False) for _ in range(rounds))

    def forward(self, nodes: torch.Tensor) -> torch.Tensor:
        h = self.node_in(nodes).relu_()
        n_agents = nodes.shape[-2]
        for w_self, w_msg in zip(self.w_self, self.w_msg, strict=True):
            if n_agents == 1:
                h = torch.relu(w_self(h))
                continue
            # W_self h_i + W_msg mean_{j != i} h_j
            #   = (W_self - W_msg / (A-1)) h_i + W_msg (sum_j h_j) / (A-1):
            # one matmul per node and one per step instead of two per node (CPU time)
            k = 1.0 / (n_agents - 1)
            own = nn.functional.linear(h, w_self.weight - k * w_msg.weight, w_self.bias)
            pooled = w_msg(h.sum(dim=-2, keepdim=True)) * k
            h = own.add_(pooled).relu_()  # in place: these are fresh tensors, saves passes
        return h.mean(dim=-2)


@register_filter
class GNNFilter(BaseFilter):
    """Per-step graph embedding, one linear layer over the concatenated window, the decoder.

    :param layout: the env's observation layout.
    :param hidden: node, step-embedding and window-embedding size (published: 32).
    :param n_gaussians: mixture components.
    :param rounds: message-passing rounds per step.
    """

    arch = "gnn"
    input_kind = "sequence"
    window = WINDOW

    def __init__(
        self, layout: ObservationLayout, hidden: int = 32, n_gaussians: int = N_GAUSSIANS, rounds: int = 2
    ) -> None:
        super().__init__(layout, n_gaussians)
        self.hparams.update(hidden=hidden, rounds=rounds)
        self.graph = GraphEncoder(layout.size, hidden, rounds)
        self.over_time = nn.Linear(self.window * hidden, hidden)
        self.decoder = MixtureDecoder(hidden, n_gaussians)

    def forward(self, x: torch.Tensor) -> Mixture:
        check_window(self, x, fixed_length=True)
        steps = self.graph(x)  # (B, W, hidden)
        return self.decoder(torch.relu(self.over_time(steps.flatten(start_dim=1))))


@register_filter
class VRNNGNNFilter(VariationalRecurrentFilter):
    """VRNN whose per-step input is the :class:`GraphEncoder` step embedding.

    :param layout: the env's observation layout.
    :param hidden: graph embedding and recurrent state size (published: 32).
    :param n_gaussians: mixture components.
    :param latent: size of ``z_t`` (published: 8).
    :param kl_weight: weight of the KL term (published: 0.01).
    :param rounds: message-passing rounds per step.
    """

    arch = "vrnn_gnn"

    def __init__(
        self,
        layout: ObservationLayout,
        hidden: int = 32,
        n_gaussians: int = N_GAUSSIANS,
        latent: int = 8,
        kl_weight: float = 0.01,
        rounds: int = 2,
    ) -> None:
        super().__init__(layout, hidden, n_gaussians, latent, kl_weight)
        self.hparams["rounds"] = rounds
        self.graph = GraphEncoder(layout.size, hidden, rounds)
        self.build_vrnn(hidden)

    def step_features(self, x: torch.Tensor) -> torch.Tensor:
        check_window(self, x)
        return self.graph(x)
