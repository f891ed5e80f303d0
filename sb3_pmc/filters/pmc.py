"""PMC, the paper's prior-motion combined filter as the authors' code builds it; its first
version (``pmc_v1``, kept for old checkpoints); and FC, its closest baseline.

**PMC** (``"pmc"``) follows ``SelectiveMixtureDensityMLP`` and ``MixtureDensityMLP`` of the
authors' ``models/decoder.py`` (built by ``models/configure_model.py``: ``sel_mlp`` with
``dynamic_input_dim = 3``, ``sel_input_dim = 6``, hidden 16, 8 Gaussians; trained in
``blue_bc/maddpg_filtering.py``, ``update_filter``). Its six inputs, read by name
(:class:`~sb3_pmc.filters.base.DetectionFields`): ``t, x0, y0`` (the authors'
``prior_input = filtering_input[..., 0:3]``), ``x_hat, y_hat, dt`` (``dynamic_input``) and
all six for the gates (``sel_input``). For each head ``h`` of (weights, means, sigmas):

- prior embedding ``p_h = Linear(3, 16) -> ReLU -> Linear(16, 16)`` on ``(t, x0, y0)``
  (``MixtureDensityMLP.pi_embedding / mu_embedding / sigma_embedding``); the prior is a
  mixture-density net of its own, with heads ``ReLU -> Linear`` (``.pi / .mu / .sigma``)
  that only serve its auxiliary NLL;
- motion embedding ``m_h = Linear(3, 16)`` on ``(x_hat, y_hat, dt)``
  (``pi_info2_embedding`` ...), with ``x_hat = x_last + dt * v_last`` (constant velocity);
- gate ``w_h = softmax(Linear(6, 16) -> ReLU -> Linear(16, 2))`` on the six inputs
  (``pi_attention_weight`` ...);
- ``hidden_h = w_h[0] * p_h + w_h[1] * m_h``, the prior embedding detached
  (``pi_hidden.detach() * pi_weight[:, 0:1] + self.pi_info2_embedding(x_info2) * pi_weight[:, 1:2]``);
- head ``ReLU -> Linear`` (``self.pi / self.mu / self.sigma``); weights softmax + floor,
  means ``clip(linear, 0, 1)``, sigmas ``exp + floor``, capped at 1.

The loss is the combined NLL plus the prior's own NLL from its own heads (the authors call
``prior_network.compute_loss`` and the combined ``compute_loss`` and step one optimiser on
both); the prior is trained only by the latter, since its embedding reaches the combined
model detached.

**Paper vs code.** The paper's text has one scalar confidence ``alpha`` and
``G = alpha p + (1 - alpha) m`` fed to one decoder, trained by the combined NLL alone ("the
entire network including the prior network"); the code has one gate per head and the prior
trained by its own NLL. The defaults here are the code's; each step back is a switch:

- ``means``: ``"clip"`` (authors) or ``"sigmoid"``;
- ``sigma``: ``"exp"`` (authors) or ``"softplus"``;
- ``gate``: ``"per_head"`` (authors) or ``"scalar"`` (one gate MLP, its weights shared by
  the three heads: the paper's alpha);
- ``motion``: ``"linear"`` (authors: one ``Linear(3, 16)`` per head) or ``"mlp"`` (two
  hidden ReLU layers per head, as the paper's "several fully connected layers");
- ``prior_nll``: ``True`` (authors: the auxiliary term, the prior embedding detached) or
  ``False`` (the combined NLL alone, and nothing detached, so the prior is trained through
  it as the paper's text says).

Deviations from the authors' code: the weight floor is renormalised and the sigma floor is
the package's single :data:`~sb3_pmc.filters.mixture.SIGMA_MIN` (1e-3, theirs 1e-4); the
prior's auxiliary sigmas are capped at 1 like the combined ones (theirs are not); the
motion estimate is clipped to the map (:meth:`DetectionFields.decode`).

**Long gaps since the last detection** (departures, each one switch, off by default; the
measurement behind them is ``python -m sb3_pmc.filter_gaps``, docs/design.md): the gates of
the authors' layout ignore the prior, which reads only ``(t, x0, y0)``, and the motion branch
reads only ``x_hat``, which a stale velocity carries past the last detection. So:

- ``motion_input="estimate_last"``: the motion branch also reads the last detection's position;
- ``prior_input``: ``"start_dt"`` (also ``dt``), ``"start_last"`` (also the last detection's
  position and ``dt``), ``"start_track"`` (and its velocity), ``"start_history"`` (FC's
  inputs: the last two detection records and ``dt``);
- ``sigma_growth=True``: each Gaussian widens with ``dt`` at a learned rate;
- ``prior_detach=False``: with the auxiliary NLL, the combined NLL also trains the prior
  (the authors detach it): on some seeds the prior's own mixture collapses to one Gaussian
  at the sigma cap, whose clamp passes no gradient, and a detached embedding then stops
  learning;
- ``dt_input="log"``: the branches and the gates read the time since the last detection on a
  log scale: in episode units 21 steps is 0.005, too small a change for a 16-unit gate to
  switch on.

They are recorded in the checkpoint's hparams only when on.

**PMC v1** (``"pmc_v1"``): this package's first PMC, kept as it was so that checkpoints and
MADDPG zips written before the authors' layout load and act as before (checkpoint format
``sb3-pmc-filter-1`` maps ``"pmc"`` to it, :mod:`sb3_pmc.filters.base`); it is also the
"every change back" reference: a 2-hidden-layer MLP prior on ``(x0, y0, t)`` and motion MLP
on ``(x_hat, y_hat, dt)`` to one shared embedding each, one scalar alpha from an MLP on the
six inputs, the shared sigmoid / softplus decoder on ``G``, the combined NLL only.

**FC** gets the same raw information, ``(t, x0, y0, last two detections (t, x, y, vx, vy),
dt)``, through a plain MLP and the shared decoder, with either mean parametrisation.
"""

