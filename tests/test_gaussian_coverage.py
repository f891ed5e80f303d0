"""Issue 23 item 6's measurement (``python -m sb3_pmc.gaussian_coverage``) and the scripted
variants of PMC+Highest-Prob (spread over the top Gaussians, slow approach)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import fugitive_escape
from sb3_pmc import gaussian_coverage as command
from sb3_pmc.evaluation.evaluation import filter_guided_team, resolve_team
from sb3_pmc.filters import PMCFilter
from sb3_pmc.paper import gaussian_coverage as gc
from sb3_pmc.teams import FilterGuidedTeam

CONFIG = fugitive_escape.FugitiveConfig()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("f") / "pmc.pt"
    PMCFilter(fugitive_escape.ObservationLayout.for_config(CONFIG)).save(
        path, dataset={"policy": "heuristic"}
    )
    return str(path)


def first_obs(seed: int = 0) -> np.ndarray:
    env = fugitive_escape.parallel_env()
    obs, _ = env.reset(seed=seed)
    return np.stack([obs[a] for a in env.possible_agents])


# -- near / far ----------------------------------------------------------------------------
def test_near_definitions_and_categories_on_a_constructed_case():
    # 4 steps, 3 Gaussians; weights put Gaussian 2 (index 1) first in step 3
    means = np.array([[[0, 0], [100, 0], [0, 100]]] * 4, dtype=float)
    sigmas = np.full((4, 3, 2), 10.0)
    sigmas[2, 2] = [60.0, 60.0]  # a wide third Gaussian in step 2
    weights = np.array([[0.6, 0.3, 0.1], [0.6, 0.3, 0.1], [0.6, 0.3, 0.1], [0.3, 0.6, 0.1]])
    evader = np.array([[5, 0], [95, 0], [0, 10], [5, 0]], dtype=float)
    radius = np.full((4, 3), 20.0)
    near_r = gc.near_within(evader, means, radius)
    np.testing.assert_array_equal(
        near_r,
        [[True, False, False], [False, True, False], [True, False, False], [True, False, False]],
    )
    # 2 sigma = 20 cells, the wide one 120: (0, 10) is 90 from (0, 100), within 2 x 60
    near_s = gc.near_sigma(evader, means, sigmas)
    np.testing.assert_array_equal(
        near_s,
        [[True, False, False], [False, True, False], [True, False, True], [True, False, False]],
    )
    # step 3: Gaussian 1 is index 1 (heaviest), the evader is near index 0 = Gaussian 2
    np.testing.assert_array_equal(gc.categorise(near_r, weights), [0, 1, 0, 1])
    np.testing.assert_array_equal(gc.categorise(np.zeros((2, 3), bool), weights[:2]), [2, 2])
    # only the top 3 count: near the 4th heaviest is near none
    w4 = np.array([[0.4, 0.3, 0.2, 0.1]])
    np.testing.assert_array_equal(gc.categorise(np.array([[False, False, False, True]]), w4), [2])


def test_r100_at_the_mean_follows_the_env_detection_formula():
    vis = np.full((CONFIG.map_size, CONFIG.map_size), 0.5)
    vis[10, 20] = 1.0
    means = np.array([[[10.2, 19.8], [500.0, 500.0]]])
    r = gc.mean_r100(CONFIG, vis, means, np.array([10.0]))
    k, f = CONFIG.search_party_detection_k, CONFIG.detection_factor
    np.testing.assert_allclose(r, [[f * 1.0 * k * 10 + 1, f * 0.5 * k * 10 + 1]])


def test_age_buckets():
    age = np.array([0, 1, 20, 21, 100, 101, 5000, np.inf])
    np.testing.assert_array_equal(
        gc.age_bucket(age), ["0", "1-20", "1-20", "21-100", "21-100", ">100", ">100", "none yet"]
    )
    with pytest.raises(ValueError, match="ages in no bucket"):
        gc.age_bucket(np.array([0.5]))


def test_episode_kind_names_table3_episodes():
    assert gc.episode_kind(200_000, 50) == "validation"
    assert gc.episode_kind(99_990, 11) == "Table 3's evaluation"
    assert gc.episode_kind(100_049, 1) == "Table 3's evaluation"
    assert (gc.episode_kind(100_050, 5), gc.episode_kind(0, 10)) == ("other", "other")


def test_paired_differences():
    p = gc.paired([0.5, 0.5, 0.8], [0.6, 0.5, 0.7])
    assert (p["wins"], p["ties"], p["losses"]) == (1, 1, 1)
    np.testing.assert_allclose([p["mean"], p["std"]], [0.0, np.std([0.1, 0.0, -0.1])], atol=1e-12)


def test_the_recorder_sees_every_step_of_every_recorded_episode(checkpoint):
    # batch 2 over 3 episodes: a second batch, and copies ending at different steps
    cov = gc.measure(f"highest-prob:{checkpoint}", checkpoint, n_episodes=3, seed=200_000, batch=2)
    lengths = [e["length"] for e in cov["episodes"]]
    assert cov["steps"] == sum(lengths)
    detected = sum(round(e["detection_rate"] * e["length"]) for e in cov["episodes"])
    assert round(cov["buckets"][-1]["detected"] * cov["steps"]) == detected
    assert [b["bucket"] for b in cov["buckets"]] == ["0", "1-20", "21-100", ">100", "none yet", "all"]
    assert sum(b["steps"] for b in cov["buckets"][:-1]) == cov["steps"]
    assert cov["buckets"][-1]["episodes"] == 3 and detected < cov["steps"]  # some misses
    assert sum(b["share_of_misses"] for b in cov["buckets"][:-1]) == pytest.approx(1.0)
    assert cov["buckets"][-1]["share_of_misses"] == 1.0
    for d in gc.NEAR_DEFINITIONS:
        shares = [cov["buckets"][-1][d][k]["share"] for k in gc.CATEGORIES]
        assert sum(shares) == pytest.approx(1.0)


# -- the variants' actions -------------------------------------------------------------------
WEIGHTS = np.array([0.5, 0.3, 0.2, 0, 0, 0, 0, 0])
MEANS = np.zeros((8, 2))
MEANS[:3] = [[1300, 1300], [400, 1900], [2300, 1700]]
SIGMAS = np.full((8, 2), 50.0)


def _fixed(team: FilterGuidedTeam, weights=WEIGHTS, means=MEANS) -> FilterGuidedTeam:
    team.mixture = lambda: (weights[None], means[None], SIGMAS[None])  # a fixed filter output
    return team


def test_spread_assigns_helicopter_and_nearest_parties_to_the_heaviest(checkpoint):
    obs = first_obs()  # parties at (182, 40) (425, 1974) (1576, 2216) (1222, 1472) (2356, 1771)
    pos = filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint).layout.get(obs, "own_position")
    pos = pos * CONFIG.map_size
    ids = np.arange(6)
    team3 = filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, spread_k=3)
    # heli + parties 3, 2 (nearest to G1) -> G1; of 0, 1, 4: 1.8 / 1.2 -> 2 to G2 (1, 0), 1 to G3 (4)
    np.testing.assert_array_equal(team3._spread(WEIGHTS, MEANS, pos, ids), [1, 1, 0, 0, 2, 0])
    team2 = filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, spread_k=2)
    np.testing.assert_array_equal(team2._spread(WEIGHTS, MEANS, pos, ids), [1, 1, 0, 0, 1, 0])
    light = filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, spread_k=3, spread_min_weight=0.25)
    np.testing.assert_array_equal(light._spread(WEIGHTS, MEANS, pos, ids), [1, 1, 0, 0, 1, 0])
    alone = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(team3._spread(alone, MEANS, pos, ids), [0] * 6)

    # the actions: each searcher as the rule drives it to its own Gaussian
    actions, _ = _fixed(team3).predict(obs, episode_start=np.ones(1, bool))
    expected = np.empty((6, 2), np.float32)
    for k, rows in ((0, [2, 3, 5]), (1, [0, 1]), (2, [4])):
        w = np.zeros(8)
        w[k] = 1.0
        rule = _fixed(filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint), weights=w)
        expected[rows] = rule.predict(obs, episode_start=np.ones(1, bool))[0][rows]
    np.testing.assert_array_equal(actions, expected)


def test_slow_caps_the_speed_of_searchers_near_their_target(checkpoint):
    obs = first_obs()
    means = MEANS.copy()
    means[0] = [1222 + 30, 1472 + 40]  # 50 cells from party 3; the others farther than 150
    rule, _ = _fixed(filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint), means=means).predict(
        obs, episode_start=np.ones(1, bool)
    )
    slow_team = filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, slow_radius=150, slow_speed=10)
    slow, _ = _fixed(slow_team, means=means).predict(obs, episode_start=np.ones(1, bool))
    expected = rule.copy()
    expected[3] = [0.3, 0.4]  # 10 of its 20 cells a step, straight at the target
    np.testing.assert_allclose(rule[3], [0.6, 0.8], atol=1e-6)
    np.testing.assert_allclose(slow, expected, atol=1e-6)


def test_straight_drives_as_the_extractors_prior_action_and_the_rule_detours(checkpoint):
    from sb3_pmc.features.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.zoo.experiment import agent_max_speeds

    env = fugitive_escape.parallel_env()
    layout = fugitive_escape.ObservationLayout.for_config(CONFIG)
    fx = FilterFeaturesExtractor(
        env.observation_space(env.possible_agents[0]),
        **observation_variant_kwargs(
            "filter", layout, checkpoint, prior_action="top_gaussian",
            agent_speeds=agent_max_speeds({}, env.possible_agents),
        ),
    )  # fmt: skip
    label, straight = resolve_team(f"highest-prob-straight:{checkpoint}", CONFIG, 0)
    assert label == "PMC(Heu)+Highest-Prob+Straight" and straight.straight
    obs, _ = env.reset(seed=3)
    for t in range(120):  # the straight team drives an episode, acting as the prior does
        rows = np.stack([obs[a] for a in env.possible_agents])
        actions, _ = straight.predict(rows, episode_start=np.array([t == 0]))
        with torch.no_grad():
            prior = fx.prior_actions(fx(torch.as_tensor(rows))).numpy()
        np.testing.assert_allclose(actions, prior, atol=1e-5)
        obs, *_ = env.step(dict(zip(env.possible_agents, actions, strict=True)))
    # the top Gaussian behind the mountain at (1600, 1800) from party 2 at (1576, 2216)
    means = MEANS.copy()
    means[0] = [1600, 1500]
    start = np.ones(1, bool)
    rule = _fixed(filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint), means=means)
    line = _fixed(filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, straight=True), means=means)
    rule_actions, line_actions = rule.predict(first_obs(), start)[0], line.predict(first_obs(), start)[0]
    np.testing.assert_allclose(line_actions[2], [24 / 716.4, -716 / 716.4], atol=1e-3)  # straight at it
    assert abs(rule_actions[2, 0] - line_actions[2, 0]) > 0.2  # the rule heads for a corner of the mountain
    np.testing.assert_allclose(np.delete(rule_actions, 2, 0), np.delete(line_actions, 2, 0), atol=1e-6)


def test_variant_specs_and_bad_options(checkpoint):
    label, team = resolve_team(f"highest-prob-spread:{checkpoint}", CONFIG, 0)
    assert label == "PMC(Heu)+Highest-Prob+Spread(3)"
    assert (team.mode, team.spread_k, team.slow_radius) == ("highest_prob", 3, 0.0)
    label, team = resolve_team(f"highest-prob-spread2:{checkpoint}", CONFIG, 0)
    assert (label, team.spread_k) == ("PMC(Heu)+Highest-Prob+Spread(2)", 2)
    label, team = resolve_team(f"highest-prob-slow:{checkpoint}", CONFIG, 0)
    assert label == "PMC(Heu)+Highest-Prob+Slow(150c,20)"
    assert (team.spread_k, team.slow_radius, team.slow_speed) == (1, 150.0, 20.0)
    with pytest.raises(ValueError, match="takes a filter checkpoint"):
        resolve_team("highest-prob-slow:model.zip", CONFIG, 0)
    with pytest.raises(ValueError, match="spread_k must be >= 1"):
        filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, spread_k=0)
    with pytest.raises(ValueError, match="spread_k applies to mode 'highest_prob'"):
        filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, mode="search", spread_k=2)
    with pytest.raises(ValueError, match="slow_speed > 0"):
        filter_guided_team(CONFIG, 0, filter_checkpoint=checkpoint, slow_radius=10, slow_speed=0)


# -- the command -----------------------------------------------------------------------------
def test_the_command_writes_its_files(checkpoint, tmp_path, capsys):
    out = tmp_path / "cov"
    command.main([
        "--team", f"highest-prob:{checkpoint}", "--filter", checkpoint, "--episodes", "2", "--batch", "2",
        "--compare", f"highest-prob-spread:{checkpoint}", "--out", str(out),
    ])  # fmt: skip
    assert sorted(p.name for p in out.iterdir()) == ["gaussian_coverage.json", "gaussian_coverage.md"]
    data = json.loads((out / "gaussian_coverage.json").read_text())
    assert {"command", "git_revision", "machine", "date_utc"} <= set(data["provenance"])
    assert (data["n_episodes"], data["seed"]) == (2, 200_000)
    assert [r["team"] for r in data["comparison"]] == [
        "PMC(Heu)+Highest-Prob",
        "PMC(Heu)+Highest-Prob+Spread(3)",
    ]
    base = [e["detection_rate"] for e in data["coverage"]["episodes"]]
    assert data["comparison"][0]["per_episode"] == base
    diff = np.array(data["comparison"][1]["per_episode"]) - np.array(base)
    assert data["comparison"][1]["paired"]["mean"] == pytest.approx(diff.mean())
    md = (out / "gaussian_coverage.md").read_text()
    assert "2 validation episodes from seed 200000" in md
    assert "## Near = range" in md and "## Near = 2sigma" in md and "paired difference" in md
    assert f"wrote {out / 'gaussian_coverage.md'}" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--episodes", "0"], "--episodes and --batch must be >= 1"),
        (["--team", "genius"], "unknown team 'genius'"),
        (["--filter", "missing.pt"], "--filter: no filter checkpoint at missing.pt"),
    ],
)
def test_bad_input_is_one_line(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        command.main([*argv, "--out", str(tmp_path / "o")])
    assert err.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert message in lines[-1] and not any("Traceback" in x for x in lines)
    assert not (tmp_path / "o").exists()
