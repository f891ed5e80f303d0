"""The learning ablation's plan, run keys, records and tables (no training here: the runs
are ``python -m sb3_pmc.train`` subprocesses, tested in test_zoo)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sb3_pmc import learning_ablation as learning_ablation_command
from sb3_pmc.paper import learning_ablation as la
from sb3_pmc.zoo.experiment import DEFAULT_CONF

CONF = Path(DEFAULT_CONF)


def test_the_plan_is_seed_major_and_refuses_unknown_configs():
    runs = la.plan(["default", "lead"], [1, 2], 1000, 4, 5)
    assert [r.name for r in runs] == ["default_s1", "lead_s1", "default_s2", "lead_s2"]
    with pytest.raises(ValueError, match=r"unknown config.*leed.*configs: default"):
        la.plan(["leed"], [1], 1000, 4, 5)


def test_every_config_is_a_valid_block_with_the_refit_filter():
    for name in la.CONFIGS:
        block = la.run_block(la.Run(name, 1, 1000, 4, 5), CONF)
        fe = block["policy_kwargs"]["features_extractor"]
        if name == "baseobs":  # the paper's BaseObs: no filter named, nothing else changed
            assert fe == {"variant": "base"} and la.Run(name, 1, 1000, 4, 5).params == list(la.BASE_OBS)
            continue
        want = "data/filters/pmc_heuristic_ahead1.pt" if name.endswith("_ahead") else la.FILTER
        assert fe["filter_checkpoint"] == want and block["n_timesteps"] == 1000
    lead = la.run_block(la.Run("all", 1, 1000, 4, 5), CONF)
    assert lead["policy_kwargs"]["features_extractor"]["append_last_detection"] is True
    assert lead["normalize_rewards"] is True and lead["noise_type"] == "ou-discrete"


def test_the_learning_issues_configs_change_one_thing_each():
    """``lead_reward_norm_executed`` is ``lead_reward_norm`` with the executed actions stored,
    ``lead_residual_warmup`` is ``lead_residual`` with the policy's warm-up: nothing else."""
    for config, base, change in (
        ("lead_reward_norm_executed", "lead_reward_norm", {"action_rule": "unit_disc"}),
        ("lead_residual_warmup", "lead_residual", {"warmup": "policy"}),
    ):
        block = la.run_block(la.Run(config, 1, 1000, 4, 5), CONF)
        assert block == {**la.run_block(la.Run(base, 1, 1000, 4, 5), CONF), **change}


def test_run_keys_change_with_what_defines_a_run_and_only_with_it():
    base = la.Run("default", 1, 1000, 4, 5)
    key = la.run_key(base, CONF)
    assert key == la.run_key(la.Run("default", 1, 1000, 4, 5), CONF)
    others = [
        la.Run("lead", 1, 1000, 4, 5),
        la.Run("default", 2, 1000, 4, 5),
        la.Run("default", 1, 2000, 4, 5),
        la.Run("default", 1, 1000, 5, 5),
        la.Run("default", 1, 1000, 4, 6),
    ]
    assert len({key, *(la.run_key(r, CONF) for r in others)}) == 1 + len(others)


def _record(run: la.Run, rates: list[float]) -> dict:
    steps = [run.steps // len(rates) * (i + 1) for i in range(len(rates))]
    return {
        "key": la.run_key(run, CONF),
        "config": run.config,
        "seed": run.seed,
        "wall_s_this_session": 60.0,
        "curve": {
            "env_steps": steps,
            "detection_rate": rates,
            "team_reward": rates,
            "closest_distance": rates,
        },
        "final_detection_rate": rates[-1],
        "best_detection_rate": max(rates),
        "final_team_reward": rates[-1],
    }


def test_records_are_reused_only_when_their_key_matches(tmp_path):
    run = la.Run("default", 1, 1000, 2, 5)
    path = tmp_path / f"{run.name}.json"
    path.write_text(json.dumps(_record(run, [0.1, 0.2])))
    assert la.read_record(path, la.run_key(run, CONF))["final_detection_rate"] == 0.2
    assert la.read_record(path, la.run_key(la.Run("default", 1, 2000, 2, 5), CONF)) is None
    path.write_text("{not json")
    assert la.read_record(path, la.run_key(run, CONF)) is None


def test_tables_and_figure_from_records_say_how_many_seeds_finished(tmp_path):
    runs = la.plan(["default", "lead"], [1, 2], 1000, 2, 5)
    records = tmp_path / "records"
    records.mkdir()
    for run, rates in zip(runs[:3], ([0.1, 0.3], [0.2, 0.5], [0.1, 0.2]), strict=True):
        (records / f"{run.name}.json").write_text(json.dumps(_record(run, rates)))
    by_config = la.load_records(records, runs, CONF)
    assert {c: [r["seed"] for r in v] for c, v in by_config.items()} == {"default": [1, 2], "lead": [1]}
    rows = la.summarise(by_config, 2)
    assert [(r["config"], r["seeds"]) for r in rows] == [("default", 2), ("lead", 1)]
    assert rows[0]["final_detection_rate_mean"] == pytest.approx(0.25)
    assert rows[0]["best_detection_rate_std"] == pytest.approx(0.05)
    heuristic = {"detection_rate": 0.6, "episodes": 5}
    paths = la.write_outputs(by_config, runs, tmp_path / "out", heuristic)
    md = (tmp_path / "out" / "learning_ablation.md").read_text()
    assert "| default | 2 of 2 | 0.250 +- 0.050 |" in md
    assert "| lead | 1 of 2 | 0.500 +- 0.000 |" in md and "unfinished" in md
    assert "0.600 of the time" in md
    csv_lines = (tmp_path / "out" / "learning_ablation.csv").read_text().splitlines()
    assert csv_lines[0].startswith("# command: ") and csv_lines[1].startswith("# git: ")
    assert csv_lines[3].startswith("config,seeds,of_seeds,") and csv_lines[4].startswith("default,2,2,")
    png = tmp_path / "out" / "figures" / "learning_ablation.png"
    assert png in paths and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "out" / "figures" / "learning_ablation_residual.png").exists()


