"""The one-step-ahead filter command on tiny data: datasets, fits through records, table."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from sb3_pmc import filter_ahead as filter_ahead_command
from sb3_pmc.data.dataset import load_dataset, save_dataset
from sb3_pmc.data.rollout import collect_episodes
from sb3_pmc.filters import PMCFilter

SMALL = {"max_timesteps": 25}


def test_filter_ahead_fits_scores_and_reuses_its_records(tmp_path, capsys):
    data = tmp_path / "data"
    save_dataset(
        data / "heuristic_train",
        collect_episodes("heuristic", [0, 1, 2], SMALL),
        SMALL,
        "heuristic",
        [0, 1, 2],
    )
    save_dataset(
        data / "heuristic_test", collect_episodes("heuristic", [500], SMALL), SMALL, "heuristic", [500]
    )
    torch.manual_seed(0)
    reference = tmp_path / "pmc.pt"
    PMCFilter(load_dataset(data / "heuristic_test").layout).save(reference)
    args = ["--data", str(data), "--records", str(tmp_path / "records"), "--checkpoints", str(tmp_path / "ckpt"),
            "--out", str(tmp_path / "out"), "--reference", str(reference), "--seeds", "0", "--jobs", "1",
            "--budget", "0.005"]  # fmt: skip
    filter_ahead_command.main(args)
    ahead = load_dataset(data / "heuristic_ahead1_test")
    assert ahead.metadata["target_steps_ahead"] == 1
    assert len(ahead) == len(load_dataset(data / "heuristic_test")) - 1  # one episode, one row less
    md = (tmp_path / "out" / "filter_ahead1.md").read_text()
    assert "| PMC fitted one step ahead | position 1 step(s) ahead | 1 |" in md
    assert "FC fitted one step ahead (fc_" in md and "| current position | 1 |" in md
    assert (tmp_path / "ckpt" / "pmc_heuristic_ahead1.pt").is_file()
    records = sorted(p.name for p in (tmp_path / "records" / "heuristic_ahead1").glob("*.json"))
    assert records == ["fc_clip_s0.json", "fc_sigmoid_s0.json", "pmc_s0.json"]
    before = {n: (tmp_path / "records" / "heuristic_ahead1" / n).read_text() for n in records}
    filter_ahead_command.main(args)  # everything reused
    after = {n: (tmp_path / "records" / "heuristic_ahead1" / n).read_text() for n in records}
    assert after == before
    rows = json.loads((tmp_path / "out" / "filter_ahead1.json").read_text())["rows"]
    assert [r["seeds"] for r in rows] == [1, 1, 1, 1]


def test_the_default_out_is_not_the_committed_results(tmp_path, monkeypatch):
    """Without --out the tables go to runs/tables (they used to replace results/filter_ahead1.*)."""
    for split in ("train", "test"):  # the command checks the datasets exist before the work
        (tmp_path / "data" / f"heuristic_{split}").mkdir(parents=True)
        (tmp_path / "data" / f"heuristic_{split}" / "metadata.json").write_text("{}")
    monkeypatch.chdir(tmp_path)
    outs = []
    monkeypatch.setattr(filter_ahead_command, "run", lambda *args: outs.append(args[6]) or [])
    filter_ahead_command.main([])
    filter_ahead_command.main(["--out", "results"])
    assert outs == [Path("runs/tables"), Path("results")]
