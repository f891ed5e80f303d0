"""The several-evaders study (python -m sb3_pmc.multi_evader): every team on the same
episodes per evader count, the split of the searchers, and its outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

import fugitive_escape
from sb3_pmc import multi_evader as cli
from sb3_pmc.paper.multi_evader import APART, SplitTracker, run_study


def _tracker_and_layout(n_evaders: int):
    config = fugitive_escape.FugitiveConfig(n_evaders=n_evaders)
    layout = fugitive_escape.ObservationLayout.for_config(config)
    return SplitTracker(6, n_evaders, config.map_size, layout), layout, config


def _rows(layout, config, cells) -> np.ndarray:
    obs = np.zeros((6, layout.size))
    obs[:, layout["own_position"]] = np.asarray(cells, float) / config.map_size
    return obs


def test_the_split_counts_each_searcher_for_its_nearest_evader_in_the_game():
    tracker, layout, config = _tracker_and_layout(2)
    obs = _rows(layout, config, [[100, 100]] * 4 + [[1000, 1000]] * 2)
    info = {
        "t": 10,
        "evader_position": np.array([[110.0, 100.0], [990.0, 1000.0]]),
        "evader_in_game": np.array([1, 1]),
    }
    tracker(obs, [info] * 6)
    # evader 1 left the game: all six count for evader 0, and nobody is alone
    tracker(obs, [dict(info, t=70, evader_in_game=np.array([1, 0]))] * 6)
    s = tracker.summary()
    assert s["steps"] == 2 and s["counted_share"] == 1.0
    # the most followed over both steps; the least followed only while both play
    np.testing.assert_allclose(s["searchers_near_sorted"], [5.0, 2.0])
    assert s["alone_share"] == 0.0
    np.testing.assert_allclose(np.asarray(s["profile"])[:2], [[4.0, 2.0], [6.0, 0.0]])
    np.testing.assert_array_equal(np.asarray(s["profile_steps"])[:2], [[1, 1], [1, 0]])


def test_steps_with_the_evaders_close_together_do_not_count():
    tracker, layout, config = _tracker_and_layout(2)
    obs = _rows(layout, config, [[100, 100]] * 6)
    near = np.array([[100.0, 100.0], [100.0 + APART / 2, 100.0]])
    tracker(obs, [{"t": 0, "evader_position": near, "evader_in_game": np.array([1, 1])}] * 6)
    far = np.array([[100.0, 100.0], [100.0 + 2 * APART, 100.0]])
    tracker(obs, [{"t": 1, "evader_position": far, "evader_in_game": np.array([1, 1])}] * 6)
    s = tracker.summary()
    assert (s["steps"], s["counted_share"], s["alone_share"]) == (1, 0.5, 1.0)


def test_the_study_runs_every_team_per_count_and_refuses_a_model_of_another_count(tmp_path):
    study = run_study(
        ["heuristic", "pretrained/FugitiveEscape-v0.zip"], counts=(1, 2), n_episodes=1, progress=False
    )
    one, two = study["cells"]["1"], study["cells"]["2"]
    assert one["heuristic"]["team"] == two["heuristic"]["team"] == "Heuristic"
    assert "n_evaders=1, but the env has n_evaders=2" in two["pretrained/FugitiveEscape-v0.zip"]["refused"]
    assert len(two["heuristic"]["per_evader_detection_rate"]) == 2
    ep = two["heuristic"]["episodes"][0]
    np.testing.assert_allclose(
        np.mean([e["detection_rate"] for e in ep["per_evader"]]), ep["detection_rate"], rtol=1e-12
    )
    with pytest.raises(ValueError, match="runs on none of the evader counts"):
        run_study(["pretrained/FugitiveEscape-v0.zip"], counts=(2,), n_episodes=1, progress=False)


def test_a_group_pools_its_seeds_models_on_the_same_episodes():
    group = "Bounded=pretrained/FugitiveEscape-v0.zip,pretrained/FugitiveEscape-v0_seed2000.zip"
    study = run_study([group, "pretrained/FugitiveEscape-v0.zip"], counts=(1,), n_episodes=1, progress=False)
    pooled, alone = study["cells"]["1"][group], study["cells"]["1"]["pretrained/FugitiveEscape-v0.zip"]
    assert pooled["team"] == "Bounded" and pooled["summary"]["seeds"] == 2 and len(pooled["episodes"]) == 2
    assert pooled["episodes"][0] == alone["episodes"][0]  # the first seed's model, the same episode
    rates = pooled["summary"]["seed_detection_rates"]
    np.testing.assert_allclose(rates, [e["detection_rate"] for e in pooled["episodes"]])
    np.testing.assert_allclose(pooled["summary"]["seed_detection_rate_mean"], np.mean(rates))


def test_the_command_writes_the_tables_and_the_figure(tmp_path, capsys):
    out = tmp_path / "me"
    cli.main(
        [
            "--teams",
            "heuristic",
            "oracle",
            "--counts",
            "1",
            "2",
            "-n",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    md = out.with_suffix(".md").read_text()
    assert "## 2 evaders" in md and "| Heuristic |" in md and "Reference row Oracle" in md
    assert out.with_suffix(".png").stat().st_size > 10_000
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["counts"] == [1, 2] and set(data["provenance"]) >= {"command", "git_revision", "machine"}
    csv = out.with_suffix(".csv").read_text().splitlines()
    assert sum(line.startswith(("1,", "2,")) for line in csv) == 4


def test_bad_arguments_are_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["--counts", "0", "--out", str(tmp_path / "x")])
    assert "evader counts must be >= 1" in capsys.readouterr().err
