"""The long-gap diagnosis (``python -m sb3_pmc.filter_gaps``): its numbers per bin of time
since the last detection, PMC's branch columns, the report and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sb3_pmc import filter_gaps as command
from sb3_pmc.data.dataset import load_dataset, save_dataset
from sb3_pmc.data.rollout import collect_episodes
from sb3_pmc.filters import make_filter
from sb3_pmc.paper.filter_fits import DT_BINS, time_since_detection_steps
from sb3_pmc.paper.filter_gaps import diagnose


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """``heuristic_test``: three 120-step heuristic episodes; and an untrained PMC and FC."""
    root = tmp_path_factory.mktemp("gaps")
    rows = collect_episodes("heuristic", [500, 501, 502], {"max_timesteps": 120})
    save_dataset(root / "heuristic_test", rows, {"max_timesteps": 120}, "heuristic", [500, 501, 502])
    test = load_dataset(root / "heuristic_test")
    torch.manual_seed(0)
    for arch, hparams in (("pmc", {}), ("fc", {}), ("pmc", {"motion_input": "estimate_last"})):
        name = arch + ("_last" if hparams else "")
        make_filter(arch, test.layout, **hparams).save(root / f"{name}.pt")
    return root


def test_each_bin_gets_the_fit_the_means_the_widths_and_for_pmc_its_branches(data):
    test = load_dataset(data / "heuristic_test")
    from sb3_pmc.filters import load_filter

    pmc, fc = (diagnose(load_filter(data / f"{a}.pt"), test) for a in ("pmc", "fc"))
    dt = time_since_detection_steps(test)
    present = [b for b, lo, hi in DT_BINS if ((dt >= lo) & (dt <= (hi if hi is not None else 10**9))).any()]
    assert list(pmc) == list(fc) == present and "0" in present
    assert sum(v["share"] for v in pmc.values()) == pytest.approx(1.0)
    # right after a detection the last detection and the motion estimate are the truth
    assert pmc["0"]["err_last"] == pytest.approx(0.0, abs=1e-6) and pmc["0"]["err_motion"] == pytest.approx(
        0.0, abs=1e-6
    )
    for b in present:
        assert {"prior_ll", "gate_weights", "gate_means", "gate_sigmas"} <= set(pmc[b])
        assert not {"prior_ll", "gate_weights"} & set(fc[b])
        assert 0.0 <= pmc[b]["gate_means"] <= 1.0 and pmc[b]["ll_best_scale"] >= pmc[b]["ll"] - 1e-9
        assert pmc[b]["err_last"] == fc[b]["err_last"]  # the same rows, whatever the filter


def test_the_command_writes_the_report_per_dataset(data, tmp_path, capsys):
    command.main([
        "--filter", f"PMC={data / 'pmc.pt'}", "--filter", f"PMC last@heuristic={data / 'pmc_last.pt'}",
        "--filter", f"FC@random={data / 'fc.pt'}", "--datasets", "heuristic", "--data", str(data),
        "--out", str(tmp_path),
    ])  # fmt: skip
    assert capsys.readouterr().out.splitlines() == [
        f"wrote {tmp_path / 'filter_gaps.md'}",
        f"wrote {tmp_path / 'filter_gaps.json'}",
    ]
    md = (tmp_path / "filter_gaps.md").read_text()
    assert md.startswith("# Filters after long gaps") and "Command: `python" in md
    assert "| PMC last | 0 |" in md and "| FC |" not in md  # FC only on the random dataset
    report = json.loads((tmp_path / "filter_gaps.json").read_text())
    assert (
        list(report["results"]["heuristic"]) == ["PMC", "PMC last"] and report["provenance"]["git_revision"]
    )
    values = [
        report["results"]["heuristic"]["PMC"]["bins"][b]["ll"]
        for b in report["results"]["heuristic"]["PMC"]["bins"]
    ]
    assert np.isfinite(values).all()


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--filter", "nolabel"], "expected LABEL=PATH"), (["--filter", "A=missing.pt"], "missing.pt: no such file"),
     (["--filter", "A={pmc}", "--datasets", "other"], "no dataset")],
)  # fmt: skip
def test_bad_input_is_one_line_naming_it(data, args, message, capsys):
    args = [a.replace("{pmc}", str(data / "pmc.pt")) for a in args]
    with pytest.raises(SystemExit) as exit_info:
        command.main([*args, "--data", str(data)])
    assert exit_info.value.code == 2 and message in capsys.readouterr().err
