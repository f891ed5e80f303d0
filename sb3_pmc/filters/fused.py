"""The authors' PMC as three matrix products, for inference (RT and running inside RL).

:class:`~sb3_pmc.filters.pmc.PMCFilter` is written as the authors wrote it: per head
(weights, means, sigmas) a prior embedding, a motion embedding and a gate, i.e. fifteen
small ``Linear`` layers. On a batch of 128 each costs more in call overhead than in
arithmetic. :func:`fuse` packs the same weights into three products:

1. ``select (B, 6) -> [prior layer 1 | gate layer 1 | motion embedding]`` for every head,
   one matrix with zeros where a branch does not read an input (the prior reads
   ``t, x0, y0``, the motion branch ``x_hat, y_hat, dt``, the gates all six; or what
   ``prior_input`` and ``motion_input`` make them read);
2. ``ReLU(prior | gate) -> [prior layer 2 | gate logit differences]``, block-diagonal (a
   softmax over the two gate logits is the sigmoid of their difference);
3. after the gated combination and ReLU, ``hidden (B, 3 * hidden) -> [logits | means |
   sigmas]``, block-diagonal,

then the decoder's own activations (and ``sigma_growth``'s widening). The function is the same as the module's (tested to
1e-6); the weights are copied, so refit or reload means fuse again. Only the authors'
linear motion branch is fused (``motion="mlp"`` is refused); both gate modes are.
"""

from __future__ import annotations

import torch
from torch import nn

from sb3_pmc.filters.mixture import Mixture, mixture_means, mixture_sigmas, mixture_weights
from sb3_pmc.filters.pmc import HEADS, SHARED_GATE, PMCFilter, grown_sigmas


class FusedPMC(nn.Module):
    """A fitted :class:`PMCFilter` as three matrix products (inference only, no gradients).

    :param model: the fitted filter (``motion="linear"``).
    :raises ValueError: another architecture or the MLP motion branch.
    """

    def __init__(self, model: PMCFilter) -> None:
        super().__init__()
        if not isinstance(model, PMCFilter):
            raise ValueError(f"fuse() takes the authors' PMC (arch 'pmc'), got {type(model).__name__}")
        if model.hparams.get("motion") != "linear":
            raise ValueError("fuse() needs the linear motion branch (motion='linear')")
        self.fields = model.fields
        self.decode_inputs = model.inputs
        self.means_mode, self.sigmas_mode = model.decoder.means_mode, model.decoder.sigmas_mode
        self.k = model.decoder.n_gaussians
        gates = list(model.gate)  # HEADS, or the one shared gate
        self.n_gates = len(gates)
        h = model.hparams["hidden"]
        self.hidden = h
        with torch.no_grad():
            prior1 = [model.prior.embed[x][0] for x in HEADS]
            prior2 = [model.prior.embed[x][2] for x in HEADS]
            gate1 = [model.gate[g][0] for g in gates]
            gate2 = [model.gate[g][2] for g in gates]
            motion = [model.motion[x] for x in HEADS]
            n1 = 3 * h + self.n_gates * h + 3 * h
            # select is the prior's inputs (t, x0, y0), then the motion branch's
            w1 = torch.zeros(model.fields.width(*model.select_input), n1)
            prior_rows = model.input_columns(model.prior_input)
            motion_rows = model.input_columns(model.motion_input)
            w1[prior_rows, : 3 * h] = torch.cat([lin.weight.T for lin in prior1], dim=1)
            w1[:, 3 * h : 3 * h + self.n_gates * h] = torch.cat([lin.weight.T for lin in gate1], dim=1)
            w1[motion_rows, 3 * h + self.n_gates * h :] = torch.cat([lin.weight.T for lin in motion], dim=1)
            b1 = torch.cat([lin.bias for lin in (*prior1, *gate1, *motion)])
            # a softmax over two logits is a sigmoid of their difference: one column per gate
            gate_diff = [(lin.weight[0] - lin.weight[1])[:, None] for lin in gate2]
            w2 = torch.block_diag(*(lin.weight.T for lin in prior2), *gate_diff)
            b2 = torch.cat([*(lin.bias for lin in prior2), *((lin.bias[:1] - lin.bias[1:]) for lin in gate2)])
            dec = model.decoder
            w3 = torch.block_diag(dec.logits.weight.T, dec.mean.weight.T, dec.sigma.weight.T)
            b3 = torch.cat([dec.logits.bias, dec.mean.bias, dec.sigma.bias])
        for name, value in (("w1", w1), ("b1", b1), ("w2", w2), ("b2", b2), ("w3", w3), ("b3", b3)):
            self.register_buffer(name, value.detach().clone().contiguous())
        rate = model.sigma_rate()
        self.register_buffer("sigma_rate", None if rate is None else rate.detach().clone())
        self._shared = SHARED_GATE in model.gate

    @torch.no_grad()
    def forward(self, x: torch.Tensor) -> Mixture:
        """The mixture of observations or detection fields ``x`` (as the module's)."""
        h, g, k = self.hidden, self.n_gates, self.k
        inputs = self.decode_inputs(x)
        select = inputs["select"]
        a = torch.addmm(self.b1, select, self.w1)
        b = torch.addmm(self.b2, torch.relu(a[:, : (3 + g) * h]), self.w2)
        prior = b[:, : 3 * h].view(-1, 3, h)
        diff = b[:, 3 * h :, None]  # (B, gates, 1): prior logit minus motion logit
        motion = a[:, (3 + g) * h :].view(-1, 3, h)
        hidden = torch.relu(torch.sigmoid(diff) * prior + torch.sigmoid(-diff) * motion)
        out = torch.addmm(self.b3, hidden.reshape(-1, 3 * h), self.w3)
        # a contiguous copy first: softmax on a strided slice takes a slow path
        logits, means, sigmas = out[:, :k].contiguous(), out[:, k : 3 * k], out[:, 3 * k :]
        sigmas = mixture_sigmas(sigmas, self.sigmas_mode).view(-1, k, 2)
        if self.sigma_rate is not None:
            sigmas = grown_sigmas(sigmas, self.sigma_rate, inputs["dt"])
        return Mixture(
            mixture_weights(logits).log(),
            mixture_means(means, self.means_mode).view(-1, k, 2),
            sigmas,
        )


def fuse(model: PMCFilter) -> FusedPMC:
    """The inference form of a fitted PMC (see the module docstring), in eval mode."""
    return FusedPMC(model).eval()
