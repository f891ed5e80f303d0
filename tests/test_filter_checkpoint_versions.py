"""Filter checkpoint format versions: format 2 is when ``"pmc"`` became the authors' layout.

A format-1 checkpoint, and a filter spec in an SB3 zip that records no format, load as what
they were (``"pmc"`` -> ``"pmc_v1"``, ``"fc"`` with sigmoid means); the shipped MADDPG zips act
exactly as before; a format this version cannot read is refused with the refit command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import fugitive_escape
from fugitive_escape.observation import ObservationLayout
from sb3_pmc.common.extractors import FilterFeaturesExtractor, filter_spec_of
from sb3_pmc.filters import FCFilter, FilterCheckpointError, PMCFilter, PMCv1Filter, load_filter, make_filter
from sb3_pmc.filters.base import CHECKPOINT_FORMAT, REFIT_COMMAND, upgrade_spec

LAYOUT = ObservationLayout.for_config(fugitive_escape.FugitiveConfig())
#: the team shipped before filter format 2 (kept here when pretrained/ moved on): its zip and
#: its agents' format-1 filter must load and act exactly as they did
PRETRAINED = Path(__file__).resolve().parent / "data" / "legacy_pretrained"
_CARD = json.loads((PRETRAINED / "model_card.json").read_text())
#: the filter the shipped agents were trained with (format 1; after a refit it sits beside the new one)
AGENTS_FILTER = PRETRAINED / _CARD.get("agents_filter", _CARD["filter"])
FORMAT_1 = "sb3-pmc-filter-1"


def fixed_observations(layout: ObservationLayout, n: int = 6, seed: int = 0) -> np.ndarray:
    """Observations with random base fields and detections made to extrapolate (dt > 0)."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0, 1, (n, layout.size)).astype(np.float32)
    obs[:, layout["last_detection"]] = np.column_stack(
        [rng.uniform(0, 0.3, n), rng.uniform(0.1, 0.9, (n, 2)), rng.uniform(-1, 1, (n, 2))]
    )
    obs[:, layout["previous_detection"]] = [-1, 0, 0, 0, 0]
    obs[:, layout["time_since_detection"]] = rng.uniform(0, 0.01, (n, 1))
    obs[0, layout["time_since_detection"]] = 0.0  # just detected
    return obs


# What pretrained/FugitiveEscape-v0.zip gave on fixed_observations before format 2 (the code
# of the commit before it): the sums of each row's 40 filter features, and the actions
BEFORE_FEATURE_SUMS = [8.977498, 2.957359, -1.073023, -3.745302, 0.3694827, -4.464297]
BEFORE_ACTIONS = [
    [1.0, 1.0],
    [1.0, -1.0],
    [-1.0, -1.0],
    [-0.9998217, -1.0],
    [0.9927089, -1.0],
    [-0.9999027, -1.0],
]


def as_format_1(model, path: Path, arch: str) -> None:
    """Save ``model`` as a format-1 checkpoint of architecture ``arch`` (as written then)."""
    data = model.checkpoint()
    data["format"], data["arch"] = FORMAT_1, arch
    data["hparams"] = {k: v for k, v in data["hparams"].items() if k in ("n_gaussians", "hidden")}
    torch.save(data, path)


def test_a_format_1_pmc_checkpoint_loads_as_the_first_version_and_resaves_as_format_2(tmp_path):
    torch.manual_seed(0)
    old = PMCv1Filter(LAYOUT, hidden=12)
    as_format_1(old, tmp_path / "old.pt", "pmc")
    loaded = load_filter(tmp_path / "old.pt", expected_layout=LAYOUT)
    assert type(loaded) is PMCv1Filter and loaded.arch == "pmc_v1" and loaded.hparams == old.hparams
    x = torch.from_numpy(fixed_observations(LAYOUT, 16))
    for a, b in zip(old.predict(x), loaded.predict(x), strict=True):
        assert torch.equal(a, b)
    loaded.save(tmp_path / "new.pt")
    raw = torch.load(tmp_path / "new.pt", weights_only=True)
    assert raw["format"] == CHECKPOINT_FORMAT == "sb3-pmc-filter-2" and raw["arch"] == "pmc_v1"
    assert type(load_filter(tmp_path / "new.pt")) is PMCv1Filter


def test_the_shipped_agents_filter_is_format_1_and_loads_as_the_first_version():
    path = AGENTS_FILTER
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == FORMAT_1 and raw["arch"] == "pmc"
    model = load_filter(path)
    assert type(model) is PMCv1Filter and model.hparams == {"n_gaussians": 8, "hidden": 16}


def test_format_1_fc_keeps_sigmoid_means_and_other_architectures_are_unchanged(tmp_path):
    torch.manual_seed(0)
    as_format_1(FCFilter(LAYOUT), tmp_path / "fc.pt", "fc")
    fc = load_filter(tmp_path / "fc.pt")
    assert type(fc) is FCFilter and fc.hparams["means"] == "sigmoid"
    lstm = make_filter("lstm", LAYOUT, hidden=8)
    as_format_1(lstm, tmp_path / "lstm.pt", "lstm")
    assert load_filter(tmp_path / "lstm.pt").arch == "lstm"
    assert upgrade_spec("gnn", {"hidden": 8}, FORMAT_1) == ("gnn", {"hidden": 8})
    assert upgrade_spec("pmc", {"hidden": 8}, CHECKPOINT_FORMAT) == ("pmc", {"hidden": 8})


