"""Fitting filters: overfitting a tiny dataset, checkpoints, TensorBoard, early stopping,
NaN losses, interrupted fits, seeds, the zoo-style config and the ``fit_filter`` command line."""

from __future__ import annotations

import inspect
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_pmc import fit_filter as fit_cli
from sb3_pmc.common.cli import parse_kwargs
from sb3_pmc.data.dataset import load_dataset, save_dataset
from sb3_pmc.data.rollout import collect_episodes
from sb3_pmc.filters import FILTERS, PMCFilter, load_filter
from sb3_pmc.filters import fit as fit_module
from sb3_pmc.filters.base import BaseFilter, UnfinishedFitError
from sb3_pmc.filters.fit import evaluate_filter, fit_filter, load_filter_config
from sb3_pmc.filters.metrics import evaluate_mixture
from sb3_pmc.filters.mixture import MixtureDecoder
from sb3_pmc.filters.training_data import FilterData

SCALARS = {"train/nll", "train/loss", "val/nll", "val/ade", "val/ll"}
# 3 episodes of 41 steps: one episode (41 rows) validates, 82 rows train in 6 batches
FAST = {
    "batch_size": 16,
    "lr": 1e-2,
    "weight_decay": 0.0,
    "patience": None,
    "val_fraction": 0.34,
    "progress": False,
    "num_threads": 1,
}


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory):
    """A dataset folder of three 40-step heuristic episodes."""
    rows = collect_episodes("heuristic", [1, 2, 3], {"max_timesteps": 40})
    out = tmp_path_factory.mktemp("data") / "tiny"
    save_dataset(out, rows, {"max_timesteps": 40}, "heuristic", [1, 2, 3])
    return out


@pytest.fixture(scope="module")
def tiny(tiny_path):
    return load_dataset(tiny_path)


def fit(arch, tiny, out, **kwargs):
    return fit_filter(arch, tiny, out, kwargs.pop("hparams", {}), **{"epochs": 5, **FAST, **kwargs})


@pytest.mark.parametrize("arch", ["pmc", "fc"])
def test_overfits_the_tiny_dataset_and_the_checkpoint_reloads_identically(arch, tiny, tmp_path):
    out = tmp_path / f"{arch}.pt"
    result = fit(arch, tiny, out, epochs=25)
    nll = [h["train_nll"] for h in result.history]
    assert result.epochs_run == 25 and not result.stopped_early and result.stopped_reason is None
    assert min(nll[-10:]) < nll[0] - 3.0, nll  # nats: far below where it started
    assert result.path == out and out.is_file()
    assert result.best_val_nll == min(h["val_nll"] for h in result.history)
    assert result.history[result.best_epoch - 1]["val_nll"] == result.best_val_nll

    loaded = load_filter(out, expected_layout=tiny.layout)
    x = torch.from_numpy(tiny["detection_fields"])
    for a, b in zip(loaded.predict(x), result.model.predict(x), strict=True):
        assert torch.equal(a, b)
    assert loaded.hparams == result.model.hparams
    meta, training = loaded.dataset_metadata, loaded.training_metadata
    assert meta["data_sha256"] == tiny.metadata["data_sha256"] and meta["policy"] == "heuristic"
    assert meta["seeds"] == [1, 2, 3] and meta["n_rows"] == len(tiny) and meta["layout_version"]
    assert training["best_epoch"] == result.best_epoch
    assert training["best_val_nll"] == result.best_val_nll
    assert training["lr"] == FAST["lr"] and training["batch_size"] == 16
    assert len(training["history"]) == result.best_epoch and "git_revision" in training["provenance"]
    assert training["fit_complete"] is True and training["stop_reason"] == result.stop_reason == "all_epochs"
    assert training["epochs_run"] == 25


