"""``python -m sb3_pmc.generalisation``: the grid of teams x unseen conditions, its tables
and heat map, and the conditions' env arguments."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.common.provenance import provenance
from sb3_pmc.paper.generalisation import (
    CONDITIONS,
    condition_kwargs,
    detection_matrix,
    grid_csv,
    grid_markdown,
    refusals,
    run_grid,
)

ROOT = Path(__file__).resolve().parent.parent


def test_each_condition_is_a_valid_env_configuration_that_differs_from_the_default():
    default = FugitiveConfig.from_kwargs()
    for name in CONDITIONS:
        config = FugitiveConfig.from_kwargs(**condition_kwargs(name))
        assert (config == default) == (name == "trained"), name
    swapped = FugitiveConfig.from_kwargs(**condition_kwargs("other hideouts"))
    assert swapped.known_hideout_candidates == default.unknown_hideout_candidates
    assert swapped.unknown_hideout_candidates == default.known_hideout_candidates
    assert condition_kwargs("detection x2", {"max_timesteps": 30}) == {
        "max_timesteps": 30,
        "detection_factor": 8.0,
    }
    with pytest.raises(ValueError, match="unknown condition 'moon'"):
        condition_kwargs("moon")


def test_the_grid_evaluates_every_team_on_the_same_episodes_of_each_condition():
    conds = ["trained", "detection x2", "other hideouts"]
    grid = run_grid(["heuristic", "eed"], conds, 2, {"max_timesteps": 30}, progress=False)
    assert grid["teams"] == ["Heuristic", "EED"] and grid["conditions"] == conds
    m = detection_matrix(grid)
    assert m.shape == (2, 3) and ((m >= 0) & (m <= 1)).all()
    again = run_grid(["heuristic"], ["detection x2"], 2, {"max_timesteps": 30}, progress=False)
    np.testing.assert_array_equal(detection_matrix(again)[0], m[0, 1:2])  # fixed seeds: the same cell
    # conditions in worker processes: the same cells, every episode, in the same order
    parallel = run_grid(["heuristic", "eed"], conds, 2, {"max_timesteps": 30}, progress=False, jobs=2)
    assert parallel["conditions"] == conds and parallel["cells"] == grid["cells"]
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        run_grid(["heuristic"], conds, 1, jobs=0)


def test_a_team_that_refuses_a_condition_gets_a_refused_cell_and_the_grid_goes_on():
    # the filter checkpoint names velocity scale 15; the faster evader's layout has 20
    conds = ["trained", "faster evader"]
    # (the default episode length: max_timesteps is part of the layout too)
    grid = run_grid(["highest-prob:pretrained/pmc_heuristic.pt", "heuristic"], conds, 1, progress=False)
    team = "PMC(Heu)+Highest-Prob"
    assert grid["teams"] == [team, "Heuristic"]
    assert "velocity_scale" in grid["cells"]["faster evader"][team]["refused"]
    assert (
        "summary" in grid["cells"]["trained"][team]
        and "summary" in grid["cells"]["faster evader"]["Heuristic"]
    )
    m = detection_matrix(grid)
    assert np.isnan(m[0, 1]) and np.isfinite(m[0, 0]) and np.isfinite(m[1]).all()
    assert [(t, c) for t, c, _ in refusals(grid)] == [(team, "faster evader")]
    md = grid_markdown(grid, provenance())
    assert f"| {team} | " in md and "| refused |" in md and "Refused cells" in md
    assert f'"{team}","faster evader",0,nan' in grid_csv(grid, provenance())


def test_a_model_zip_runs_under_the_faster_evader_on_purpose_and_another_team_size_is_refused(tmp_path):
    from sb3_pmc.common.env_match import EnvMismatchError
    from sb3_pmc.common.evaluation import evaluate_teams
    from sb3_pmc.common.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.common.vec_env import make_parallel_vec_env
    from sb3_pmc.maddpg import MADDPG

    small = {"max_timesteps": 30}
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=small, seed=0)
    MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=10, buffer_size=600,
        policy_kwargs={"net_arch": [8], "features_extractor_class": FilterFeaturesExtractor,
                       "features_extractor_kwargs": observation_variant_kwargs("base", venv.layout)},
    ).save(tmp_path / "m.zip")  # fmt: skip
    venv.close()
    faster = condition_kwargs("faster evader", small)
    with pytest.raises(
        EnvMismatchError, match=r"evader_max_speed=15\.0, but the env has evader_max_speed=20\.0"
    ):
        evaluate_teams([str(tmp_path / "m.zip")], 1, env_kwargs=faster, progress=False)  # elsewhere: refused
    grid = run_grid([f"m={tmp_path / 'm.zip'}"], ["trained", "faster evader"], 1, small, progress=False)
    assert "summary" in grid["cells"]["faster evader"]["m"] and refusals(grid) == []
    # on a base domain of another max_timesteps too; observations of another size: refused at once
    grid = run_grid([f"m={tmp_path / 'm.zip'}"], ["detection x2"], 1, {"max_timesteps": 31}, progress=False)
    assert "summary" in grid["cells"]["detection x2"]["m"]
    with pytest.raises(ValueError, match="observes 35 numbers per searcher"):
        run_grid(
            [f"m={tmp_path / 'm.zip'}"], ["trained"], 1, {**small, "n_search_parties": 4}, progress=False
        )


def test_the_heat_map_labels_an_empty_cell(tmp_path, monkeypatch):
    from matplotlib.axes import Axes

    from sb3_pmc.paper.figures import heat_map

    written = []
    real = Axes.text
    monkeypatch.setattr(
        Axes, "text", lambda ax, x, y, s, *a, **k: written.append((x, y, s)) or real(ax, x, y, s, *a, **k)
    )
    values = np.array([[0.5, np.nan], [0.25, 1.0]])
    heat_map(values, ["a", "b"], ["c1", "c2"], tmp_path / "h.png", blank_label="refused")
    assert sorted(written) == [(0, 0, "0.50"), (0, 1, "0.25"), (1, 0, "refused"), (1, 1, "1.00")]
    assert (tmp_path / "h.png").stat().st_size > 0


def test_the_command_writes_the_table_the_csv_and_the_heat_map(tmp_path):
    out = tmp_path / "gen"
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_pmc.generalisation", "--teams", "heuristic", "--conditions", "trained",
         "detection x0.5", "-n", "1", "--env-kwargs", "max_timesteps:20", "--out", str(out), "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    md = out.with_suffix(".md").read_text()
    assert "| team | trained | detection x0.5 |" in md and "Git revision" in md
    assert out.with_suffix(".csv").read_text().startswith("# command: ")
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["env_kwargs"]["detection x0.5"] == {"max_timesteps": 20, "detection_factor": 2.0}
    with Image.open(out.with_suffix(".png")) as im:
        assert im.size[0] > 200
    bad = subprocess.run(
        [sys.executable, "-m", "sb3_pmc.generalisation", "--conditions", "moon", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert bad.returncode == 2 and "unknown condition(s) ['moon']" in bad.stderr


def test_the_default_out_is_not_the_committed_results_and_labels_must_differ(monkeypatch, capsys):
    from sb3_pmc import generalisation as cli

    monkeypatch.chdir(ROOT)
    written = []
    monkeypatch.setattr(cli, "run_grid", lambda *a, **k: {"grid": 1})
    monkeypatch.setattr(cli, "write_grid", lambda grid, out: written.append(out) or [])
    cli.main(["--teams", "random"])
    assert written == ["runs/tables/generalisation"]
    monkeypatch.undo()
    with pytest.raises(ValueError, match="the teams 'x=random' and 'x=eed' are both labelled 'x'"):
        run_grid(["x=random", "x=eed"], ["trained"], 1, {"max_timesteps": 5}, progress=False)