from __future__ import annotations

import math
from typing import ClassVar

import torch
from torch import nn

from fugitive_escape.observation import ObservationLayout
from sb3_pmc.filters.base import BaseFilter, mlp, register_filter
from sb3_pmc.filters.mixture import N_GAUSSIANS, SIGMA_MAX, Mixture, MixtureDecoder, check_mode, mixture_nll

#: the mixture's three heads, each with its own prior embedding, motion embedding and gate
HEADS: tuple[str, ...] = ("weights", "means", "sigmas")
#: the gate's key in ``gate`` when one gate serves every head (``gate="scalar"``)
SHARED_GATE = "all"
#: what each branch reads of :meth:`DetectionFields.decode`, in order (the input widths
#: follow): the prior ``(t, x0, y0)`` (the authors' ``prior_input``), the motion branch
#: ``(x_hat, y_hat, dt)`` (``dynamic_input``) and the gates all six (``sel_input``)
PRIOR_INPUT: tuple[str, ...] = ("t", "start")
MOTION_INPUT: tuple[str, ...] = ("motion", "dt")
SELECT_INPUT: tuple[str, ...] = PRIOR_INPUT + MOTION_INPUT
#: what the prior reads, by ``prior_input``: the authors' ``(t, x0, y0)``; with the time since
#: the last detection; with that and the last detection's position (``origin``: the start
#: before any detection), so that after a long gap it can say where the evader went from there;
#: with its velocity too (``start_track``: the heading it was seen on)
PRIOR_INPUTS: dict[str, tuple[str, ...]] = {
    "start": PRIOR_INPUT,
    "start_dt": (*PRIOR_INPUT, "dt"),
    "start_last": (*PRIOR_INPUT, "origin", "dt"),
    "start_track": (*PRIOR_INPUT, "origin", "velocity", "dt"),
    # FC's inputs: the last two records as the observation holds them (time, position,
    # velocity of each), so the prior reads what FC reads
    "start_history": (*PRIOR_INPUT, "last", "previous", "dt"),
}
#: what the motion branch reads, by ``motion_input``: the authors' ``(x_hat, y_hat, dt)``; or
#: the last detection's position too, so that a mean can stay near it when the velocity is stale
MOTION_INPUTS: dict[str, tuple[str, ...]] = {
    "estimate": MOTION_INPUT,
    "estimate_last": ("motion", "origin", "dt"),
}
#: PMC v1's prior reads ``(x0, y0, t)``
V1_PRIOR_INPUT: tuple[str, ...] = ("start", "t")
#: FC reads ``(t, x0, y0, last two records (t, x, y, vx, vy), dt)``
FC_INPUT: tuple[str, ...] = ("t", "start", "last", "previous", "dt")
PMC_CHOICES: dict[str, tuple] = {
    "means": ("clip", "sigmoid"),
    "sigma": ("exp", "softplus"),
    "gate": ("per_head", "scalar"),
    "motion": ("linear", "mlp"),
    "prior_nll": (True, False),
    "prior_input": tuple(PRIOR_INPUTS),
    "motion_input": tuple(MOTION_INPUTS),
    "sigma_growth": (False, True),
    "prior_detach": (True, False),
    "dt_input": ("linear", "log"),
}
#: ``sigma_growth``'s rate at initialisation, as a share of the layout's top speed
SIGMA_RATE_INIT = 0.1


