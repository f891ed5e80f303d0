"""The online-filter comparison: which model each run is measured with, the filters' LL on the
team's own episodes, records reused by key, and the tables (no training: the shipped paper
team stands in for the ablation's runs)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_pmc import online_comparison as cli
from sb3_pmc.filters import load_filter, log_likelihood
from sb3_pmc.paper import online_comparison as oc

PAPER_TEAM = Path("pretrained/paper/FugitiveEscape-v0.zip")
REFERENCE = Path("pretrained/pmc_heuristic.pt")


def _fake_run(work: Path, config: str, seed: int, model: Path = PAPER_TEAM, best: bool = True) -> Path:
    """An ablation run folder as ``python -m sb3_pmc.train`` leaves it, holding ``model``."""
    run = work / "logs" / f"{config}_s{seed}" / "maddpg" / "FugitiveEscape-v0-PMC-Heu_1"
    run.mkdir(parents=True)
    shutil.copy(model, run / "FugitiveEscape-v0-PMC-Heu.zip")
    if best:
        shutil.copy(model, run / "best_model.zip")
    return run


def test_a_run_is_measured_with_its_best_model_and_an_unfinished_one_is_skipped(tmp_path):
    run = _fake_run(tmp_path, "default", 1)
    assert oc.run_model(tmp_path, "default", 1) == run / "best_model.zip"
    (run / "best_model.zip").unlink()
    assert oc.run_model(tmp_path, "default", 1) == run / "FugitiveEscape-v0-PMC-Heu.zip"
    assert oc.run_model(tmp_path, "online_refine", 1) is None
    unfinished = tmp_path / "logs" / "baseobs_s1" / "maddpg" / "FugitiveEscape-v0-PMC-Heu_1"
    unfinished.mkdir(parents=True)
    (unfinished / "rl_model_1000_steps.zip").write_bytes(b"")
    assert oc.run_model(tmp_path, "baseobs", 1) is None


def test_the_scorer_sums_each_filters_log_likelihood_of_the_true_position(env):
    frozen = load_filter(str(REFERENCE)).eval()
    score, totals = oc.mean_ll_scorer({"a": frozen})
    obs, infos = env.reset(seed=3)
    batches = []
    for _ in range(3):
        x = np.stack([obs[a] for a in env.possible_agents])
        info = [infos[a] for a in env.possible_agents]
        score(x, info)
        batches.append((x, np.stack([i["evader_position"] for i in info]) / env.config.map_size))
        obs, _, _, _, infos = env.step({a: env.action_space(a).sample() * 0 for a in env.possible_agents})
    x = th.as_tensor(np.concatenate([b[0] for b in batches]), dtype=th.float32)
    y = th.as_tensor(np.concatenate([b[1] for b in batches]), dtype=th.float32)
    with th.no_grad():
        want = log_likelihood(frozen(x), y)
    assert totals["a"][1] == len(want) == 3 * len(env.possible_agents)
    assert totals["a"][0] == pytest.approx(float(want.sum()), rel=1e-5)


def test_measures_are_recorded_reused_by_key_and_tabled(tmp_path, monkeypatch):
    work, records, out = tmp_path / "work", tmp_path / "records", tmp_path / "out"
    _fake_run(work, "default", 1)
    _fake_run(work, "online_refine", 1)
    abl = tmp_path / "abl"
    abl.mkdir()
    (abl / "default_s1.json").write_text(json.dumps({"wall_s_this_session": 60.0}))
    from sb3_pmc.zoo.callbacks import write_evaluations

    history = {"timesteps": [500, 1000], "n_episodes": [1, 1], "results": [[1.0], [2.0]], "detection_rate": [[0.1], [0.2]],
               "closest_distance": [[0.3], [0.2]], "filter_ll": [1.0, 2.0]}  # fmt: skip
    write_evaluations(work / "logs/default_s1/maddpg/FugitiveEscape-v0-PMC-Heu_1/evaluations.npz", history)
    curve = {"env_steps": [500, 1000], "detection_rate": [0.1, 0.2], "team_reward": [1.0, 2.0],
             "closest_distance": [0.3, 0.2], "filter_ll": [1.0, 2.0]}  # fmt: skip
    by_config = oc.measure_all(work, records, abl, [1], REFERENCE, 1, 100_000, None, progress=False)
    assert list(by_config) == ["default", "online_refine", "heuristic"]
    default = by_config["default"][0]
    # the paper team's filter is the frozen pretrained one: the two LLs are one measurement
    assert default["own_filter_ll"] == pytest.approx(default["frozen_filter_ll"], rel=1e-6)
    assert default["validation_curve"] == curve and by_config["online_refine"][0]["validation_curve"] == {}
    assert default["train_wall_s"] == 60.0 and by_config["online_refine"][0]["train_wall_s"] is None
    heuristic = by_config["heuristic"][0]
    assert heuristic["own_filter_ll"] is None and np.isfinite(heuristic["frozen_filter_ll"])
    assert sorted(p.name for p in records.iterdir()) == [
        "default_s1.json",
        "heuristic.json",
        "online_refine_s1.json",
    ]

    # a second call measures nothing: every record's key matches
    monkeypatch.setattr(oc, "measure_run", lambda *a, **k: pytest.fail("measured again"))
    again = oc.measure_all(work, records, abl, [1], REFERENCE, 1, 100_000, None, progress=False)
    assert again == by_config
    # another model in a run folder is measured again, the others are not
    calls = []
    measured = {k: default[k] for k in ("summary", "env_steps", "n_observations", *oc.LL_KEYS)}
    monkeypatch.setattr(oc, "measure_run", lambda *a, **k: calls.append(a[0]) or measured)
    shutil.copy(
        "pretrained/FugitiveEscape-v0.zip",
        work / "logs/online_refine_s1/maddpg/FugitiveEscape-v0-PMC-Heu_1/best_model.zip",
    )
    oc.measure_all(work, records, abl, [1], REFERENCE, 1, 100_000, None, progress=False)
    assert [Path(c).parts[-4] for c in calls] == ["online_refine_s1"]

    paths = oc.write_outputs(by_config, out, 3, None, {"Heuristic (20 validation episodes)": 0.67})
    assert sorted(p.name for p in paths) == [
        "online_filter.csv",
        "online_filter.json",
        "online_filter.md",
        "online_filter.png",
    ]
    md = (out / "online_filter.md").read_text()
    assert "| PMC(Heu), frozen (the paper) | 1 of 3 |" in md and "| Heuristic (scripted" in md
    assert "not measured: no --heuristic-test" in md and "unfinished runs" in md


def test_a_committed_measurement_stands_in_for_an_absent_run_folder_only_if_it_matches(tmp_path, monkeypatch):
    work, records = tmp_path / "work", tmp_path / "records"
    _fake_run(work, "default", 1)
    first = oc.measure_all(work, records, tmp_path, [1], REFERENCE, 1, 100_000, None, progress=False)
    shutil.rmtree(work)  # another machine: the records came with the checkout, the runs did not
    monkeypatch.setattr(oc, "measure_run", lambda *a, **k: pytest.fail("measured again"))
    again = oc.measure_all(work, records, tmp_path, [1], REFERENCE, 1, 100_000, None, progress=False)
    assert again == first
    # measured on other episodes: no stand-in, and with no row left no heuristic row either
    assert oc.measure_all(work, records, tmp_path, [1], REFERENCE, 2, 100_000, None, progress=False) == {}
    record = json.loads((records / "default_s1.json").read_text())
    record["model_sha256"] = "0" * 64  # a record that does not name the model its key was made of
    (records / "default_s1.json").write_text(json.dumps(record))
    assert oc.measure_all(work, records, tmp_path, [1], REFERENCE, 1, 100_000, None, progress=False) == {}


def test_the_default_out_is_not_the_committed_results(tmp_path, monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    written = []
    monkeypatch.setattr(cli, "measure_all", lambda *a, **k: {"default": [{}]})
    monkeypatch.setattr(cli, "write_outputs", lambda by, out, *a: written.append(out) or [])
    cli.main(["--records", str(tmp_path / "r"), "--no-progress"])
    assert written == [Path("runs/tables")]


def test_the_cli_refuses_bad_input_before_measuring(tmp_path, capsys):
    for argv, why in (
        (["-n", "0"], "--episodes must be >= 1"),
        (["--reference", str(tmp_path / "none.pt")], "no filter checkpoint"),
        (["--heuristic-test", str(tmp_path)], "is not a dataset folder"),
        (["--work", str(tmp_path)], "no finished run of default, online_refine"),
    ):
        with pytest.raises(SystemExit):
            cli.main([*argv, "--records", str(tmp_path / "r"), "--no-progress"])
        assert why in capsys.readouterr().err
