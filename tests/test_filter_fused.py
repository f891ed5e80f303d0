"""The fused inference form of the authors' PMC computes the module's mixture."""

from __future__ import annotations

import pytest
import torch

import fugitive_escape
from sb3_pmc.filters import make_filter
from sb3_pmc.filters.fused import fuse


@pytest.fixture(scope="module")
def layout():
    return fugitive_escape.parallel_env(max_timesteps=50).layout


@pytest.mark.parametrize(
    "hparams",
    [{}, {"gate": "scalar"}, {"means": "sigmoid", "sigma": "softplus"}, {"prior_nll": False}, {"hidden": 8},
     {"prior_input": "start_dt"}, {"prior_input": "start_last", "gate": "scalar"}, {"motion_input": "estimate_last"},
     {"sigma_growth": True}, {"prior_input": "start_last", "motion_input": "estimate_last", "sigma_growth": True},
     {"prior_input": "start_track"}, {"prior_input": "start_history", "prior_nll": False, "sigma_growth": True},
     {"prior_detach": False, "prior_input": "start_last", "motion_input": "estimate_last"},
     {"dt_input": "log", "prior_input": "start_last", "motion_input": "estimate_last", "sigma_growth": True}],
)  # fmt: skip
def test_fused_pmc_gives_the_modules_mixture(layout, hparams):
    torch.manual_seed(3)
    model = make_filter("pmc", layout, **hparams).eval()
    for p in model.parameters():  # trained-looking weights, not only the initial ones
        p.data.add_(0.3 * torch.randn_like(p))
    x = torch.rand(257, layout.size)  # whole observations
    x[:50, layout["previous_detection"]] = -1.0  # rows without a previous detection
    x[50:90, layout["time_since_detection"]] = 0.0  # dt = 0: the motion estimate is exact
    with torch.no_grad():
        expected, got = model(x), fuse(model)(x)
    for name, a, b in zip(("log_weights", "means", "sigmas"), expected, got, strict=True):
        assert a.shape == b.shape, name
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5, msg=name)


def test_fuse_refuses_what_it_cannot_pack(layout):
    with pytest.raises(ValueError, match="linear motion branch"):
        fuse(make_filter("pmc", layout, motion="mlp"))
    with pytest.raises(ValueError, match="authors' PMC"):
        fuse(make_filter("fc", layout))


def test_fused_weights_are_a_copy(layout):
    model = make_filter("pmc", layout).eval()
    fused = fuse(model)
    x = torch.rand(8, layout.size)
    before = fused(x).means.clone()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    torch.testing.assert_close(fused(x).means, before)
    assert not any(t.requires_grad for t in fused.buffers())
