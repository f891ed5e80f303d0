"""Filter-guided search teams (the paper's PMC+Highest-Prob and PMC+Search ablations)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fugitive_escape
from sb3_pmc.common import evaluation as evaluate
from sb3_pmc.filters import PMCFilter
from sb3_pmc.teams import FilterGuidedTeam


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("f") / "pmc.pt"
    layout = fugitive_escape.ObservationLayout.for_config(fugitive_escape.FugitiveConfig())
    PMCFilter(layout).save(path, dataset={"policy": "heuristic"})
    return str(path)


def first_obs(seed: int = 0) -> np.ndarray:
    env = fugitive_escape.parallel_env()
    obs, _ = env.reset(seed=seed)
    return np.stack([obs[a] for a in env.possible_agents])


def test_highest_prob_sends_everyone_to_the_heaviest_mean(checkpoint):
    config = fugitive_escape.FugitiveConfig()
    team = evaluate.filter_guided_team(config, 0, filter_checkpoint=checkpoint, mode="highest_prob")
    obs = first_obs()
    actions, _ = team.predict(obs, episode_start=np.ones(1, bool))
    weights, means, _ = team.mixture()
    target = means[0, int(np.argmax(weights[0]))]
    pos = team.layout.get(obs, "own_position") * config.map_size
    direction = (target - pos) / np.linalg.norm(target - pos, axis=1, keepdims=True)
    got = actions / np.linalg.norm(actions, axis=1, keepdims=True)
    far = np.linalg.norm(target - pos, axis=1) > 200  # no mountain detour for these
    np.testing.assert_allclose(got[far], direction[far], atol=0.05)
    assert np.abs(actions).max() <= 1.0


def test_search_splits_searchers_by_weight_nearest_first(checkpoint):
    team = evaluate.filter_guided_team(
        fugitive_escape.FugitiveConfig(), 0, filter_checkpoint=checkpoint, mode="search"
    )
    weights = np.array([0.5, 0.34, 0.16, 0, 0, 0, 0, 0])
    means = np.zeros((8, 2))
    means[0], means[1], means[2] = [0, 0], [1000, 0], [0, 1000]
    positions = np.array([[10, 0], [990, 0], [20, 0], [0, 990], [30, 0], [1010, 0]], dtype=float)
    k_of = team._split(weights, means, positions)
    np.testing.assert_array_equal(k_of, [0, 1, 0, 2, 0, 1])  # 3 / 2 / 1 searchers, the nearest ones


def test_filter_guided_rows_on_the_evaluation_table(checkpoint):
    rows = evaluate.evaluate_teams(
        [f"highest-prob:{checkpoint}", f"filter-search:{checkpoint}"],
        2,
        progress=False,
    )
    assert [r["team"] for r in rows] == ["PMC(Heu)+Highest-Prob", "PMC(Heu)+Search"]
    assert all(r["summary"]["episodes"] == 2 for r in rows)
    # the episodes of this (untrained, seeded) filter, stored: (detection rate, closest
    # distance, reward, length); both episodes end at a hideout
    stored = {
        "PMC(Heu)+Highest-Prob": [(0.0, 0.8585482740173127, -2.756630766959137, 146),
                                  (0.0, 0.6171455402932193, -2.416936140949353, 118)],
        "PMC(Heu)+Search": [(0.0, 0.4758069648140162, -1.9872743431118656, 146),
                            (0.0, 0.3114719191121421, -1.4835101550441903, 118)],
    }  # fmt: skip
    for r in rows:
        eps = r["episodes"]
        assert [(e["length"], e["reached_hideout"]) for e in eps] == [(s[3], True) for s in stored[r["team"]]]
        got = [(e["detection_rate"], e["closest_distance"], e["reward"]) for e in eps]
        np.testing.assert_allclose(
            got, [s[:3] for s in stored[r["team"]]], rtol=1e-9, atol=0, err_msg=r["team"]
        )


def test_shipped_filter_reproduces_the_committed_table3_rows():
    """The committed Table 3's PMC(Heu)+Highest-Prob and +Search rows used the shipped
    filter (same sha256): their first 2 episodes rerun bit for bit (~4 s)."""
    import json
    import pathlib

    root = pathlib.Path(__file__).parents[1]
    table = {r["team"]: r for r in json.loads((root / "results" / "table3.json").read_text())["rows"]}
    shipped = root / "pretrained" / "pmc_heuristic.pt"
    rows = evaluate.evaluate_teams([f"highest-prob:{shipped}", f"filter-search:{shipped}"], 2, progress=False)
    for r in rows:
        assert r["episodes"] == table[r["team"]]["episodes"][:2], r["team"]


def test_bad_filter_team_specs():
    config = fugitive_escape.FugitiveConfig()
    with pytest.raises(ValueError, match="filter_checkpoint"):
        FilterGuidedTeam(config, 0)
    with pytest.raises(ValueError, match="unknown team"):
        evaluate.resolve_team("nearest-prob:x.pt", config, 0)
