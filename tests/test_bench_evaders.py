"""``python -m sb3_pmc.bench env --evaders 1 2``: the env's speed with several evaders, in
paired rounds (issue 27's speed target is measured with it)."""

from __future__ import annotations

import json

import pytest

from sb3_pmc import bench as bench_command
from sb3_pmc.paper.bench_env import bench_evaders


def test_paired_rounds_time_every_count_and_the_first_is_the_reference():
    r = bench_evaders([1, 2], steps=40, rounds=3, seed=0)
    assert (r["counts"], r["steps_per_round"], r["rounds"]) == ([1, 2], 40, 3)
    assert set(r["steps_per_s"]) == {1, 2} and all(v > 0 for v in r["steps_per_s"].values())
    assert r["ratio_to_first"][1] == 1.0 and r["ratio_to_first"][2] > 0


def test_the_command_prints_and_writes_the_evader_counts(tmp_path, capsys):
    out = tmp_path / "env.json"
    bench_command.main(["env", "--steps", "80", "--copies", "2", "--repeats", "1", "--evaders", "1", "2",
                        "--rounds", "2", "--out", str(out)])  # fmt: skip
    printed = capsys.readouterr().out
    assert (
        "raw ParallelEnv, 2 evader(s)" in printed
        and "x 1 evader(s) (median paired ratio, 2 rounds)" in printed
    )
    data = json.loads(out.read_text())
    assert data["env"]["evaders"]["counts"] == [1, 2] and data["env"]["evaders"]["steps_per_round"] == 8


def test_a_bad_evader_count_is_one_line(capsys):
    with pytest.raises(SystemExit) as stop:
        bench_command.main(["env", "--evaders", "0"])
    assert stop.value.code == 2
    assert "--evaders must be evader counts >= 1" in capsys.readouterr().err.strip().splitlines()[-1]
