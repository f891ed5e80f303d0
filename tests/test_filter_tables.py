"""The filter tables command end to end on a tiny budget."""

from __future__ import annotations

import json

import pytest

from sb3_pmc import bench


def test_filter_tables_end_to_end(tmp_path, capsys):
    bench.main(
        ["filters", "--data-dir", str(tmp_path / "data"), "--out-dir", str(tmp_path / "results"),
         "--models", "fc", "pmc", "--policies", "heuristic", "--train-episodes", "3",
         "--test-episodes", "1", "--budget", "0.01"]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert "heuristic dataset (test split)" in out and "PMC" in out
    md = (tmp_path / "results" / "table2_filters_heuristic.md").read_text()
    assert "Command: `python" in md and "| PMC |" in md and "| FC |" in md
    assert "paper LL" in md and "The paper's claim on this dataset" in md
    csv = (tmp_path / "results" / "table2_filters_heuristic.csv").read_text().splitlines()
    assert csv[0].startswith("# command:") and csv[3].startswith("model,rt_s,ll,ade,ctp")
    data = json.loads((tmp_path / "results" / "filters_heuristic.json").read_text())
    rows = data["heuristic"]
    assert [r["model"] for r in rows] == ["fc", "pmc"]
    assert all(r["rt_s"] > 0 and r["epochs_run"] >= 1 for r in rows)
    assert (tmp_path / "data" / "filters" / "pmc_heuristic.pt").is_file()
    # a second run reuses the datasets (same seeds) instead of collecting again
    meta = (tmp_path / "data" / "heuristic_train" / "metadata.json").stat().st_mtime
    bench.main(
        ["filters", "--data-dir", str(tmp_path / "data"), "--out-dir", str(tmp_path / "results"),
         "--models", "pmc", "--policies", "heuristic", "--train-episodes", "3",
         "--test-episodes", "1", "--budget", "0.01"]
    )  # fmt: skip
    assert (tmp_path / "data" / "heuristic_train" / "metadata.json").stat().st_mtime == meta


def test_filters_rt_retimes_the_fitted_checkpoints(tmp_path, capsys):
    common = ["--data-dir", str(tmp_path / "data"), "--out-dir", str(tmp_path / "results")]
    bench.main(["filters", *common, "--models", "fc", "pmc", "--policies", "random", "heuristic",
                "--train-episodes", "2", "--test-episodes", "1", "--budget", "0.005"])  # fmt: skip
    from sb3_pmc.filter_tables import time_checkpoints

    rows = time_checkpoints(tmp_path / "data" / "filters", tmp_path / "data", tmp_path / "results",
                            models=("fc", "pmc"), repeats=5)  # fmt: skip
    assert [(r["policy"], r["model"]) for r in rows] == [
        ("random", "fc"), ("random", "pmc"), ("heuristic", "fc"), ("heuristic", "pmc")
    ]  # fmt: skip
    md = (tmp_path / "results" / "filters_rt.md").read_text()
    assert "PMC / FC forward time, same run" in md and "Command:" in md


@pytest.mark.slow
def test_bench_train_reports_throughput(tmp_path, capsys):
    bench.main(["train", "--env-steps", "200", "--threads", "1", "--out", str(tmp_path / "t.json")])
    out = capsys.readouterr().out
    assert "env steps/s" in out and "one gradient update" in out
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["train"]["learn_env_steps_per_s"] > 0 and data["provenance"]["command"]
