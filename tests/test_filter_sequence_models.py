"""The sequence baselines (LSTM, GNN, VRNN, VRNN-GNN): shapes, learning, checkpoints, VRNN loss."""

from __future__ import annotations

import pytest
import torch

import fugitive_escape
import sb3_pmc.filters
from sb3_pmc.filters import (
    FILTERS,
    GNNFilter,
    GraphEncoder,
    LSTMFilter,
    VRNNFilter,
    VRNNGNNFilter,
    load_filter,
)
from sb3_pmc.filters.mixture import mixture_nll

LAYOUT = fugitive_escape.ObservationLayout.for_config(fugitive_escape.FugitiveConfig())
SEQUENCE_MODELS = [LSTMFilter, GNNFilter, VRNNFilter, VRNNGNNFilter]
VARIATIONAL = [VRNNFilter, VRNNGNNFilter]
ids = [cls.arch for cls in SEQUENCE_MODELS]


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models: one intra-op thread is as fast and does not stall when CPUs are shared."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def random_windows(n: int, seed: int = 0) -> torch.Tensor:
    """``(n, 16, A, D)`` observations drawn uniformly within the layout's field bounds."""
    g = torch.Generator().manual_seed(seed)
    low, high = torch.from_numpy(LAYOUT.low), torch.from_numpy(LAYOUT.high)
    return low + (high - low) * torch.rand(n, 16, LAYOUT.n_searchers, LAYOUT.size, generator=g)


def targets(x: torch.Tensor) -> torch.Tensor:
    """A deterministic function of agent 0's own position at the last step, inside [0, 1]."""
    own = x[:, -1, 0, LAYOUT["own_position"]]
    return 0.2 + 0.6 * own.flip(-1)


def make(cls, seed: int = 0):
    torch.manual_seed(seed)
    return cls(LAYOUT)


def test_importing_the_package_registers_all_six_architectures():
    assert set(sb3_pmc.filters.FILTERS) >= {"pmc", "fc", "lstm", "gnn", "vrnn", "vrnn_gnn"}
    for cls in SEQUENCE_MODELS:
        assert FILTERS[cls.arch] is cls
        assert cls.input_kind == "sequence" and cls.window == 16


@pytest.mark.parametrize("cls", SEQUENCE_MODELS, ids=ids)
def test_output_shapes_and_ranges(cls):
    model = make(cls)
    mix = model.predict(random_windows(5))
    assert mix.log_weights.shape == (5, 8)
    assert mix.means.shape == (5, 8, 2) and mix.sigmas.shape == (5, 8, 2)
    torch.testing.assert_close(mix.weights.sum(-1), torch.ones(5))
    assert ((mix.means >= 0) & (mix.means <= 1)).all()
    assert (mix.sigmas > 0).all()


@pytest.mark.parametrize("cls", SEQUENCE_MODELS, ids=ids)
def test_rejects_windows_of_the_wrong_shape(cls):
    model = make(cls)
    with pytest.raises(ValueError, match="expects windows"):
        model(random_windows(2)[:, :, :, :-1])  # observation one value short
    with pytest.raises(ValueError, match="expects windows"):
        model(random_windows(2)[:, -1])  # a single step, not a window


@pytest.mark.parametrize("cls", SEQUENCE_MODELS, ids=ids)
def test_overfits_a_tiny_dataset(cls):
    x = random_windows(64, seed=1)
    y = targets(x)
    model = make(cls, seed=2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    torch.manual_seed(3)  # VRNN samples
    start = float(mixture_nll(model.predict(x), y))
    for _ in range(150):
        opt.zero_grad()
        loss, _ = model.training_loss(x, y)
        loss.backward()
        opt.step()
    final = float(mixture_nll(model.predict(x), y))
    assert final < start - 1.0, (start, final)


@pytest.mark.parametrize("cls", SEQUENCE_MODELS, ids=ids)
def test_gradients_are_finite_and_reach_every_parameter(cls):
    model = make(cls)
    x = random_windows(8)
    loss, _ = model.training_loss(x, targets(x))
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name


@pytest.mark.parametrize("cls", SEQUENCE_MODELS, ids=ids)
def test_checkpoint_round_trip_gives_identical_outputs(cls, tmp_path):
    kwargs = {"hidden": 16, "n_gaussians": 4}  # non-defaults: the hparams must be rebuilt
    if cls in VARIATIONAL:
        kwargs.update(latent=3, kl_weight=0.05)
    torch.manual_seed(0)
    model = cls(LAYOUT, **kwargs)
    model.save(tmp_path / "m.pt")
    loaded = load_filter(tmp_path / "m.pt", expected_layout=LAYOUT)
    assert type(loaded) is cls and loaded.hparams == model.hparams
    x = random_windows(6)
    for a, b in zip(model.predict(x), loaded.predict(x), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("cls", VARIATIONAL, ids=[c.arch for c in VARIATIONAL])
def test_vrnn_loss_adds_a_positive_kl_and_eval_is_deterministic(cls):
    model = make(cls)
    x = random_windows(16)
    y = targets(x)
    model.train()
    loss, nll = model.training_loss(x, y)
    assert loss.item() > nll.item()
    model.eval()  # z = posterior mean: the KL is the same in both calls
    loss, nll = model.training_loss(x, y)
    _, kl = model.mixture_and_kl(x)
    assert kl.shape == (16,) and (kl > 0).all()
    torch.testing.assert_close(loss - nll, model.kl_weight * kl.mean())
    model.train()

    a, b = model.predict(x), model.predict(x)
    for ta, tb in zip(a, b, strict=True):
        torch.testing.assert_close(ta, tb, rtol=0, atol=0)
    assert model.training  # predict restored the mode
    # training mode samples z: two passes differ
    assert not torch.equal(model(x).means, model(x).means)


def test_graph_encoder_matches_explicit_message_passing():
    torch.manual_seed(0)
    enc = GraphEncoder(node_dim=5, hidden=4, rounds=2)
    nodes = torch.randn(3, 2, 4, 5)  # (batch, steps, agents, features)
    h = torch.relu(enc.node_in(nodes))
    for w_self, w_msg in zip(enc.w_self, enc.w_msg, strict=True):
        new = []
        for i in range(4):
            others = [w_msg(h[..., j, :]) for j in range(4) if j != i]
            new.append(torch.relu(w_self(h[..., i, :]) + torch.stack(others).mean(0)))
        h = torch.stack(new, dim=-2)
    torch.testing.assert_close(enc(nodes), h.mean(dim=-2))
