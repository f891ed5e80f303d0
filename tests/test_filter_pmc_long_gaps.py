"""PMC's departures for long gaps since the last detection (``prior_input``,
``motion_input``, ``sigma_growth``): what each branch reads, the widening with dt, and that
the authors' layout is left exactly as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fugitive_escape
from fugitive_escape.observation import ObservationLayout
from sb3_pmc.filters import load_filter, make_filter
from sb3_pmc.filters.mixture import SIGMA_MAX
from sb3_pmc.filters.pmc import HEADS, MOTION_INPUTS, PRIOR_INPUTS, SELECT_INPUT, PMCFilter, grown_sigmas

LAYOUT = ObservationLayout.for_config(fugitive_escape.FugitiveConfig())


def observations(n: int = 64, seed: int = 0) -> torch.Tensor:
    """Observations with a last detection, a previous one and dt from 0 to 200 steps."""
    rng = np.random.default_rng(seed)
    obs = np.zeros((n, LAYOUT.size), dtype=np.float32)
    t_last = rng.uniform(0.0, 0.5, n)
    obs[:, LAYOUT["last_detection"]] = np.column_stack(
        [t_last, rng.uniform(0.1, 0.9, (n, 2)), rng.uniform(-1, 1, (n, 2))]
    )
    obs[:, LAYOUT["previous_detection"]] = np.column_stack(
        [t_last - 0.01, rng.uniform(0.1, 0.9, (n, 2)), rng.uniform(-1, 1, (n, 2))]
    )
    obs[:, LAYOUT["evader_start"]] = rng.uniform(0.0, 1.0, (n, 2))
    obs[:, LAYOUT["time_since_detection"]] = (rng.integers(0, 200, n) / 4320)[:, None]
    return torch.from_numpy(obs)


def test_the_authors_layout_reads_what_it_read_and_records_no_new_hparams():
    model = PMCFilter(LAYOUT)
    assert model.prior_input == PRIOR_INPUTS["start"] and model.motion_input == MOTION_INPUTS["estimate"]
    assert model.select_input == SELECT_INPUT and model.sigma_rate() is None
    assert set(model.hparams) == {"n_gaussians", "hidden", "means", "sigma", "gate", "motion", "prior_nll"}


@pytest.mark.parametrize(
    ("prior_input", "motion_input", "widths"),
    [("start", "estimate", (3, 3, 6)), ("start_dt", "estimate", (4, 3, 6)), ("start_last", "estimate", (6, 3, 8)),
     ("start", "estimate_last", (3, 5, 8)), ("start_last", "estimate_last", (6, 5, 8)),
     ("start_track", "estimate", (8, 3, 10)), ("start_history", "estimate_last", (14, 5, 18))],
)  # fmt: skip
def test_each_input_switch_sets_what_its_branch_and_the_gates_read(prior_input, motion_input, widths):
    model = PMCFilter(LAYOUT, prior_input=prior_input, motion_input=motion_input)
    for h in HEADS:
        assert model.prior.embed[h][0].in_features == widths[0]
        assert model.motion[h].in_features == widths[1]
        assert model.gate[h][0].in_features == widths[2]
    inputs = model.inputs(observations(8))
    assert tuple(inputs[k].shape[-1] for k in ("prior", "motion", "select")) == widths
    # the select columns of each branch hold exactly that branch's inputs
    for branch, names in (("prior", model.prior_input), ("motion", model.motion_input)):
        torch.testing.assert_close(
            inputs["select"][:, model.input_columns(names)], inputs[branch], rtol=0, atol=0
        )


def test_origin_is_the_last_detection_or_the_start_before_any():
    x = observations(4)
    x[2:, LAYOUT["last_detection"]] = torch.tensor([-1.0, 0, 0, 0, 0])
    f = PMCFilter(LAYOUT).fields.decode(x[:, LAYOUT.detection_slice])
    expected = torch.cat([x[:2, LAYOUT["last_detection"]][:, 1:3], x[2:, LAYOUT["evader_start"]]])
    torch.testing.assert_close(f["origin"], expected, rtol=0, atol=0)


def test_sigma_growth_widens_each_gaussian_with_dt_and_leaves_dt_zero_alone():
    torch.manual_seed(0)
    grown, plain = PMCFilter(LAYOUT, sigma_growth=True), PMCFilter(LAYOUT)
    plain.load_state_dict({k: v for k, v in grown.state_dict().items() if k != "sigma_rho"})
    with torch.no_grad():
        grown.sigma_rho.copy_(torch.linspace(-2.0, 1.0, 8))
    x = observations(64)
    dt = x[:, LAYOUT["time_since_detection"]]
    a, b = grown.predict(x), plain.predict(x)
    torch.testing.assert_close(a.means, b.means, rtol=0, atol=0)
    torch.testing.assert_close(a.log_weights, b.log_weights, rtol=0, atol=0)
    rate = grown.sigma_rate().detach()
    expected = torch.sqrt(b.sigmas**2 + (rate[None, :, None] * dt[:, :, None]) ** 2).clamp(max=SIGMA_MAX)
    torch.testing.assert_close(a.sigmas, expected)
    zero = (dt[:, 0] == 0).nonzero()[:, 0]
    assert len(zero) < len(dt)
    torch.testing.assert_close(a.sigmas[zero], b.sigmas[zero])
    assert bool((a.sigmas >= b.sigmas).all())


def test_grown_sigmas_are_capped_at_the_map_and_rates_are_positive():
    sigmas = torch.full((2, 3, 2), 0.5)
    out = grown_sigmas(sigmas, torch.tensor([0.0, 1.0, 100.0]), torch.tensor([[0.0], [1.0]]))
    np.testing.assert_allclose(out[0].numpy(), 0.5)
    np.testing.assert_allclose(
        out[1].numpy(), [[0.5, 0.5], [np.sqrt(1.25).clip(max=1.0)] * 2, [1.0, 1.0]], rtol=1e-6
    )
    model = PMCFilter(LAYOUT, sigma_growth=True)
    with torch.no_grad():
        model.sigma_rho.fill_(-50.0)
    assert bool((model.sigma_rate() >= 0).all())


def test_the_sigma_rate_learns_from_the_nll():
    torch.manual_seed(0)
    model = PMCFilter(LAYOUT, sigma_growth=True)
    x = observations(32)
    loss, _ = model.training_loss(x, torch.rand(32, 2))
    loss.backward()
    assert model.sigma_rho.grad is not None and bool(model.sigma_rho.grad.abs().sum() > 0)


@pytest.mark.parametrize(
    ("prior_nll", "prior_detach", "reaches"), [(True, True, False), (True, False, True), (False, True, True)]
)
def test_the_combined_nll_reaches_the_prior_unless_the_authors_detach_it(prior_nll, prior_detach, reaches):
    torch.manual_seed(0)
    model = PMCFilter(LAYOUT, prior_nll=prior_nll, prior_detach=prior_detach, prior_input="start_last")
    x, y = observations(32), torch.rand(32, 2)
    _, nll = model.training_loss(x, y)  # the combined NLL alone, not the prior's own term
    nll.backward()
    grads = [p.grad for p in model.prior.embed.parameters()]
    assert reaches == any(g is not None and bool(g.abs().sum() > 0) for g in grads)
    assert ("prior_detach" in model.hparams) == (not prior_detach)  # recorded only when on


def test_dt_input_log_feeds_every_branch_log_dt_and_widens_with_dt_itself():
    from sb3_pmc.filters.base import DetectionFields

    x = observations(16)
    f = DetectionFields(LAYOUT).decode(DetectionFields(LAYOUT).of(x))
    steps = LAYOUT.max_timesteps
    want = np.log1p(f["dt"].numpy() * steps) / np.log1p(steps)
    np.testing.assert_allclose(f["dt_log"].numpy(), want, rtol=1e-6)
    assert (
        float(DetectionFields(LAYOUT).decode(torch.zeros(1, DetectionFields(LAYOUT).size))["dt_log"]) == 0.0
    )
    model = PMCFilter(LAYOUT, dt_input="log", prior_input="start_last", sigma_growth=True)
    assert "dt" not in model.prior_input + model.motion_input and "dt_log" in model.prior_input
    inputs = model.inputs(x)
    torch.testing.assert_close(inputs["prior"][:, -1:], f["dt_log"], rtol=0, atol=0)
    torch.testing.assert_close(inputs["motion"][:, -1:], f["dt_log"], rtol=0, atol=0)
    torch.testing.assert_close(inputs["dt"], f["dt"], rtol=0, atol=0)  # what sigma_growth reads
    assert model.hparams["dt_input"] == "log" and "dt_input" not in PMCFilter(LAYOUT).hparams


def test_a_departure_round_trips_through_its_checkpoint_with_its_hparams(tmp_path):
    torch.manual_seed(2)
    model = make_filter(
        "pmc", LAYOUT, prior_input="start_last", motion_input="estimate_last", sigma_growth=True
    )
    model.save(tmp_path / "f.pt")
    loaded = load_filter(tmp_path / "f.pt")
    assert loaded.hparams["prior_input"] == "start_last" and loaded.hparams["sigma_growth"] is True
    x = observations(16)
    for a, b in zip(model.predict(x), loaded.predict(x), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("switch", "value", "message"),
    [("prior_input", "last", "prior_input must be one of"), ("motion_input", "x", "motion_input must be one of"),
     ("sigma_growth", "yes", "sigma_growth must be True or False"),
     ("prior_detach", 0, "prior_detach must be True or False"), ("dt_input", "sqrt", "dt_input must be one of")],
)  # fmt: skip
def test_a_bad_switch_value_is_refused_by_name(switch, value, message):
    with pytest.raises(ValueError, match=message):
        PMCFilter(LAYOUT, **{switch: value})
