"""The mixture decoder (its modes and its one sigma floor), its NLL, and the filter metrics
against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from sb3_pmc.filters.metrics import ade, box_mass, ctp, evaluate_mixture
from sb3_pmc.filters.mixture import (
    SIGMA_MAX,
    SIGMA_MIN,
    SIGMA_MODES,
    Mixture,
    MixtureDecoder,
    log_likelihood,
    mixture_means,
    mixture_nll,
    mixture_sigmas,
)


def make(weights, means, sigmas) -> Mixture:
    w = torch.tensor(weights, dtype=torch.float64)
    return Mixture(
        w.log(), torch.tensor(means, dtype=torch.float64), torch.tensor(sigmas, dtype=torch.float64)
    )


def normal_pdf(y, mu, s):
    return math.exp(-0.5 * ((y - mu) / s) ** 2) / (s * math.sqrt(2 * math.pi))


def test_nll_equals_a_hand_computed_value_on_a_tiny_mixture():
    m = make([[0.3, 0.7]], [[[0.2, 0.4], [0.6, 0.5]]], [[[0.1, 0.2], [0.05, 0.3]]])
    y = torch.tensor([[0.25, 0.45]], dtype=torch.float64)
    p = 0.3 * normal_pdf(0.25, 0.2, 0.1) * normal_pdf(0.45, 0.4, 0.2) + 0.7 * normal_pdf(
        0.25, 0.6, 0.05
    ) * normal_pdf(0.45, 0.5, 0.3)
    torch.testing.assert_close(mixture_nll(m, y), torch.tensor(-math.log(p), dtype=torch.float64))


def test_gradient_is_finite_for_extreme_inputs():
    torch.manual_seed(0)
    dec = MixtureDecoder(4)
    with torch.no_grad():
        dec.sigma.weight.zero_()
        dec.sigma.bias.fill_(-50.0)  # sigma at its floor
        dec.logits.bias[0] = 80.0  # one weight saturated
    emb = torch.randn(16, 4) * 100
    y = torch.full((16, 2), 1.0)
    y[:8] = 0.0  # the truth far from every mean
    m = dec(emb)
    assert torch.allclose(m.sigmas, torch.full_like(m.sigmas, SIGMA_MIN), atol=1e-6)
    loss = mixture_nll(m, y)
    loss.backward()
    assert torch.isfinite(loss)
    for p in dec.parameters():
        assert torch.isfinite(p.grad).all()


def test_decoder_outputs_are_guarded():
    dec = MixtureDecoder(3, n_gaussians=8)
    m = dec(torch.randn(5, 3) * 1000)
    torch.testing.assert_close(m.weights.sum(-1), torch.ones(5))
    assert (m.weights >= 1e-4 * 0.99).all()
    assert ((m.means >= 0) & (m.means <= 1)).all()
    assert ((m.sigmas >= SIGMA_MIN) & (m.sigmas <= 1.0)).all()


def test_one_gaussian_on_the_truth_gives_known_ll_ade_zero_ctp_one():
    s = 0.01
    m = make([[1.0]], [[[0.3, 0.7]]], [[[s, s]]])
    y = torch.tensor([[0.3, 0.7]], dtype=torch.float64)
    expected_ll = -2 * math.log(s) - math.log(2 * math.pi)
    torch.testing.assert_close(log_likelihood(m, y), torch.tensor([expected_ll], dtype=torch.float64))
    assert ade(m, y).item() == 0.0
    assert ctp(m, y).item() == 1.0
    got = evaluate_mixture(m, y)
    assert got["ade"] == 0.0 and got["ctp"] == 1.0
    assert math.isclose(got["ll"], expected_ll)


def test_ade_and_ctp_on_a_two_component_case():
    # component 1 on the truth but broad (mass < 0.5), component 2 tight but 0.1 away
    m = make([[0.6, 0.4]], [[[0.5, 0.5], [0.6, 0.5]]], [[[0.2, 0.2], [0.01, 0.01]]])
    y = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    torch.testing.assert_close(ade(m, y), torch.tensor([0.4 * 0.1], dtype=torch.float64))
    mass = box_mass(m, y)
    expected_first = math.erf(0.05 / 0.2 / math.sqrt(2)) ** 2
    torch.testing.assert_close(mass[0, 0], torch.tensor(expected_first, dtype=torch.float64))
    assert mass[0, 1] < 1e-6
    assert ctp(m, y).item() == 0.0
    # a tight component on the truth counts with its weight
    m2 = make([[0.6, 0.4]], [[[0.5, 0.5], [0.5, 0.5]]], [[[0.2, 0.2], [0.01, 0.01]]])
    assert math.isclose(ctp(m2, y).item(), 0.4)


def test_mean_and_sigma_modes():
    raw = torch.tensor([-2.0, -1e-3, 0.0, 0.3, 1.0, 7.0])
    torch.testing.assert_close(mixture_means(raw, "clip"), raw.clamp(0, 1))
    torch.testing.assert_close(mixture_means(raw, "sigmoid"), torch.sigmoid(raw))
    assert torch.equal(mixture_means(raw, "linear"), raw)
    for mode in SIGMA_MODES:
        s = mixture_sigmas(torch.tensor([-100.0, 0.0, 1e4]), mode)
        assert torch.isfinite(s).all() and s[0] == SIGMA_MIN and s[2] == SIGMA_MAX
    torch.testing.assert_close(
        mixture_sigmas(torch.tensor([-1.0]), "exp"), torch.exp(torch.tensor([-1.0])) + SIGMA_MIN
    )
    with pytest.raises(ValueError, match="means must be one of"):
        MixtureDecoder(4, means="tanh")


def test_exp_sigmas_give_finite_gradients_where_exp_would_overflow():
    dec = MixtureDecoder(2, n_gaussians=2, means="clip", sigmas="exp")
    with torch.no_grad():
        dec.sigma.bias.fill_(200.0)  # exp(200) is inf in float32
    loss = mixture_nll(dec(torch.ones(3, 2)), torch.full((3, 2), 0.5))
    loss.backward()
    assert torch.isfinite(loss) and all(torch.isfinite(p.grad).all() for p in dec.parameters())


def test_one_sigma_floor_for_every_model():
    """Every filter decodes through the shared MixtureDecoder, whose floor (and cap) is the
    same for every mean and sigma mode: the LL of every model has the same upper bound."""
    import fugitive_escape
    from fugitive_escape.observation import ObservationLayout
    from sb3_pmc.filters import FILTERS, make_filter

    layout = ObservationLayout.for_config(fugitive_escape.FugitiveConfig())
    variants = [(arch, {}) for arch in FILTERS] + [("pmc", {"sigma": "softplus"}), ("fc", {"means": "clip"})]
    for arch, hparams in variants:
        decoders = [
            m for m in make_filter(arch, layout, **hparams).modules() if isinstance(m, MixtureDecoder)
        ]
        assert decoders, arch
        for dec in decoders:
            emb = torch.randn(4, dec.sigma.in_features)
            with torch.no_grad():
                dec.sigma.weight.zero_()
                dec.sigma.bias.fill_(-60.0)
            assert (dec(emb).sigmas == SIGMA_MIN).all(), arch
            with torch.no_grad():
                dec.sigma.bias.fill_(60.0)
            assert (dec(emb).sigmas == SIGMA_MAX).all(), arch
    # the bound: one Gaussian at its floor exactly on the truth
    assert math.isclose(-2 * math.log(SIGMA_MIN) - math.log(2 * math.pi), 11.978, abs_tol=1e-3)