def test_the_residual_configs_get_a_figure_of_their_own(tmp_path):
    runs = la.plan(["lead", "lead_residual_anchor"], [1], 1000, 2, 5)
    by_config = {r.config: [_record(r, [0.4, 0.5])] for r in runs}
    paths = la.write_outputs(by_config, runs, tmp_path, {"detection_rate": 0.6, "episodes": 5})
    figures = tmp_path / "figures"
    assert figures / "learning_ablation.png" in paths and figures / "learning_ablation_residual.png" in paths
    assert figures / "learning_ablation_beyond.png" not in paths


def test_the_configs_beyond_the_paper_get_a_figure_with_their_baselines(tmp_path, monkeypatch):
    drawn = {}

    def fake_figure(curves, path, **kwargs):
        drawn[Path(path).name] = list(curves)
        return Path(path)

    monkeypatch.setattr("sb3_pmc.paper.figures.learning_curves_figure", fake_figure)
    runs = la.plan(["default", "lead", "online_refine", "baseobs"], [1], 1000, 2, 5)
    by_config = {r.config: [_record(r, [0.4, 0.5])] for r in runs}
    la.write_outputs(by_config, runs, tmp_path, {"detection_rate": 0.6, "episodes": 5})
    assert drawn == {
        "learning_ablation.png": ["default", "lead"],
        "learning_ablation_beyond.png": ["default", "online_refine", "baseobs"],
    }


def test_the_cloned_configs_get_a_figure_with_the_rule_as_a_second_reference(tmp_path, monkeypatch):
    drawn = {}

    def fake_figure(curves, path, reference=None, **kwargs):
        drawn[Path(path).name] = (list(curves), dict(reference))
        return Path(path)

    monkeypatch.setattr("sb3_pmc.paper.figures.learning_curves_figure", fake_figure)
    runs = la.plan(["lead_reward_norm", "lead_bc_anchor", "lead_bc_anchor_long"], [1], 1000, 2, 5)
    by_config = {r.config: [_record(r, [0.4, 0.5])] for r in runs}
    rule = {"team": "PMC(Heu)+Highest-Prob", "detection_rate": 0.85, "episodes": 5}
    la.write_outputs(by_config, runs, tmp_path, {"detection_rate": 0.6, "episodes": 5}, rule=rule)
    both = {"Heuristic (5 validation episodes)": 0.6, "PMC(Heu)+Highest-Prob (5 validation episodes)": 0.85}
    assert drawn == {
        "learning_ablation.png": (["lead_reward_norm"], both),
        "learning_ablation_cloned.png": (["lead_reward_norm", "lead_bc_anchor", "lead_bc_anchor_long"], both),
    }
    text = (tmp_path / "learning_ablation.md").read_text()
    assert (
        "The heuristic team detects 0.600 of the time on the same validation episodes, the scripted "
        "PMC(Heu)+Highest-Prob rule (what the cloned and residual actors start from) 0.850." in text
    )


