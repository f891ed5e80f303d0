"""``python -m sb3_pmc.reproduce``: the whole Table 3 pipeline at its smallest budget, and
the pieces that need no training."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from sb3_pmc import reproduce as reproduce_command
from sb3_pmc.paper import table3 as reproduce
from sb3_pmc.paper import table3_runs
from sb3_pmc.paper.numbers import TABLE3


def _episodes(dr: list[float]) -> list[dict]:
    return [
        {"detection_rate": d, "closest_distance": 0.1, "reward": 1.0, "length": 100, "reached_hideout": True}
        for d in dr
    ]


def test_a_learning_row_pools_episodes_and_reports_the_spread_of_seed_means():
    row = reproduce.pooled_row("X+MADDPG", {1: _episodes([0.0, 0.2]), 2: _episodes([0.4, 0.6])})
    s = row["summary"]
    np.testing.assert_allclose(
        [
            s["detection_rate_mean"],
            s["detection_rate_std"],
            s["seed_detection_rate_mean"],
            s["seed_detection_rate_std"],
        ],
        [0.3, np.std([0.0, 0.2, 0.4, 0.6]), 0.3, 0.2],
    )
    assert s["episodes"] == 4 and s["seeds"] == 2
    assert set(row["per_seed"]) == {"1", "2"}


def test_claim_check_says_what_holds_and_what_does_not():
    rows = [
        {"team": t, "summary": {"detection_rate_mean": v}}
        for t, v in [("Heuristic", 0.5), ("EED", 0.6), ("FC(Heu)+MADDPG", 0.3), ("PMC(Heu)+MADDPG", 0.4)]
    ]
    claims = reproduce.claim_check(rows)
    assert "does NOT hold" in claims[0] and "EED" in claims[0]
    assert "NOT higher" in claims[1] and "NOT higher" in claims[2]
    assert "holds" in claims[3] and "NOT" not in claims[3]
    # a row with departures is checked against the heuristic, and left out of the paper's claim
    ours = [*rows, {"team": "PMC(Heu)+LastDet@50c+MADDPG", "summary": {"detection_rate_mean": 0.2}}]
    claims = reproduce.claim_check(ours)
    assert "holds" in claims[3] and "NOT" not in claims[3]
    assert (
        claims[4]
        == "PMC(Heu)+LastDet@50c+MADDPG (departures from the paper) vs Heuristic: 0.200 vs 0.500 (NOT higher)."
    )
    # ... and against the scripted rule they build on; without the paper's row, still checked
    rule = {"team": "PMC(Heu)+Highest-Prob", "summary": {"detection_rate_mean": 0.15}}
    oracle = {"team": "Oracle", "summary": {"detection_rate_mean": 0.99}, "reference": "told the truth"}
    assert reproduce.claim_check([*ours, rule, oracle])[4:] == [
        "PMC(Heu)+LastDet@50c+MADDPG (departures from the paper) vs Heuristic: 0.200 vs 0.500 (NOT higher).",
        "PMC(Heu)+LastDet@50c+MADDPG (departures from the paper) vs PMC(Heu)+Highest-Prob: 0.200 vs 0.150 (higher).",
    ]
    alone = [rows[0], ours[-1], rule]
    assert reproduce.claim_check(alone) == [
        "PMC(Heu)+MADDPG was not trained: the paper's claims are not checked.",
        "PMC(Heu)+LastDet@50c+MADDPG (departures from the paper) vs Heuristic: 0.200 vs 0.500 (NOT higher).",
        "PMC(Heu)+LastDet@50c+MADDPG (departures from the paper) vs PMC(Heu)+Highest-Prob: 0.200 vs 0.150 (higher).",
    ]


def test_bad_arguments_are_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="budget"):
        reproduce.reproduce(budget=0, work=tmp_path, out=tmp_path)
    with pytest.raises(ValueError, match="unknown variant"):
        reproduce.reproduce(budget=0.01, variants=["PMC-Hue"], work=tmp_path, out=tmp_path)
    with pytest.raises(ValueError, match="seeds must differ"):
        reproduce.reproduce(budget=0.01, seeds=[1, 1], work=tmp_path, out=tmp_path)
    assert not any(tmp_path.iterdir())


def test_table3_settings_are_reproduces_arguments_checked_and_completed(tmp_path):
    import inspect
    from pathlib import Path

    from sb3_pmc.zoo.experiment import DEFAULT_CONF

    defaults = {n: p.default for n, p in inspect.signature(reproduce.reproduce).parameters.items()}
    settings = reproduce.Table3Settings.checked(**{**defaults, "work": "w", "out": "o"})
    assert settings == reproduce.Table3Settings(
        budget=1.0, seeds=[1000, 2000, 3000], work=Path("w"), out=Path("o"), jobs=2, conf=Path(DEFAULT_CONF),
        variants=[v for v, _, _ in table3_runs.LEARNING_ROWS if not v.endswith("Evaders")], reuse_filters=False,
        ship=None, progress=True, n_episodes=50, records=Path("o/table3_runs"), ship_variant="PMC-Heu",
        filter_budget=None, storage=None, study_name="table3", heartbeat_interval=60, env_kwargs={},
    )  # fmt: skip
    small = reproduce.Table3Settings.checked(
        **{**defaults, "budget": 0.01, "seeds": (7,), "ship": "s", "records": "r", "variants": ["PMC-Heu"]}
    )
    assert (small.n_episodes, small.seeds, small.ship, small.records) == (2, [7], Path("s"), Path("r"))
    assert small.variants == ["PMC-Heu"]
    with pytest.raises(ValueError, match="--heartbeat-interval must be >= 1 s, got 0"):
        reproduce.Table3Settings.checked(**{**defaults, "heartbeat_interval": 0})


def test_a_table_of_several_evaders_trains_only_the_rows_of_that_env(tmp_path):
    import inspect

    defaults = {n: p.default for n, p in inspect.signature(reproduce.reproduce).parameters.items()}
    two = reproduce.Table3Settings.checked(
        **{**defaults, "work": "w", "out": "o", "env_kwargs": {"n_evaders": 2}}
    )
    assert two.variants == ["PMC-Heu-Bounded-2Evaders"] and two.env_kwargs == {"n_evaders": 2}
    (tmp_path / "filters").mkdir()
    shutil.copyfile("pretrained/pmc_heuristic.pt", tmp_path / "filters" / "pmc_heuristic.pt")
    jobs = reproduce.plan_training(tmp_path, 0.01, [7], two.conf, two.variants, 2, two.env_kwargs)
    assert [(j.variant, j.env_kwargs) for j in jobs] == [("PMC-Heu-Bounded-2Evaders", {"n_evaders": 2})]
    with pytest.raises(ValueError, match=r"'PMC-Heu-Bounded' trains on another env than this table's \(n_evaders: "
                       r"the block 1, the table 2\)"):  # fmt: skip
        reproduce.plan_training(tmp_path, 0.01, [7], two.conf, ["PMC-Heu-Bounded"], 2, two.env_kwargs)
    with pytest.raises(ValueError, match="n_evaders"):
        reproduce.Table3Settings.checked(**{**defaults, "env_kwargs": {"n_evaders": 0}})


def test_a_table_of_another_game_leaves_the_papers_columns_and_claims_out():
    summary = {f"{m}_{x}": 0.5 for m in reproduce.METRICS for x in ("mean", "std")} | {"episodes": 2}
    rows = [{"team": t, "summary": dict(summary)} for t in ("Heuristic", "PMC(Heu)+Highest-Prob")]
    rows.append(
        {
            "team": "PMC(Heu)+LastDet@50c+BoundedResidual(Split)+MADDPG",
            "summary": dict(summary, detection_rate_mean=0.7),
        }
    )
    env = {"n_evaders": 2}
    claims = reproduce.claim_check(rows, env)
    assert claims[0] == "Not the paper's game (n_evaders=2): the paper's claims are not checked."
    assert claims[1].endswith("vs Heuristic: 0.700 vs 0.500 (higher).")
    result = {"provenance": {"command": "c", "git_revision": "r", "machine": "m", "date_utc": "d"}, "budget": 0.2,
              "train_env_steps": 300000, "seeds": [1], "episodes": 2, "rows": rows, "claims": claims,
              "stage_wall_s": {}, "env_kwargs": env}  # fmt: skip
    md = reproduce.table_markdown(result)
    assert md.startswith("# Table 3: search teams on Fugitive Escape (n_evaders=2)")
    assert "| Heuristic | 0.500 ± 0.500 | — | 0.500 ± 0.500 | 0.50 ± 0.50 | — | — | — |" in md
    assert "Env: n_evaders=2, not the paper's game" in md and "Paper: their Table 3" not in md
    csv_heuristic = next(
        line for line in reproduce.table_csv(result).splitlines() if line.startswith("Heuristic")
    )
    assert csv_heuristic.endswith(",,,,,,")


def test_bad_env_kwargs_are_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        reproduce_command.main(
            ["--env-kwargs", "n_evaders", "--work", str(tmp_path), "--out", str(tmp_path / "o")]
        )
    assert "--env-kwargs: expected key:value, got 'n_evaders'" in capsys.readouterr().err


def test_train_command_points_the_filter_rows_at_the_pipelines_checkpoints(tmp_path):
    cmd = reproduce.train_command("PMC-Heu", 7, tmp_path, 1000, 100, tmp_path / "c.yml", "pmc_heuristic")
    assert cmd[cmd.index("--seed") + 1] == "7" and cmd[cmd.index("-n") + 1] == "1000"
    assert (
        f"policy_kwargs.features_extractor.filter_checkpoint:{tmp_path / 'filters' / 'pmc_heuristic.pt'}"
        in cmd
    )
    assert not any(
        "filter_checkpoint" in c
        for c in reproduce.train_command("BaseObs", 7, tmp_path, 1000, 100, tmp_path, None)
    )


def test_a_critic_burn_in_is_scaled_with_the_budget_and_reaches_the_training_command(tmp_path):
    conf = tmp_path / "maddpg.yml"
    conf.write_text(
        "FugitiveEscape-v0-BaseObs:\n  n_timesteps: 1000\n  learning_starts: 100\n"
        "  actor_learning_starts: 300\n  policy_kwargs: {features_extractor: {variant: base}}\n"
    )
    assert reproduce._block_steps(conf, "BaseObs") == (1000, 100, 300)
    cmd = reproduce.train_command("BaseObs", 7, tmp_path, 500, 50, conf, None, actor_learning_starts=150)
    assert cmd[cmd.index("-params") + 1 :] == ["learning_starts:50", "actor_learning_starts:150"]
    block = reproduce.run_block(conf, "BaseObs", 500, 50, None, 150)
    assert (block["n_timesteps"], block["learning_starts"], block["actor_learning_starts"]) == (500, 50, 150)


def test_reused_filters_are_only_those_the_chosen_rows_read(tmp_path, monkeypatch):
    from sb3_pmc.common.vec_env import make_parallel_vec_env
    from sb3_pmc.filters import PMCFilter

    (tmp_path / "filters").mkdir()
    PMCFilter(make_parallel_vec_env(1, seed=0).layout, hidden=4).save(
        tmp_path / "filters" / "pmc_heuristic.pt"
    )
    fitted = []
    monkeypatch.setattr(
        "sb3_pmc.paper.filter_tables.build_tables", lambda **kw: fitted.append(kw) or {"timings_s": {}}
    )
    got = reproduce.stage_filters(tmp_path, 1.0, True, False, ["PMC-Heu", "PMC-Heu-Lead"])
    assert got == {"reused": [str(tmp_path / "filters" / "pmc_heuristic.pt")]} and not fitted
    got = reproduce.stage_filters(tmp_path, 1.0, True, False, ["FC-Heu"])  # fc_heuristic.pt absent: fit
    assert [(kw["policies"], kw["models"]) for kw in fitted] == [(("heuristic",), ("fc",))]
    # only the missing ones, grouped by dataset; the present pmc_heuristic.pt is kept (runs'
    # records are keyed by its sha256), and --filter-budget sizes the fits alone
    fitted.clear()
    got = reproduce.stage_filters(tmp_path, 0.2, True, False, ["FC-Heu", "PMC-Random", "FC-Random"], 1.0)
    assert [(kw["policies"], kw["models"]) for kw in fitted] == [
        (("heuristic",), ("fc",)),
        (("random",), ("fc", "pmc")),
    ]
    assert [(kw["budget"], kw["train_episodes"], kw["test_episodes"]) for kw in fitted] == [
        (1.0, 300, 100)
    ] * 2
    assert got["reused"] == [str(tmp_path / "filters" / "pmc_heuristic.pt")]
    assert got["fitted"] == [
        str(tmp_path / "filters" / f"{s}.pt") for s in ("fc_heuristic", "fc_random", "pmc_random")
    ]
    # without reuse: FC and PMC on both datasets in one call, at the main budget
    fitted.clear()
    reproduce.stage_filters(tmp_path, 0.2, False, False, ["PMC-Heu"])
    assert [(kw["policies"], kw["models"], kw["budget"]) for kw in fitted] == [
        (("random", "heuristic"), ("fc", "pmc"), 0.2)
    ]


def test_ship_takes_the_chosen_rows_models_and_refuses_others(tmp_path):
    with pytest.raises(ValueError, match="'Nope' is not a learning row"):
        reproduce.stage_pretrained(tmp_path, tmp_path, [], [], {}, 1.0, "Nope")
    with pytest.raises(ValueError, match="needs the PMC-Heu-Residual variant trained"):
        reproduce.stage_pretrained(tmp_path, tmp_path, [], [], {}, 1.0, "PMC-Heu-Residual")
    elsewhere = [{"variant": "PMC-Heu", "seed": 1, "evaluated_model": str(tmp_path / "absent.zip")}]
    with pytest.raises(ValueError, match="needs the models on this machine"):
        reproduce.stage_pretrained(tmp_path, tmp_path, elsewhere, [], {}, 1.0)


@pytest.mark.slow
def test_reproduce_at_the_smallest_budget_writes_every_row_and_figure(tmp_path):
    work, out, ship = tmp_path / "work", tmp_path / "out", tmp_path / "pretrained"
    cmd = [
        sys.executable, "-m", "sb3_pmc.reproduce", "--budget", "0.002", "--work", str(work),
        "--out", str(out), "--ship", str(ship), "--episodes", "2", "--no-progress",
    ]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=1800)
    result = json.loads((out / "table3.json").read_text())
    teams = [r["team"] for r in result["rows"]]
    # every row of the paper's game (the several-evader rows belong to tables of their env)
    one_evader = [(v, label) for v, label, _ in reproduce.LEARNING_ROWS if not v.endswith("Evaders")]
    assert teams == [
        "Heuristic", "EED", "PMC(Heu)+Highest-Prob", "PMC(Heu)+Search",
        *(label for _, label in one_evader),
        "Oracle (true evader position; not observation-only)",  # the reference row, last
    ]  # fmt: skip
    assert set(teams) >= set(TABLE3)  # every row of the paper's table (and ours beside them)
    for r in result["rows"]:
        assert r["summary"]["episodes"] == (2 * 3 if r["team"].endswith("+MADDPG") else 2)
    assert len(result["runs"]) == len(one_evader) * 3 and result["seeds"] == list(reproduce.DEFAULT_SEEDS)
    assert set(result["stage_wall_s"]) >= {
        "filters (datasets + FC/PMC fits)",
        "training + evaluation of the learning runs",
        "evaluation of the scripted teams",
    }
    for name in ("training_curves.png", "table3_bars.png", "replay_heuristic_vs_pmc_maddpg_strip.png"):
        with Image.open(out / "figures" / name) as im:
            assert im.size[0] > 100
    with Image.open(out / "figures" / "replay_heuristic_vs_pmc_maddpg.gif") as gif:
        assert gif.n_frames > 3
    md = (out / "table3.md").read_text()
    assert "Git revision" in md and "PMC(Heu)+MADDPG" in md and "0.84 ± 0.12" in md
    assert (out / "table3.csv").read_text().startswith("# command: ")
    card = json.loads((ship / "model_card.json").read_text())
    assert len(card["models"]) == 3 and (ship / "FugitiveEscape-v0.zip").is_file()
    assert "## Training runs" in md
    records = sorted(p.name for p in (out / "table3_runs").iterdir())
    assert records == sorted(f"{v}_s{s}.json" for v, _ in one_evader for s in reproduce.DEFAULT_SEEDS)
    # a second run reuses every run's record instead of training and evaluating again
    subprocess.run([*cmd, "--reuse-filters"], check=True, capture_output=True, text=True, timeout=1800)
    again = json.loads((out / "table3.json").read_text())
    assert all(r["from_record"] for r in again["runs"])
    assert [r["summary"] for r in again["rows"]] == [r["summary"] for r in result["rows"]]
    # "another machine": only the records and the filters travel, no run folder, no model
    shutil.rmtree(work / "logs")
    elsewhere = [c for c in cmd if c not in ("--ship", str(ship))] + ["--reuse-filters"]
    subprocess.run(elsewhere, check=True, capture_output=True, text=True, timeout=1800)
    third = json.loads((out / "table3.json").read_text())
    assert [r["summary"] for r in third["rows"]] == [r["summary"] for r in result["rows"]]
    assert not (work / "logs").exists() or not any((work / "logs").rglob("*.zip"))  # nothing trained
    with Image.open(out / "figures" / "training_curves.png") as im:
        assert im.size[0] > 100  # drawn from the records' curves


def _finished_run(tmp_path, steps: int, model: bool = True):
    name = f"{reproduce.ENV_ID}-BaseObs"
    run = tmp_path / "logs" / "seed_7" / "maddpg" / f"{name}_1"
    (run / name).mkdir(parents=True)
    (run / name / "config.yml").write_text(f"n_timesteps: {steps}\n")
    (run / "progress_episodes.csv").write_text(
        "episode,env_steps,team_reward,detection_rate,closest_distance,length,reached_hideout\n"
        "1,100,0.5,0.25,0.1,100,1\n"
    )
    (run / (f"{name}.zip" if model else "rl_model_500_steps.zip")).write_bytes(b"model")
    return run


def _job(tmp_path, steps: int, cmd: list[str], key: str = "k1") -> reproduce.TrainingJob:
    return reproduce.TrainingJob("BaseObs", 7, cmd, tmp_path, tmp_path / "log.txt", steps, key)


@pytest.fixture
def fake_evaluation(monkeypatch):
    """Evaluation without a model: every run scores the same two episodes."""
    evaluated = []

    def evaluate(job, run, n_episodes):
        evaluated.append((job.variant, job.seed))
        return run / "best_model.zip", _episodes([0.5, 0.25]), 900

    monkeypatch.setattr(table3_runs, "_evaluate_run", evaluate)
    return evaluated


def test_a_finished_run_is_reused_only_for_the_same_training_length(tmp_path, monkeypatch, fake_evaluation):
    _finished_run(tmp_path, 1000)
    records = tmp_path / "records"
    record = table3_runs.run_one(_job(tmp_path, 1000, ["never-run"]), records, 2)
    assert record["wall_s"] == 0.0 and record["from_record"] is None  # trained before, now recorded
    started = []
    monkeypatch.setattr(table3_runs, "run_logged", lambda cmd, log, what: started.append(cmd) or 1.0)
    record = table3_runs.run_one(_job(tmp_path, 2000, ["never-run"], key="k2"), records, 2)
    assert started == [["never-run"]]  # another budget: a new run, not the old one


def test_a_run_with_a_matching_record_is_neither_trained_nor_evaluated(
    tmp_path, monkeypatch, fake_evaluation
):
    records = tmp_path / "records"
    _finished_run(tmp_path, 1000)
    first = table3_runs.run_one(_job(tmp_path, 1000, ["train"]), records, 2)
    assert fake_evaluation == [("BaseObs", 7)]
    shutil.rmtree(tmp_path / "logs")  # another machine: the record alone
    monkeypatch.setattr(table3_runs, "run_logged", lambda cmd, log, what: pytest.fail(f"started {cmd}"))
    again = table3_runs.run_one(_job(tmp_path, 1000, ["train"]), records, 2)
    assert fake_evaluation == [("BaseObs", 7)] and again["from_record"]
    assert again["episodes"] == first["episodes"] == _episodes([0.5, 0.25])
    assert again["training_curve"]["detection_rate"] == [0.25] and again["evaluated_env_steps"] == 900


def test_a_stale_record_is_trained_again_and_a_corrupt_one_is_refused(tmp_path, monkeypatch, fake_evaluation):
    records = tmp_path / "records"
    _finished_run(tmp_path, 1000)
    table3_runs.run_one(_job(tmp_path, 1000, ["train"]), records, 2)
    shutil.rmtree(tmp_path / "logs")
    started = []

    def fake_train(cmd, log, what):
        started.append(cmd)
        _finished_run(tmp_path, 1000)
        return 1.0

    monkeypatch.setattr(table3_runs, "run_logged", fake_train)
    table3_runs.run_one(_job(tmp_path, 1000, ["train"], key="other settings"), records, 2)
    assert started == [["train"]]
    (records / "BaseObs_s7.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"BaseObs_s7.json is corrupt"):
        table3_runs.run_one(_job(tmp_path, 1000, ["train"]), records, 2)


def test_an_interrupted_run_is_resumed_from_its_last_checkpoint(tmp_path, monkeypatch, fake_evaluation):
    _finished_run(tmp_path, 1000, model=False)
    started = []
    monkeypatch.setattr(table3_runs, "run_logged", lambda cmd, log, what: started.append(cmd) or 1.0)
    table3_runs.run_one(_job(tmp_path, 1000, ["train"]), tmp_path / "records", 2)
    assert started == [["train", "--resume"]]


def test_ship_filter_replaces_the_shipped_filter_and_keeps_the_agents_own(tmp_path, capsys):
    import shutil
    from pathlib import Path

    import torch

    from sb3_pmc.common.safe_load import sha256_of, verify_shipped
    from sb3_pmc.filters import PMCFilter, load_filter

    shipped = Path(reproduce.__file__).resolve().parents[2] / "pretrained"
    ship = tmp_path / "pretrained"
    shutil.copytree(shipped, ship)
    before = json.loads((ship / "model_card.json").read_text())
    # the agents' filter: the shipped one until a first refit, then the file kept beside it
    agents_hash = sha256_of(ship / before.get("agents_filter", before["filter"]))
    old_hash = sha256_of(ship / "pmc_heuristic.pt")
    layout = load_filter(ship / "pmc_heuristic.pt").layout
    torch.manual_seed(0)
    unfinished, refit = tmp_path / "unfinished.pt", tmp_path / "refit.pt"
    PMCFilter(layout).save(unfinished, training={"fit_complete": False, "epochs_run": 3})
    with pytest.raises(SystemExit):
        reproduce_command.main(["--ship-filter", str(unfinished), "--ship", str(ship)])
    assert "did not finish" in capsys.readouterr().err and sha256_of(ship / "pmc_heuristic.pt") == old_hash
    meta = {"fit_complete": True, "epochs_run": 40, "best_epoch": 20, "best_val_nll": -8.5}
    PMCFilter(layout).save(refit, training=meta)
    for _ in range(2):  # a second refit keeps the agents' filter, not the first refit
        reproduce_command.main(["--ship-filter", str(refit), "--ship", str(ship)])
    card = json.loads((ship / "model_card.json").read_text())
    assert card["agents_filter"] == reproduce.AGENTS_FILTER_NAME
    assert sha256_of(ship / reproduce.AGENTS_FILTER_NAME) == agents_hash  # what the agents were trained with
    assert sha256_of(ship / "pmc_heuristic.pt") == sha256_of(refit)
    assert load_filter(ship / "pmc_heuristic.pt").arch == "pmc" and card["filter_refit"]["best_epoch"] == 20
    assert set(card["sha256"]) == {"pmc_heuristic.pt", reproduce.AGENTS_FILTER_NAME, *card["models"]}
    for name in card["sha256"]:
        verify_shipped(ship / name)
    md = (ship / "MODEL_CARD.md").read_text()
    assert reproduce.AGENTS_FILTER_NAME in md and "refitted since" in md and "validation NLL -8.500" in md
    with pytest.raises(SystemExit):
        reproduce_command.main(["--ship-filter", str(refit)])  # needs --ship
