"""The filter tables command end to end on a tiny budget, its fit records and resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_pmc import bench as bench_command
from sb3_pmc.fit_filter import DEFAULT_CONF
from sb3_pmc.paper import filter_fits
from sb3_pmc.paper.filter_fits import DT_BINS, FitJob, job_key, plan_jobs, split_by_time_since_detection

TINY = ["--train-episodes", "3", "--test-episodes", "1", "--budget", "0.01", "--jobs", "1"]


def _common(tmp_path) -> list[str]:
    return ["--data-dir", str(tmp_path / "data"), "--out-dir", str(tmp_path / "results")]


def test_filter_tables_end_to_end_with_seeds_ablation_and_dt_split(tmp_path, capsys):
    bench_command.main(
        ["filters", *_common(tmp_path), "--models", "fc", "pmc", "--policies", "heuristic",
         "--seeds", "0", "1", *TINY]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert "heuristic dataset (test split" in out and "PMC" in out
    results = tmp_path / "results"
    md = (results / "table2_filters_heuristic.md").read_text()
    assert "Command: `python" in md and "| PMC | 2 |" in md and "| FC (" in md
    assert "paper LL" in md and "The paper's claim on this dataset" in md and "PMC's worst seed" in md
    assert "FC's two mean parametrisations" in md and "fc_clip" in md and "fc_sigmoid" in md
    csv = (results / "table2_filters_heuristic.csv").read_text().splitlines()
    assert csv[0].startswith("# command:") and csv[3].startswith(
        "model,row,n_seeds,rt_s,rt_fused_s,ll,ll_std"
    )
    data = json.loads((results / "filters_heuristic.json").read_text())
    rows = data["heuristic"]
    assert [r["model"] for r in rows] == ["fc", "pmc"] and data["complete"]
    assert all(r["rt_s"] > 0 and r["n_seeds"] == 2 for r in rows)
    assert rows[1]["rt_fused_s"] > 0 and "rt_fused_s" not in rows[0]  # PMC's inference form only
    assert "RT, PMC fused inference form" in md
    # the ablation: the authors' layout and each change back, 2 seeds each
    ablation = data["heuristic_ablation"]
    assert [r["row"] for r in ablation] == list(filter_fits.ABLATIONS)
    assert "| sigmoid means | means=sigmoid | 2 |" in (results / "filter_ablation_heuristic.md").read_text()
    # the dt split: every bin for every row, shares summing to 1, and its figure
    for r in rows:
        assert list(r["by_dt"]) == [b for b, _, _ in DT_BINS]
        assert sum(v["share"] for v in r["by_dt"].values()) == pytest.approx(1.0)
    assert (results / "filter_dt_split.md").is_file() and (
        results / "figures" / "filter_dt_split.png"
    ).is_file()
    # one record per fit, and the first seed's table checkpoints for reproduce
    assert len(list((results / "filter_fits" / "heuristic").glob("*.json"))) == 2 * (2 + 6)
    assert (tmp_path / "data" / "filters" / "pmc_heuristic.pt").is_file()
    assert (tmp_path / "data" / "filters" / "fc_heuristic.pt").is_file()

    # a second run reuses the datasets and every fit from its record
    meta = (tmp_path / "data" / "heuristic_train" / "metadata.json").stat().st_mtime
    before = {p.name: p.read_text() for p in (results / "filter_fits" / "heuristic").glob("*.json")}
    bench_command.main(
        ["filters", *_common(tmp_path), "--models", "fc", "pmc", "--policies", "heuristic",
         "--seeds", "0", "1", *TINY]
    )  # fmt: skip
    assert "0 fitted now, 16 reused" in capsys.readouterr().out
    assert (tmp_path / "data" / "heuristic_train" / "metadata.json").stat().st_mtime == meta
    after = {p.name: p.read_text() for p in (results / "filter_fits" / "heuristic").glob("*.json")}
    assert after == before


def test_a_time_limit_stops_starting_fits_and_the_next_run_goes_on(tmp_path, capsys):
    args = ["filters", *_common(tmp_path), "--models", "pmc", "--policies", "random", "--seeds", "0", "1",
            "--ablation", *TINY]  # fmt: skip
    bench_command.main([*args, "--time-limit", "1e-9"])  # the first fit starts, no other
    out = capsys.readouterr().out
    assert "1 fitted now, 0 reused" in out and "1 left" in out and "run the same command again" in out
    assert not (tmp_path / "results" / "table1_filters_random.md").exists()
    bench_command.main(args)
    assert "1 fitted now, 1 reused" in capsys.readouterr().out
    assert (tmp_path / "results" / "table1_filters_random.md").is_file()


def test_a_record_of_another_config_is_refitted_not_reused(tmp_path, capsys):
    args = ["filters", *_common(tmp_path), "--models", "pmc", "--policies", "random", "--seeds", "0",
            "--ablation", *TINY]  # fmt: skip
    bench_command.main(args)
    capsys.readouterr()
    record = tmp_path / "results" / "filter_fits" / "random" / "pmc_s0.json"
    data = json.loads(record.read_text())
    data["key"] = "0" * 64  # as if fitted with another config, data or code
    record.write_text(json.dumps(data))
    bench_command.main(args)
    assert "1 fitted now, 0 reused" in capsys.readouterr().out
    assert json.loads(record.read_text())["key"] != "0" * 64


def test_filters_rt_retimes_the_table_checkpoints(tmp_path, capsys):
    bench_command.main(["filters", *_common(tmp_path), "--models", "fc", "pmc", "--policies", "random", "heuristic",
                "--seeds", "0", "--ablation", "--train-episodes", "2", "--test-episodes", "1",
                "--budget", "0.005"])  # fmt: skip
    from sb3_pmc.paper.filter_tables import time_checkpoints

    rows = time_checkpoints(tmp_path / "data" / "filters", tmp_path / "data", tmp_path / "results",
                            models=("fc", "pmc"), repeats=5)  # fmt: skip
    assert [(r["policy"], r["model"]) for r in rows] == [
        ("random", "fc"), ("random", "pmc"), ("heuristic", "fc"), ("heuristic", "pmc")
    ]  # fmt: skip
    md = (tmp_path / "results" / "filters_rt.md").read_text()
    assert "PMC / FC forward time, same run" in md and "Command:" in md


def test_the_plan_fits_detection_filters_first_and_each_fit_once():
    jobs = plan_jobs(DEFAULT_CONF, ["random", "heuristic"], [0, 1, 2], 1, ["heuristic"])
    names = [f"{j.dataset}/{j.name}" for j in jobs]
    assert len(names) == len(set(names))
    per_dataset = 3 * 3 + 4  # pmc + two FCs x 3 seeds, 4 sequence models x 1 seed
    assert len(jobs) == 2 * per_dataset + 5 * 3  # + 5 ablation rows (the authors' is pmc) x 3 seeds
    sequence = [i for i, j in enumerate(jobs) if j.arch in filter_fits.SEQUENCE_MODELS]
    assert min(sequence) > max(i for i, j in enumerate(jobs) if j.arch not in filter_fits.SEQUENCE_MODELS)
    by = {(j.dataset, j.row, j.seed): j for j in jobs}
    assert by[("heuristic", "pmc_gate_scalar", 2)].config["hparams"]["gate"] == "scalar"
    assert by[("random", "fc_clip", 0)].config["hparams"]["means"] == "clip"
    assert by[("random", "lstm", 0)].config["epochs"] == 200
    with pytest.raises(ValueError, match="seq_seeds"):
        plan_jobs(DEFAULT_CONF, ["random"], [0], 2, [])


def test_job_key_changes_with_what_the_result_depends_on():
    cfg = {"hparams": {"hidden": 16}, "epochs": 200}
    job = FitJob("random", "pmc", "pmc", 0, cfg)
    base = job_key(job, "a", "b", "c")
    assert base == job_key(FitJob("random", "pmc", "pmc", 0, dict(cfg)), "a", "b", "c")
    assert base != job_key(FitJob("random", "pmc", "pmc", 1, cfg), "a", "b", "c")
    assert base != job_key(FitJob("random", "pmc", "pmc", 0, {**cfg, "epochs": 10}), "a", "b", "c")
    assert base != job_key(job, "x", "b", "c") != job_key(job, "a", "x", "c") != job_key(job, "a", "b", "x")


def test_code_fingerprint_ignores_docstrings_but_not_code():
    import ast

    src = 'def f(x):\n    """Doc."""\n    return x + 1\n'
    tree = filter_fits._strip_docstrings(ast.parse(src))
    assert ast.dump(tree) == ast.dump(filter_fits._strip_docstrings(ast.parse(src.replace("Doc.", "Other."))))
    assert ast.dump(tree) != ast.dump(filter_fits._strip_docstrings(ast.parse(src.replace("+ 1", "+ 2"))))
    assert len(filter_fits.code_fingerprint()) == 64


def test_split_by_time_since_detection_bins_every_row_once():
    dt = np.array([0, 0, 1, 5, 6, 20, 21, 400])
    scores = {"ll": np.arange(8, dtype=float), "ade": np.ones(8)}
    split = split_by_time_since_detection(scores, dt)
    assert {b: v["n_rows"] for b, v in split.items()} == {"0": 2, "1-5": 2, "6-20": 2, "21+": 2}
    np.testing.assert_allclose([split[b]["ll"] for b in split], [0.5, 2.5, 4.5, 6.5])
    assert sum(v["share"] for v in split.values()) == pytest.approx(1.0)


@pytest.mark.slow
def test_bench_train_reports_throughput(tmp_path, capsys):
    bench_command.main(["train", "--env-steps", "200", "--threads", "1", "--out", str(tmp_path / "t.json")])
    out = capsys.readouterr().out
    assert "env steps/s" in out and "one gradient update" in out
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["train"]["learn_env_steps_per_s"] > 0 and data["provenance"]["command"]
    assert data["train"]["compact_critic_update_ms"] > 0 and "compact critic" in out
    assert data["train"]["shared_trunk_update_ms"] > 0 and "shared critic trunk" in out


def test_bench_train_times_a_block_without_a_filter(tmp_path, capsys):
    from sb3_pmc.paper.train_bench import bench_train, print_train

    result = bench_train(env_steps=64, threads=1, block="FugitiveEscape-v0-BaseObs", update_repeats=1)
    # one rollout of 64 env steps (8 copies x 8 VecEnv steps), 2 gradient steps after it
    assert (result["block"], result["variant"], result["updates_during_learn"]) == (
        "FugitiveEscape-v0-BaseObs",
        "base",
        2,
    )
    print_train(result)
    assert capsys.readouterr().out.startswith(
        "MADDPG, base observations (FugitiveEscape-v0-BaseObs), 8 env copies"
    )
    with pytest.raises(SystemExit) as exit_info:
        bench_command.main(
            ["train", "--block", "FugitiveEscape-v0-BaseObs", "--filter", str(tmp_path / "p.pt")]
        )
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"python -m sb3_pmc.bench: error: --filter {tmp_path / 'p.pt'}: block FugitiveEscape-v0-BaseObs "
        "has no filter (its variant is not filter)"
    )
