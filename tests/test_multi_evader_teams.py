"""Scripted teams against several evaders: the searchers split by the balanced assignment,
each acting as the one-evader team acts on its evader's view (sb3_pmc.teams.split)."""

from __future__ import annotations

import numpy as np
import pytest

import fugitive_escape
from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import detection_record
from sb3_pmc.common.assignment import group_sizes
from sb3_pmc.evaluation.evaluation import evaluate_teams, filter_guided_team, resolve_team
from sb3_pmc.teams import EvaderSplitTeam, HeuristicTeam, OracleTeam, dict_policy, make_team
from sb3_pmc.teams.split import _evader_seed

FILTER = "pretrained/pmc_heuristic.pt"


def _observations(n_evaders: int, seed: int = 5) -> tuple[FugitiveConfig, np.ndarray]:
    env = fugitive_escape.parallel_env(n_evaders=n_evaders)
    obs, _ = env.reset(seed=seed)
    batch = np.stack([obs[a] for a in env.possible_agents]).astype(np.float64)
    return env.unwrapped.config, batch


def _detected_at(config: FugitiveConfig, obs: np.ndarray, evader: int, xy) -> np.ndarray:
    """``obs`` with the team's latest detection of ``evader`` at cell ``xy`` (now, at rest)."""
    lay = fugitive_escape.ObservationLayout.for_config(config)
    out = obs.copy()
    t = lay.scalar(obs[0], "time") * config.max_timesteps
    record = detection_record(t, np.asarray(xy, float), np.zeros(2))
    out[:, lay.evader_field("last_detection", evader)] = record / lay.record_scale
    out[:, lay.evader_field("time_since_detection", evader)] = 0.0
    return out