def test_tensorboard_runs_are_numbered_and_hold_the_scalars(tiny, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    first = fit("pmc", tiny, tmp_path / "a.pt", epochs=3, tensorboard_log=tmp_path / "tb")
    second = fit("pmc", tiny, tmp_path / "b.pt", epochs=2, tensorboard_log=tmp_path / "tb")
    assert first.tensorboard_dir == tmp_path / "tb" / "pmc_1"
    assert second.tensorboard_dir == tmp_path / "tb" / "pmc_2"
    events = EventAccumulator(str(first.tensorboard_dir))
    events.Reload()
    assert set(events.Tags()["scalars"]) >= SCALARS
    val_nll = events.Scalars("val/nll")
    assert [e.step for e in val_nll] == [1, 2, 3]
    np.testing.assert_allclose([e.value for e in val_nll], [h["val_nll"] for h in first.history], rtol=1e-6)


def test_early_stopping_when_validation_does_not_improve(tiny, tmp_path):
    # lr 0: the weights never move, so the validation NLL never beats epoch 1
    result = fit("fc", tiny, tmp_path / "fc.pt", epochs=10, lr=0.0, patience=1)
    assert result.epochs_run == 2 < 10 and result.stopped_early
    assert result.best_epoch == 1 and "no validation NLL improvement" in result.stopped_reason
    training = load_filter(tmp_path / "fc.pt").training_metadata
    assert training["best_epoch"] == 1 and training["epochs_run"] == 2
    assert training["fit_complete"] is True and training["stop_reason"] == "early_stopped"


def nan_at(monkeypatch, first_nan: int, snapshot_at: int | None = None, snapshots: list | None = None):
    """Make ``PMCFilter.training_loss`` return NaN from its ``first_nan``-th call (0-based)
    on; at call ``snapshot_at``, keep a copy of the weights the model has then."""
    original = PMCFilter.training_loss
    calls = []

    def patched(self, x, y):
        calls.append(1)
        loss, nll = original(self, x, y)
        if len(calls) - 1 == snapshot_at:
            snapshots.append({k: v.clone() for k, v in self.state_dict().items()})
        if len(calls) - 1 >= first_nan:
            return loss * math.nan, nll * math.nan
        return loss, nll

    monkeypatch.setattr(PMCFilter, "training_loss", patched)


def test_a_nan_loss_stops_training_and_keeps_the_last_good_checkpoint(tiny, tmp_path, monkeypatch, caplog):
    n_train = len(FilterData(tiny, "detections").split_by_episode(FAST["val_fraction"], 0)[0])
    per_epoch = math.ceil(n_train / FAST["batch_size"])
    snapshots: list = []
    # NaN from epoch 2 batch 3; the weights at epoch 2 batch 1 are those after epoch 1
    nan_at(monkeypatch, per_epoch + 2, snapshot_at=per_epoch, snapshots=snapshots)
    out = tmp_path / "pmc.pt"
    with caplog.at_level(logging.WARNING):
        result = fit("pmc", tiny, out, epochs=5)
    assert result.stopped_reason == "nan loss at epoch 2 batch 3"
    assert "nan loss at epoch 2 batch 3" in caplog.text
    assert result.epochs_run == 2 and result.stopped_early and len(result.history) == 1
    assert result.best_epoch == 1 and result.path == out

    loaded = load_filter(out)
    epoch1 = snapshots[0]
    for name, value in loaded.state_dict().items():
        assert torch.isfinite(value).all()
        assert torch.equal(value, epoch1[name]), name
        assert torch.equal(result.model.state_dict()[name], epoch1[name])
    assert loaded.training_metadata["best_epoch"] == 1
    assert loaded.training_metadata["fit_complete"] is True
    assert loaded.training_metadata["stop_reason"] == result.stop_reason == "nan_stopped"


class Killed(Exception):
    """Stands for a SIGKILL: the fit stops wherever it is, nothing after runs."""


def test_a_fit_killed_midway_leaves_a_checkpoint_that_load_filter_refuses(tiny, tmp_path, monkeypatch):
    original, calls = fit_module._evaluate_rows, []

    def dies_at_the_third_validation(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise Killed
        return original(*args, **kwargs)

    monkeypatch.setattr(fit_module, "_evaluate_rows", dies_at_the_third_validation)
    out = tmp_path / "pmc.pt"
    with pytest.raises(Killed):
        fit("pmc", tiny, out, epochs=40)
    assert out.is_file()  # the best of epochs 1-2, kept while it ran
    with pytest.raises(UnfinishedFitError, match=r"did not finish .* of 40") as err:
        load_filter(out)
    assert str(out) in str(err.value) and "allow_unfinished=True" in str(err.value)
    with pytest.warns(UserWarning, match="did not finish"):
        loaded = load_filter(out, allow_unfinished=True)
    assert loaded.training_metadata["fit_complete"] is False
    assert loaded.training_metadata["best_epoch"] in (1, 2)


def test_legacy_checkpoints_without_the_marker_still_load(tiny, tmp_path):
    # written before fit_complete existed (its history stops at the best epoch: undecidable)
    torch.manual_seed(0)
    PMCFilter(tiny.layout).save(tmp_path / "old.pt", training={"epochs": 400, "best_epoch": 102})
    assert "fit_complete" not in load_filter(tmp_path / "old.pt").training_metadata
    pretrained = Path(__file__).resolve().parent / "data" / "legacy_pretrained"  # a format-1 filter
    card = json.loads((pretrained / "model_card.json").read_text())
    shipped = load_filter(pretrained / card.get("agents_filter", card["filter"]))  # the agents' one
    # checkpoint format 1: its "pmc" is the first version (tests/test_filter_checkpoint_versions.py)
    assert shipped.arch == "pmc_v1" and "fit_complete" not in shipped.training_metadata


def test_a_nan_loss_in_the_first_epoch_writes_no_checkpoint(tiny, tmp_path, monkeypatch):
    nan_at(monkeypatch, 0)
    result = fit("pmc", tiny, tmp_path / "pmc.pt", epochs=3)
    assert result.stopped_reason == "nan loss at epoch 1 batch 1"
    assert result.path is None and result.model is None and result.best_epoch == 0
    assert not (tmp_path / "pmc.pt").exists()


def test_a_fixed_seed_gives_identical_weights(tiny, tmp_path):
    threads = torch.get_num_threads()
    a = fit("fc", tiny, tmp_path / "a.pt", epochs=3, seed=7).model.state_dict()
    b = fit("fc", tiny, tmp_path / "b.pt", epochs=3, seed=7).model.state_dict()
    c = fit("fc", tiny, tmp_path / "c.pt", epochs=3, seed=8).model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
    assert torch.get_num_threads() == threads  # num_threads=1 applied only while fitting


def test_max_rows_subsamples_the_training_rows(tiny, tmp_path):
    result = fit("pmc", tiny, tmp_path / "pmc.pt", epochs=1, max_rows=20)
    assert result.n_train_rows == 20 and result.n_val_rows == 41


def test_evaluate_filter_in_chunks_equals_one_batch(tiny, tmp_path):
    torch.manual_seed(0)
    model = PMCFilter(tiny.layout)
    chunked = evaluate_filter(model, tiny, batch=7)
    x, y = torch.from_numpy(tiny["detection_fields"]), torch.from_numpy(tiny["evader_position"])
    whole = evaluate_mixture(model.predict(x), y)
    assert chunked["n_rows"] == len(tiny)
    for key in ("ll", "ade", "ctp"):
        assert chunked[key] == pytest.approx(whole[key], rel=1e-5, abs=1e-6)


class ToySequenceFilter(BaseFilter):
    """A stand-in ``"sequence"`` filter: the mean of its window through the shared decoder."""

    arch = "toy_sequence"
    input_kind = "sequence"
    window = 4

    def __init__(self, layout, hidden: int = 8, n_gaussians: int = 8) -> None:
        super().__init__(layout, n_gaussians)
        self.hparams["hidden"] = hidden
        self.encoder = torch.nn.Linear(layout.size, hidden)
        self.decoder = MixtureDecoder(hidden, n_gaussians)

    def forward(self, x):
        return self.decoder(torch.relu(self.encoder(x.mean(dim=(1, 2)))))


def test_sequence_filters_fit_and_evaluate_through_the_same_path(tiny, tmp_path, monkeypatch):
    monkeypatch.setitem(FILTERS, ToySequenceFilter.arch, ToySequenceFilter)
    result = fit("toy_sequence", tiny, tmp_path / "seq.pt", epochs=2, hparams={"hidden": 4}, eval_batch=5)
    assert result.path is not None and result.model.hparams["hidden"] == 4
    metrics = evaluate_filter(load_filter(result.path), tiny, batch=9)
    assert math.isfinite(metrics["ll"]) and metrics["n_rows"] == len(tiny)
    # this seeded 2-epoch fit's numbers, stored (fit seed 0, torch's CPU kernels): the
    # windows stop at each episode's first row, whatever the batch
    assert metrics == pytest.approx({"ll": -0.4234650800140893, "ade": 0.33240040773298685, "ctp": 0.0,
                                     "n_rows": 123}, rel=1e-6, abs=1e-9)  # fmt: skip
    assert evaluate_filter(result.model, tiny, batch=123) == pytest.approx(metrics, rel=1e-6, abs=1e-9)
    last = result.history[-1]
    assert last["epoch"] == 2
    assert (last["train_nll"], last["val_nll"], last["val_ade"]) == pytest.approx(
        (0.878859528681127, 0.46336404652130314, 0.35120711457438586), rel=1e-6
    )


# -- configuration ------------------------------------------------------------------------


def test_the_repository_config_holds_the_published_settings():
    pmc = load_filter_config(fit_cli.DEFAULT_CONF, "pmc")
    authors = {"means": "clip", "sigma": "exp", "gate": "per_head", "motion": "linear", "prior_nll": True}
    assert pmc == {
        "hparams": {"hidden": 16, **authors},
        "epochs": 200,
        "batch_size": 128,
        "lr": 1e-3,
        "weight_decay": 1e-4,
        "patience": 20,
        "val_fraction": 0.1,
    }
    defaults = {
        k: v.default for k, v in inspect.signature(PMCFilter.__init__).parameters.items() if k in authors
    }
    assert defaults == authors  # the config states the class defaults: the authors' layout
    assert load_filter_config(fit_cli.DEFAULT_CONF, "fc")["hparams"] == {"hidden": 32, "means": "sigmoid"}
    assert load_filter_config(fit_cli.DEFAULT_CONF, "pmc_v1")["hparams"] == {"hidden": 16}
    import yaml

    blocks = yaml.safe_load(fit_cli.DEFAULT_CONF.read_text())
    assert {"pmc", "fc", "lstm", "gnn", "vrnn", "vrnn_gnn"} <= set(blocks)
    for model in set(blocks) & set(FILTERS):  # every registered architecture's block is valid
        load_filter_config(fit_cli.DEFAULT_CONF, model)


def test_overrides_from_the_command_line():
    overrides = parse_kwargs(["lr:5e-4", "hparams.hidden:24", "epochs:3"])  # 5e-4 arrives a str
    config = load_filter_config(fit_cli.DEFAULT_CONF, "pmc", overrides)
    assert config["lr"] == 5e-4 and isinstance(config["lr"], float)
    assert config["hparams"]["hidden"] == 24 and config["epochs"] == 3
    merged = load_filter_config(fit_cli.DEFAULT_CONF, "pmc", {"hparams": {"n_gaussians": 4}})
    assert merged["hparams"]["hidden"] == 16 and merged["hparams"]["n_gaussians"] == 4
    # an ablation is one switch on the command line
    ablation = parse_kwargs(["hparams.means:sigmoid", "hparams.prior_nll:false"])
    hparams = load_filter_config(fit_cli.DEFAULT_CONF, "pmc", ablation)["hparams"]
    assert hparams["means"] == "sigmoid" and hparams["prior_nll"] is False and hparams["gate"] == "per_head"


@pytest.mark.parametrize(
    ("block", "overrides", "named"),
    [
        ("pmc: {epochz: 3}", {}, "epochz"),
        ("pmc: {epochs: many}", {}, "epochs"),
        ("pmc: {lr: fast}", {}, "lr"),
        ("pmc: {lr: 1e-3x}", {}, "lr"),
        ("pmc: {lr: .nan}", {}, "lr"),
        ("pmc: {}", {"lr": "nan"}, "lr"),
        ("pmc: {patience: 2.5}", {}, "patience"),
        ("pmc: {hparams: 16}", {}, "hparams"),
        ("pmc: {hparams: {hiden: 16}}", {}, "hparams.hiden"),
        ("pmc: {hparams: {hidden: 1.5}}", {}, "hparams.hidden"),
        ("pmc: {val_fraction: 1.5}", {}, "val_fraction"),
        ("pmc: {}", {"lrr": 1e-3}, "lrr"),
        ("pmc: {}", {"epochs": "x"}, "epochs"),
        ("pmc: {}", {"hparams.hiden": 3}, "hparams.hiden"),
        ("pmc: {}", {"lr.x": 3}, "lr.x"),
        ("pmc: {}", {"batch_size": True}, "batch_size"),
        ("pmc: {hparams: {gate: none}}", {}, "hparams.gate"),
        ("pmc: {}", {"hparams.means": "tanh"}, "hparams.means"),
        ("pmc: {}", {"hparams.prior_nll": "yes"}, "hparams.prior_nll"),
    ],
)
def test_config_errors_name_the_key_and_the_file(tmp_path, block, overrides, named):
    path = tmp_path / "filters.yml"
    path.write_text(block + "\n")
    with pytest.raises(ValueError, match=rf"'{named}'") as err:
        load_filter_config(path, "pmc", overrides)
    assert str(path) in str(err.value)
    if overrides:
        assert "override" in str(err.value)


def test_unknown_models_and_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match="unknown model 'nope'"):
        load_filter_config(fit_cli.DEFAULT_CONF, "nope")
    path = tmp_path / "filters.yml"
    path.write_text("toy: {epochs: 2}\n")
    with pytest.raises(ValueError, match="'toy' is not a registered filter"):
        load_filter_config(path, "toy")
    path.write_text("pmc: [1, 2\n")
    with pytest.raises(ValueError, match="not readable YAML"):
        load_filter_config(path, "pmc")
    # PyYAML reads 1e-3 as a string; it still means 0.001 (sb3_pmc.zoo.schema, as in training)
    path.write_text("pmc: {lr: 1e-3, epochs: 2e2}\n")
    assert load_filter_config(path, "pmc")["lr"] == 1e-3
    assert load_filter_config(path, "pmc")["epochs"] == 200
    with pytest.raises(FileNotFoundError):
        load_filter_config(tmp_path / "missing.yml", "pmc")


# -- command line ---------------------------------------------------------------------------


def test_the_command_line_fits_and_prints_a_summary(tiny_path, tmp_path, capsys):
    out = tmp_path / "pmc.pt"
    argv = ["--model", "pmc", "--data", str(tiny_path), "--out", str(out)]
    result = fit_cli.main([*argv, "--params", "epochs:2", "batch_size:16", "val_fraction:0.34"])  # with bars
    printed = capsys.readouterr().out
    assert out.is_file() and result.epochs_run == 2
    assert f"best epoch {result.best_epoch}" in printed and str(out) in printed and "val NLL" in printed
    assert load_filter(out).training_metadata["epochs"] == 2

    with pytest.raises(SystemExit) as exit_info:
        fit_cli.main([*argv, "--params", "epochz:2"])
    assert exit_info.value.code == 2 and "epochz" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        fit_cli.main([*argv, "--conf", str(tmp_path / "missing.yml")])
    assert "missing.yml not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        fit_cli.main([*argv[:1], "nope", *argv[2:]])


def test_the_command_line_replaces_an_existing_out_only_with_overwrite(tiny_path, tmp_path, capsys):
    out = tmp_path / "pmc.pt"
    out.write_bytes(b"an earlier checkpoint")
    argv = ["--model", "pmc", "--data", str(tiny_path), "--out", str(out), "--no-progress"]
    argv += ["--params", "epochs:1", "batch_size:16", "val_fraction:0.34"]
    with pytest.raises(SystemExit) as exit_info:
        fit_cli.main(argv)
    assert exit_info.value.code == 2
    assert f"--out {out} exists; pass --overwrite to replace it" in capsys.readouterr().err
    assert out.read_bytes() == b"an earlier checkpoint"
    fit_cli.main([*argv, "--overwrite"])
    assert load_filter(out).training_metadata["fit_complete"] is True
    with pytest.raises(SystemExit):
        fit_cli.main([*argv[:5], str(tmp_path), *argv[6:], "--overwrite"])
    assert "is a folder" in capsys.readouterr().err