def test_a_new_pmc_checkpoint_round_trips_with_its_switches(tmp_path):
    torch.manual_seed(0)
    model = PMCFilter(LAYOUT, gate="scalar", prior_nll=False)
    model.save(tmp_path / "pmc.pt")
    raw = torch.load(tmp_path / "pmc.pt", weights_only=True)
    assert raw["format"] == CHECKPOINT_FORMAT and raw["arch"] == "pmc"
    assert raw["hparams"] == {
        "n_gaussians": 8, "hidden": 16, "means": "clip", "sigma": "exp", "gate": "scalar",
        "motion": "linear", "prior_nll": False,
    }  # fmt: skip
    loaded = load_filter(tmp_path / "pmc.pt")
    assert type(loaded) is PMCFilter and loaded.hparams == model.hparams and not loaded.prior_nll
    x = torch.from_numpy(fixed_observations(LAYOUT, 16))
    for a, b in zip(model.predict(x), loaded.predict(x), strict=True):
        assert torch.equal(a, b)


def test_unreadable_formats_are_refused_with_the_version_and_the_refit_command(tmp_path):
    data = PMCFilter(LAYOUT).checkpoint()
    data["format"] = "sb3-pmc-filter-9"
    torch.save(data, tmp_path / "future.pt")
    with pytest.raises(FilterCheckpointError, match="format 'sb3-pmc-filter-9'") as err:
        load_filter(tmp_path / "future.pt")
    assert REFIT_COMMAND in str(err.value) and "--model pmc" in REFIT_COMMAND
    # old weights relabelled as format 2 "pmc": they do not fit the authors' layout
    data = PMCv1Filter(LAYOUT).checkpoint()
    data["arch"] = "pmc"
    torch.save(data, tmp_path / "relabelled.pt")
    with pytest.raises(FilterCheckpointError, match="do not fit a pmc filter") as err:
        load_filter(tmp_path / "relabelled.pt")
    assert CHECKPOINT_FORMAT in str(err.value) and REFIT_COMMAND in str(err.value)


def test_a_truncated_empty_or_foreign_checkpoint_is_one_line_naming_the_file(tmp_path):
    good = tmp_path / "good.pt"
    PMCFilter(LAYOUT).save(good)
    cases = {
        "truncated.pt": good.read_bytes()[: good.stat().st_size // 2],
        "empty.pt": b"",
        "text.pt": b"not a checkpoint at all",
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(FilterCheckpointError) as err:
            load_filter(tmp_path / name)
        message = str(err.value)
        # today: "... is not a readable filter checkpoint: [Errno 22] Invalid argument"
        assert message.startswith(f"{tmp_path / name} is not a filter checkpoint ("), message
        assert "truncated or damaged, or another kind of file" in message and "\n" not in message
        assert REFIT_COMMAND in message
    with pytest.raises(FilterCheckpointError, match=r"\(it is empty\)"):
        load_filter(tmp_path / "empty.pt")
    with pytest.raises(FilterCheckpointError, match="cannot read it as a filter checkpoint"):
        load_filter(tmp_path)  # a folder
    # a torch file holding more than plain values (a pickled module): one line, not torch's page
    torch.save(PMCFilter(LAYOUT), tmp_path / "module.pt")
    with pytest.raises(FilterCheckpointError) as err:
        load_filter(tmp_path / "module.pt")
    assert str(err.value).startswith(f"{tmp_path / 'module.pt'} is not a readable filter checkpoint (")
    assert "\n" not in str(err.value)


def test_a_filter_spec_without_format_is_the_first_version():
    space = __import__("gymnasium").spaces.Box(-np.inf, np.inf, (LAYOUT.size,), np.float32)
    old = PMCv1Filter(LAYOUT)
    spec = filter_spec_of(old, with_weights=True)
    assert spec["format"] == CHECKPOINT_FORMAT and spec["arch"] == "pmc_v1"
    legacy = {**spec, "arch": "pmc"}
    del legacy["format"]  # as the zips saved before format 2 record it
    ext = FilterFeaturesExtractor(space, layout=LAYOUT.to_dict(), filter_spec=legacy)
    assert type(ext.filter) is PMCv1Filter
    new = filter_spec_of(PMCFilter(LAYOUT), with_weights=True)
    assert type(FilterFeaturesExtractor(space, layout=LAYOUT.to_dict(), filter_spec=new).filter) is PMCFilter


@pytest.mark.parametrize("loader", ["safe", "sb3"])
def test_the_shipped_maddpg_zip_acts_exactly_as_before(loader):
    from sb3_pmc import MADDPG
    from sb3_pmc.common.safe_load import load_maddpg

    path = PRETRAINED / "FugitiveEscape-v0.zip"
    model = load_maddpg(path, device="cpu") if loader == "safe" else MADDPG.load(path, device="cpu")
    ext = model.policy.actor.features_extractor
    assert type(ext.filter) is PMCv1Filter
    obs = fixed_observations(ext.layout)
    with torch.no_grad():
        features = ext(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(
        features[:, ext.layout.base_size :].sum(axis=1), BEFORE_FEATURE_SUMS, rtol=1e-5
    )
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], BEFORE_ACTIONS, atol=1e-5)
    # and its filter is the shipped checkpoint's, loaded as the first version
    shipped = load_filter(AGENTS_FILTER)
    for a, b in zip(
        ext.filter.predict(torch.from_numpy(obs)), shipped.predict(torch.from_numpy(obs)), strict=True
    ):
        assert torch.equal(a, b)