def select_input(prior_input: tuple[str, ...], motion_input: tuple[str, ...]) -> tuple[str, ...]:
    """What the gates read: the prior's inputs, then the motion branch's not already there
    (the authors' ``sel_input``: ``t, x0, y0, x_hat, y_hat, dt``)."""
    return prior_input + tuple(n for n in motion_input if n not in prior_input)


def grown_sigmas(sigmas: torch.Tensor, rate: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
    """``sqrt(sigma^2 + (rate_k * dt)^2)``, capped at :data:`SIGMA_MAX`: each Gaussian widens
    with the time since the last detection at its own rate (``sigma_growth``).

    :param sigmas: ``(B, K, 2)`` the decoder's sigmas.
    :param rate: ``(K,)`` map units per unit of ``dt``, positive.
    :param dt: ``(B, 1)`` time since the last detection (T units).
    """
    spread = (rate[None, :] * dt)[..., None]  # (B, K, 1)
    return torch.sqrt(sigmas * sigmas + spread * spread).clamp(max=SIGMA_MAX)


class PriorNetwork(nn.Module):
    """The authors' ``MixtureDensityMLP`` on ``(t, x0, y0)``: one embedding per head, and
    heads of its own for its auxiliary NLL (unbounded means, as theirs).

    :param in_dim: width of its input (3: ``t, x0, y0``).
    :param hidden: width of the embeddings.
    :param n_gaussians: mixture components.
    """

    def __init__(self, in_dim: int, hidden: int, n_gaussians: int) -> None:
        super().__init__()
        # Linear -> ReLU -> Linear: the embedding ends linear, the head starts with the ReLU
        self.embed = nn.ModuleDict({h: mlp(in_dim, hidden, hidden, layers=1) for h in HEADS})
        self.decoder = MixtureDecoder(hidden, n_gaussians, means="linear", sigmas="exp")

    def embeddings(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{head: (B, hidden)}`` prior embeddings of ``x = (t, x0, y0)``."""
        return {h: self.embed[h](x) for h in HEADS}

    def mixture(self, embeddings: dict[str, torch.Tensor]) -> Mixture:
        """The prior's own mixture (for its auxiliary NLL) from its embeddings."""
        return self.decoder.heads(*(torch.relu(embeddings[h]) for h in HEADS))

    def forward(self, x: torch.Tensor) -> Mixture:
        return self.mixture(self.embeddings(x))


@register_filter
class PMCFilter(BaseFilter):
    """The authors' PMC: prior mixture-density net + linear motion branch + per-head gates.

    :param layout: the env's observation layout.
    :param hidden: width of every embedding and hidden layer (published: 16).
    :param n_gaussians: mixture components (published: 8).
    :param means: ``"clip"`` (authors: ``clip(linear, 0, 1)``) or ``"sigmoid"``.
    :param sigma: ``"exp"`` (authors) or ``"softplus"``, plus the shared floor, capped at 1.
    :param gate: ``"per_head"`` (authors: one gate per head) or ``"scalar"`` (the paper's
        one alpha for all three heads).
    :param motion: ``"linear"`` (authors: one ``Linear(3, hidden)`` per head on
        ``(x_hat, y_hat, dt)``) or ``"mlp"`` (two hidden ReLU layers per head).
    :param prior_nll: add the prior network's own NLL to the loss and detach the prior
        embedding in the combination (authors), or train everything by the combined NLL.
    :param prior_detach: with ``prior_nll``, detach the prior embedding in the combination
        (authors); ``False`` trains the prior by both its own NLL and the combined one (a
        departure: its embedding keeps serving the combined mixture when its own heads
        collapse).
    :param dt_input: ``"linear"`` (authors: ``dt`` in episode units, 0.005 at 21 steps) or
        ``"log"``: the prior, the motion branch and the gates read ``log(1 + dt T) / log(1 + T)``
        instead (a departure; ``sigma_growth`` still widens with ``dt`` itself).
    :param prior_input: what the prior reads (:data:`PRIOR_INPUTS`): ``"start"`` (authors:
        ``t, x0, y0``), ``"start_dt"`` (and the time since the last detection) or
        ``"start_last"`` (and the last detection's position and the time since it) or
        ``"start_track"`` (and that detection's velocity too) or ``"start_history"``
        (FC's inputs: the last two detection records and the time since the last).
    :param motion_input: what the motion branch reads (:data:`MOTION_INPUTS`):
        ``"estimate"`` (authors: ``x_hat, y_hat, dt``) or ``"estimate_last"`` (and the last
        detection's position).
    :param sigma_growth: widen each Gaussian with the time since the last detection,
        ``sqrt(sigma^2 + (r_k dt)^2)`` with a learned rate ``r_k`` per Gaussian (not in the
        authors' code), or not (authors).
    """

    arch = "pmc"
    hparam_choices: ClassVar[dict[str, tuple]] = PMC_CHOICES
    #: the departures' defaults (the authors' layout); recorded in hparams only when changed
    DEFAULTS: ClassVar[dict[str, object]] = {
        "prior_input": "start",
        "motion_input": "estimate",
        "sigma_growth": False,
        "prior_detach": True,
        "dt_input": "linear",
    }

    def __init__(
        self,
        layout: ObservationLayout,
        hidden: int = 16,
        n_gaussians: int = N_GAUSSIANS,
        means: str = "clip",
        sigma: str = "exp",
        gate: str = "per_head",
        motion: str = "linear",
        prior_nll: bool = True,
        prior_input: str = "start",
        motion_input: str = "estimate",
        sigma_growth: bool = False,
        prior_detach: bool = True,
        dt_input: str = "linear",
    ) -> None:
        super().__init__(layout, n_gaussians)
        modes = (("means", means), ("sigma", sigma), ("gate", gate), ("motion", motion),
                 ("prior_input", prior_input), ("motion_input", motion_input), ("dt_input", dt_input))  # fmt: skip
        for name, value in modes:
            check_mode(name, value, PMC_CHOICES[name])
        for name, flag in (
            ("prior_nll", prior_nll),
            ("sigma_growth", sigma_growth),
            ("prior_detach", prior_detach),
        ):
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be True or False; got {flag!r}")
        self.hparams.update(
            hidden=hidden, means=means, sigma=sigma, gate=gate, motion=motion, prior_nll=prior_nll
        )
        # the departures are recorded only when on: a checkpoint of the authors' layout keeps
        # the hparams it always had
        self.hparams.update(
            {k: v for k, v in (("prior_input", prior_input), ("motion_input", motion_input),
                               ("sigma_growth", sigma_growth), ("prior_detach", prior_detach),
                               ("dt_input", dt_input))
             if v != self.DEFAULTS[k]}
        )  # fmt: skip
        self.prior_nll = prior_nll
        # with the auxiliary NLL, the authors' combination sees the prior detached
        self.prior_detach = prior_nll and prior_detach
        # dt_input="log": every branch reads dt on a log scale (the widening keeps dt itself)
        as_read = {"dt": "dt_log"} if dt_input == "log" else {}
        self.prior_input = tuple(as_read.get(n, n) for n in PRIOR_INPUTS[prior_input])
        self.motion_input = tuple(as_read.get(n, n) for n in MOTION_INPUTS[motion_input])
        self.select_input = select_input(self.prior_input, self.motion_input)
        width = self.fields.width
        self.prior = PriorNetwork(width(*self.prior_input), hidden, n_gaussians)
        if motion == "linear":
            self.motion = nn.ModuleDict({h: nn.Linear(width(*self.motion_input), hidden) for h in HEADS})
        else:
            self.motion = nn.ModuleDict({h: mlp(width(*self.motion_input), hidden, hidden) for h in HEADS})
        # Linear(6, hidden) -> ReLU -> Linear(hidden, 2), then a softmax over the two
        gate_keys = HEADS if gate == "per_head" else (SHARED_GATE,)
        self.gate = nn.ModuleDict({g: mlp(width(*self.select_input), hidden, 2, layers=1) for g in gate_keys})
        self.decoder = MixtureDecoder(hidden, n_gaussians, means=means, sigmas=sigma)
        if sigma_growth:
            # rate_k = top speed x softplus(rho_k): the layout's top speed in map units per T
            # (``motion_scale``) keeps rho of order 1, which Adam moves in a few thousand steps
            rho = math.log(math.expm1(SIGMA_RATE_INIT))
            self.sigma_rho = nn.Parameter(torch.full((n_gaussians,), rho))
        else:
            self.sigma_rho = None

    def sigma_rate(self) -> torch.Tensor | None:
        """``(K,)`` each Gaussian's widening rate in map units per T unit of ``dt``
        (``sigma_growth``), or ``None``."""
        if self.sigma_rho is None:
            return None
        return self.fields.motion_scale * nn.functional.softplus(self.sigma_rho)

    def input_columns(self, names: tuple[str, ...]) -> list[int]:
        """The columns of the gates' input (``select``) that hold the entries ``names``."""
        start, where = 0, {}
        for n in self.select_input:
            where[n] = range(start, start + self.fields.widths[n])
            start += self.fields.widths[n]
        return [c for n in names for c in where[n]]

    def widen(self, mixture: Mixture, dt: torch.Tensor) -> Mixture:
        """``mixture`` with its sigmas grown by ``dt`` (``sigma_growth``), else as it is."""
        rate = self.sigma_rate()
        if rate is None:
            return mixture
        return Mixture(mixture.log_weights, mixture.means, grown_sigmas(mixture.sigmas, rate, dt))

    def inputs(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """The authors' three inputs: ``prior (t, x0, y0)``, ``motion (x_hat, y_hat, dt)``
        and ``select`` (all six, for the gates), as ``prior_input`` and ``motion_input`` set
        them; and ``dt`` (for ``sigma_growth``)."""
        f = self.fields.decode(self.fields.of(x))
        prior = torch.cat([f[k] for k in self.prior_input], dim=-1)
        motion = torch.cat([f[k] for k in self.motion_input], dim=-1)
        # the prior's inputs, then the motion branch's not already there
        select = torch.cat([f[k] for k in self.select_input], dim=-1)
        return {"prior": prior, "motion": motion, "select": select, "dt": f["dt"]}

    def gates(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{head: (B, 2)}`` gate weights (prior, motion), each row a softmax summing to 1."""
        return self._gates(self.inputs(x)["select"])

    def _gates(self, select: torch.Tensor) -> dict[str, torch.Tensor]:
        if SHARED_GATE in self.gate:
            shared = torch.softmax(self.gate[SHARED_GATE](select), dim=-1)
            return dict.fromkeys(HEADS, shared)
        return {h: torch.softmax(self.gate[h](select), dim=-1) for h in HEADS}

    def _combined(self, inputs: dict[str, torch.Tensor], prior: dict[str, torch.Tensor]) -> Mixture:
        weights = self._gates(inputs["select"])
        hidden = []
        for h in HEADS:
            # the authors detach the prior here: it learns from its own NLL only
            p = prior[h].detach() if self.prior_detach else prior[h]
            w = weights[h]
            combined = w[:, 0:1] * p + w[:, 1:2] * self.motion[h](inputs["motion"])
            hidden.append(torch.relu(combined))  # the heads are ReLU -> Linear
        return self.widen(self.decoder.heads(*hidden), inputs["dt"])

    def forward(self, x: torch.Tensor) -> Mixture:
        inputs = self.inputs(x)
        return self._combined(inputs, self.prior.embeddings(inputs["prior"]))

    def training_loss(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss, NLL)``: the NLL is the combined model's; with ``prior_nll`` the loss adds
        the prior network's own NLL (one backward pass of the sum, as the authors' two)."""
        inputs = self.inputs(x)
        prior = self.prior.embeddings(inputs["prior"])
        nll = mixture_nll(self._combined(inputs, prior), y)
        if not self.prior_nll:
            return nll, nll
        return nll + mixture_nll(self.prior.mixture(prior), y), nll


@register_filter
class PMCv1Filter(BaseFilter):
    """This package's first PMC (checkpoint format 1's ``"pmc"``), unchanged: MLP prior,
    MLP motion branch, one scalar confidence alpha, the shared sigmoid / softplus decoder.

    :param layout: the env's observation layout.
    :param hidden: width of every hidden layer (published: 16).
    :param n_gaussians: mixture components (published: 8).
    """

    arch = "pmc_v1"

    def __init__(self, layout: ObservationLayout, hidden: int = 16, n_gaussians: int = N_GAUSSIANS) -> None:
        super().__init__(layout, n_gaussians)
        self.hparams["hidden"] = hidden
        width = self.fields.width
        self.prior = mlp(width(*V1_PRIOR_INPUT), hidden, hidden)
        self.motion = mlp(width(*MOTION_INPUT), hidden, hidden)
        self.confidence = mlp(width(*SELECT_INPUT), hidden, 2)
        self.decoder = MixtureDecoder(hidden, n_gaussians)

    def embed(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The fused embedding ``G`` and ``alpha`` (weight of the prior), from observations."""
        f = self.fields.decode(self.fields.of(x))
        prior = self.prior(torch.cat([f[k] for k in V1_PRIOR_INPUT], dim=-1))
        motion = self.motion(torch.cat([f[k] for k in MOTION_INPUT], dim=-1))
        inputs = torch.cat([f[k] for k in SELECT_INPUT], dim=-1)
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
    :param means: ``"sigmoid"`` or ``"clip"`` (``clip(linear, 0, 1)``, PMC's): the baseline
        gets whichever fits better.
    """

    arch = "fc"
    hparam_choices: ClassVar[dict[str, tuple]] = {"means": ("sigmoid", "clip")}

    def __init__(
        self,
        layout: ObservationLayout,
        hidden: int = 32,
        n_gaussians: int = N_GAUSSIANS,
        means: str = "sigmoid",
    ) -> None:
        super().__init__(layout, n_gaussians)
        check_mode("means", means, self.hparam_choices["means"])
        self.hparams.update(hidden=hidden, means=means)
        self.encoder = mlp(self.fields.width(*FC_INPUT), hidden, hidden)
        self.decoder = MixtureDecoder(hidden, n_gaussians, means=means)

    def forward(self, x: torch.Tensor) -> Mixture:
        f = self.fields.decode(self.fields.of(x))
        raw = torch.cat([f[k] for k in FC_INPUT], dim=-1)
        return self.decoder(torch.relu(self.encoder(raw)))