def test_the_rule_reference_is_evaluated_once_and_reused(tmp_path, monkeypatch):
    calls = []

    def fake_teams(specs, n, seed, progress):
        calls.append((specs, n, seed))
        return [
            {"team": "PMC(Heu)+Highest-Prob", "summary": {"detection_rate_mean": 0.8, "reward_mean": 9.0}}
        ]

    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # the ablation's filter path is relative
    monkeypatch.setattr("sb3_pmc.evaluation.evaluation.evaluate_teams", fake_teams)
    first = la.rule_reference(tmp_path, 7)
    assert la.rule_reference(tmp_path, 7) == first and len(calls) == 1
    assert calls[0][:2] == ([f"highest-prob:{la.FILTER}"], 7)
    assert (first["team"], first["detection_rate"], first["episodes"]) == ("PMC(Heu)+Highest-Prob", 0.8, 7)
    la.rule_reference(tmp_path, 8)  # other episodes: another key, evaluated again
    assert len(calls) == 2


def test_the_cli_refuses_bad_flags_before_training(capsys, monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    for argv, message in (
        (["--steps", "0"], "--steps must be >= 1"),
        (["--configs", "nope"], "unknown config"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            learning_ablation_command.main([*argv, "--tables-only"])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_tables_only_without_a_matching_record_fails_naming_the_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    records = tmp_path / "records"
    records.mkdir()
    with pytest.raises(SystemExit) as exit_info:
        learning_ablation_command.main(
            ["--tables-only", "--records", str(records), "--out", str(tmp_path / "out")]
        )
    assert exit_info.value.code == 2
    n_runs = len(la.plan(list(la.CONFIGS), list(la.DEFAULT_SEEDS), 300_000, 6, 20))
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"python -m sb3_pmc.learning_ablation: error: --tables-only: no record in {records} matches these runs "
        f"({n_runs} planned); train them without --tables-only (or name the folder with --records)"
    )
    assert not (tmp_path / "out").exists()


def test_the_default_out_is_not_the_committed_results(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    written = []
    monkeypatch.setattr(learning_ablation_command, "load_records", lambda *a: {"default": [{}]})
    monkeypatch.setattr(learning_ablation_command, "heuristic_reference", lambda *a: {})
    monkeypatch.setattr(learning_ablation_command, "rule_reference", lambda *a: {})
    monkeypatch.setattr(
        learning_ablation_command, "write_outputs", lambda b, r, out, h, **kw: written.append(out) or []
    )
    learning_ablation_command.main(["--tables-only"])
    assert written == [Path("runs/tables")]
    learning_ablation_command.main(["--tables-only", "--out", str(tmp_path)])  # the committed: --out results
    assert written[1] == tmp_path


def test_a_finished_run_without_its_record_is_recovered_not_trained_again(tmp_path, monkeypatch):
    import yaml

    from sb3_pmc.common.cli import parse_kwargs
    from sb3_pmc.zoo.callbacks import write_evaluations

    run = la.Run("lead", 3, 1000, 2, 2)
    work = tmp_path / "work"
    run_dir = la.run_folder(work, run) / "maddpg" / f"{la.ENV_ID}-{la.BLOCK}_1"
    config_dir = run_dir / f"{la.ENV_ID}-{la.BLOCK}"
    config_dir.mkdir(parents=True)
    args = {"seed": 3, "n_timesteps": 1000, "eval_freq": 500, "eval_episodes": 2,
            "hyperparams": parse_kwargs(run.params)}  # fmt: skip
    (config_dir / "args.yml").write_text(yaml.safe_dump(args))
    (config_dir / "command.txt").write_text("python -m sb3_pmc.train ...\n")
    history = {"timesteps": [500, 1000], "results": [[0.1, 0.3], [0.5, 0.7]],
               "detection_rate": [[0.1, 0.2], [0.4, 0.6]], "closest_distance": [[0.2, 0.2], [0.1, 0.1]]}  # fmt: skip
    write_evaluations(run_dir / "evaluations.npz", history)
    (run_dir / f"{la.ENV_ID}-{la.BLOCK}.zip").write_bytes(b"")

    import subprocess

    real_run = subprocess.run

    def no_training(cmd, *args, **kwargs):
        if "sb3_pmc.train" in cmd:
            raise AssertionError("a finished run was trained again")
        return real_run(cmd, *args, **kwargs)  # git, for the record's provenance

    monkeypatch.setattr(subprocess, "run", no_training)
    record = la.train_one(run, work, CONF, "k")
    assert record["curve"]["detection_rate"] == pytest.approx([0.15, 0.5])
    assert record["final_detection_rate"] == pytest.approx(0.5) and record["key"] == "k"
    # another seed's settings do not match: that one would be trained
    assert not la._same_run(config_dir, la.Run("lead", 4, 1000, 2, 2))