def _placed(config: FugitiveConfig, obs: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``obs`` with the searchers at ``cells`` (``(6, 2)``, identity order), every row's own
    position and offsets to the others alike."""
    lay = fugitive_escape.ObservationLayout.for_config(config)
    out = obs.copy()
    for i in range(len(cells)):
        out[i, lay["own_position"]] = cells[i] / config.map_size
        others = np.delete(cells, i, axis=0) - cells[i]
        out[i, lay["other_searchers"]] = (others / config.map_size).reshape(-1)
    return out


def test_one_evader_keeps_the_plain_team():
    assert type(make_team("heuristic", FugitiveConfig())) is HeuristicTeam
    assert type(resolve_team("oracle", FugitiveConfig(), 0)[1]) is OracleTeam


@pytest.mark.parametrize(("n_evaders", "sizes"), [(2, [3, 3]), (3, [2, 2, 2])])
@pytest.mark.parametrize("name", ["heuristic", "eed", "random"])
def test_every_evader_gets_its_share_of_searchers(name, n_evaders, sizes):
    config, obs = _observations(n_evaders)
    team = make_team(name, config, seed=3)
    assert isinstance(team, EvaderSplitTeam) and team.name == f"{name}_split"
    actions, _ = team.predict(obs, episode_start=np.ones(1, bool))
    assert actions.shape == (6, 2) and np.isfinite(actions).all() and (np.abs(actions) <= 1).all()
    np.testing.assert_array_equal(group_sizes(team.last_assignment, n_evaders), [sizes])


def test_searchers_follow_the_nearest_evader_and_act_as_its_one_evader_team():
    config, obs = _observations(2)
    lay = fugitive_escape.ObservationLayout.for_config(config)
    # searchers 0-2 in the south-west, 3-5 in the north-east; evader 0 seen in the
    # north-east, evader 1 in the south-west
    cells = np.array([[400.0, 400.0], [420, 400], [400, 420], [1800, 1800], [1820, 1800], [1800, 1820]])
    obs = _placed(config, obs, cells)
    obs = _detected_at(config, obs, 0, [1810.0, 1810.0])
    obs = _detected_at(config, obs, 1, [410.0, 410.0])
    start = np.ones(1, bool)
    split = make_team("heuristic", config, seed=11)
    actions, _ = split.predict(obs, episode_start=start)
    np.testing.assert_array_equal(split.last_assignment, [[1, 1, 1, 0, 0, 0]])
    one = config.replace(n_evaders=1, evader_starts=())
    for e, rows in ((0, slice(3, 6)), (1, slice(0, 3))):
        alone = HeuristicTeam(one, seed=_evader_seed(11, e))
        ref, _ = alone.predict(lay.single_evader_view(obs, e), episode_start=start)
        np.testing.assert_array_equal(actions[rows], ref[rows])


def test_rows_in_any_order_get_the_same_actions():
    config, obs = _observations(2, seed=8)
    order = np.array([4, 0, 5, 2, 1, 3])
    a, _ = make_team("eed", config, seed=2).predict(obs, episode_start=np.ones(1, bool))
    b, _ = make_team("eed", config, seed=2).predict(obs[order], episode_start=np.ones(1, bool))
    np.testing.assert_array_equal(b, a[order])


def test_highest_prob_splits_by_each_evaders_top_gaussian():
    config, obs = _observations(2)
    team = filter_guided_team(config, 0, filter_checkpoint=FILTER, mode="highest_prob")
    assert isinstance(team, EvaderSplitTeam) and team.filter is team.teams[1].filter
    actions, _ = team.predict(obs, episode_start=np.ones(1, bool))
    targets = team.estimates(obs)  # (1, 2, 2): each evader's top-Gaussian mean
    for e, inner in enumerate(team.teams):
        weights, means, _ = inner.mixture()
        np.testing.assert_array_equal(targets[0, e], means[0, np.argmax(weights[0])])
    np.testing.assert_array_equal(group_sizes(team.last_assignment, 2), [[3, 3]])
    assert np.isfinite(actions).all()


def test_the_oracle_splits_among_the_evaders_still_in_the_game():
    config, obs = _observations(2)
    oracle = resolve_team("oracle", config, 0)[1]
    positions = np.array([[[100.0, 100.0], [2000.0, 2000.0]]])
    oracle.observe_true_state(positions, np.array([[True, True]]))
    oracle.predict(obs, episode_start=np.ones(1, bool))
    np.testing.assert_array_equal(group_sizes(oracle.last_assignment, 2), [[3, 3]])
    oracle.observe_true_state(positions, np.array([[False, True]]))
    oracle.predict(obs)
    np.testing.assert_array_equal(oracle.last_assignment, [[1] * 6])
    with pytest.raises(ValueError, match="true positions for 1 copies"):
        oracle.predict(obs)  # one state per step
    with pytest.raises(ValueError, match=r"shape \(n_copies, 2, 2\)"):
        oracle.observe_true_state(positions[:, :1])
    with pytest.raises(ValueError, match="observation-only"):
        make_team("heuristic", config).observe_true_state(positions)


def test_the_oracle_plays_a_pettingzoo_episode_on_several_evaders():
    env = fugitive_escape.parallel_env(n_evaders=2, max_timesteps=60)
    oracle = resolve_team("oracle", env.unwrapped.config, 0)[1]
    act = dict_policy(oracle, env.possible_agents)
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        obs, *_ = env.step(act(obs, env))
    assert group_sizes(oracle.last_assignment, 2).tolist() == [[3, 3]]


def test_every_scripted_team_evaluates_on_two_evaders():
    rows = evaluate_teams(
        ["heuristic", f"highest-prob:{FILTER}", "oracle"],
        n_episodes=1,
        seed=200000,
        env_kwargs={"n_evaders": 2},
        progress=False,
    )
    assert [r["team"] for r in rows] == ["Heuristic", "PMC(Heu)+Highest-Prob", rows[2]["team"]]
    for r in rows:
        assert 0.0 <= r["summary"]["detection_rate_mean"] <= 1.0


def test_the_split_straight_rule_is_the_residual_actors_prior_on_two_evaders():
    """What the residual actors of several evaders add to (the extractor's prior action) is
    the scripted split rule heading straight for its evader's top Gaussian, step by step."""
    import torch

    from sb3_pmc.features.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.zoo.experiment import agent_max_speeds

    env = fugitive_escape.parallel_env(n_evaders=2)
    config = env.unwrapped.config
    layout = fugitive_escape.ObservationLayout.for_config(config)
    fx = FilterFeaturesExtractor(
        env.observation_space(env.possible_agents[0]),
        **observation_variant_kwargs(
            "filter", layout, FILTER, prior_action="top_gaussian",
            agent_speeds=agent_max_speeds({"n_evaders": 2}, env.possible_agents),
        ),
    )  # fmt: skip
    label, straight = resolve_team(f"highest-prob-straight:{FILTER}", config, 0)
    assert label == "PMC(Heu)+Highest-Prob+Straight" and isinstance(straight, EvaderSplitTeam)
    obs, _ = env.reset(seed=4)
    for t in range(80):
        rows = np.stack([obs[a] for a in env.possible_agents])
        actions, _ = straight.predict(rows, episode_start=np.array([t == 0]))
        with torch.no_grad():
            prior = fx.prior_actions(fx(torch.as_tensor(rows))).numpy()
        # the same split; the extractor rebuilds each row's positions from float32 offsets
        np.testing.assert_allclose(actions, prior, atol=1e-4)
        obs, *_ = env.step(dict(zip(env.possible_agents, actions, strict=True)))
