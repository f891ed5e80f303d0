"""Scripted search teams: interception geometry, tracking, mountain detours, EED's adaptive
radius, the SB3 ``predict`` contract (batches, episode starts, bounds, determinism) and a
short calibration smoke test against the random team."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

import fugitive_escape
from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import BASE_FIELDS, DETECTION_FIELDS, ObservationBuilder
from fugitive_escape.terrain import mountain_mask
from sb3_pmc.teams import (
    TEAM_NAMES,
    EEDTeam,
    HeuristicTeam,
    RandomTeam,
    ScriptedTeam,
    config_of,
    intercept_point,
    make_team,
)
from sb3_pmc.teams.heuristic import MODE_FIRST, MODE_TRACK

CONFIG = FugitiveConfig()
N = CONFIG.n_searchers
V_MAX = np.array([CONFIG.search_party_speed] * CONFIG.n_search_parties + [CONFIG.helicopter_speed])
START = np.array([2200.0, 2200.0])
KNOWN = np.array([[323.0, 1623.0]])
MOUNTAIN = mountain_mask(CONFIG)


def rotation(theta: float) -> np.ndarray:
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


def build_obs(t, positions, last=None, previous=None, detected=None) -> np.ndarray:
    """One copy's ``(N, D)`` observation, filled by name through the env's own builder."""
    team = ScriptedTeam(CONFIG)
    builder = ObservationBuilder(team.layout)
    fields = builder.detection_fields(t, START, last, previous)
    detected = np.zeros(N, dtype=bool) if detected is None else detected
    return builder.build(t, np.asarray(positions, dtype=np.float64), KNOWN, detected, fields)


def move(pos: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, int]:
    """The env's kinematics: norm-1 scaling, rounding, map clip, mountains slide or stop.

    :return: new positions and how many moves hit a mountain.
    """
    a = np.clip(actions.astype(np.float64), -1, 1)
    a = a / np.maximum(np.linalg.norm(a, axis=1), 1.0)[:, None]
    new = np.clip(np.rint(pos + a * V_MAX[:, None]), 0, CONFIG.map_size - 1)
    hits = 0
    for i in range(len(new)):
        if MOUNTAIN[int(new[i, 0]), int(new[i, 1])]:
            hits += 1
            new[i] = pos[i]
    return new, hits


def track(team, pos, evader, velocity, steps, t0=10):
    """Run a team on a copy whose evader moves at constant velocity and is detected every
    step; return the searcher-evader distances after each step and the mountain hits."""
    dists, hits = [], 0
    previous = None
    for k in range(steps):
        t = t0 + k
        last = np.array([t, *evader, *velocity])
        actions, _ = team.predict(build_obs(t, pos, last, previous))
        assert actions.shape == (N, 2) and actions.dtype == np.float32
        pos, h = move(pos, actions)
        hits += h
        previous, evader = last, evader + velocity
        dists.append(np.linalg.norm(pos - evader, axis=1))
    return np.array(dists), hits


# -- interception geometry --------------------------------------------------------------
HEADINGS = [0.0, np.pi / 2, -np.pi / 2, np.pi, -np.pi, np.pi / 4, np.pi / 2 + 1e-12, -np.pi + 1e-12]


@pytest.mark.parametrize("theta", HEADINGS)
def test_intercept_is_the_foot_of_the_perpendicular_ahead(theta):
    r = rotation(theta)
    p = np.array([1000.0, 1000.0])
    v = r @ [15.0, 0.0]
    searcher = p + r @ [300.0, 200.0]  # 300 ahead, 200 aside: reaches the line first
    np.testing.assert_allclose(intercept_point(searcher, p, v, 20.0), p + r @ [300.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("theta", HEADINGS)
@pytest.mark.parametrize("offset", [(-100.0, 50.0), (0.0, 400.0), (20.0, 300.0)])
def test_intercept_behind_or_late_meets_the_evader(theta, offset):
    r = rotation(theta)
    p, v = np.array([1200.0, 1100.0]), r @ [15.0, 0.0]
    searcher = p + r @ offset
    point = intercept_point(searcher, p, v, 20.0)
    tau = np.linalg.norm(point - p) / 15.0
    # on the evader's line, ahead of it, and the searcher needs exactly as long to get there
    np.testing.assert_allclose(point, p + v * tau, atol=1e-6)
    assert tau > 0
    np.testing.assert_allclose(np.linalg.norm(point - searcher) / 20.0, tau, rtol=1e-9)


@pytest.mark.parametrize("theta", HEADINGS)
def test_intercept_with_a_slower_searcher(theta):
    r = rotation(theta)
    p, v = np.array([900.0, 1300.0]), r @ [15.0, 0.0]
    # ahead and close to the line: it waits at the foot
    reachable = intercept_point(p + r @ [300.0, 50.0], p, v, 10.0)
    np.testing.assert_allclose(reachable, p + r @ [300.0, 0.0], atol=1e-9)
    # too far aside or behind: no meeting point, it follows the evader's next position
    for offset in ([100.0, 300.0], [-200.0, 0.0], [-50.0, -80.0]):
        np.testing.assert_allclose(intercept_point(p + r @ offset, p, v, 10.0), p + v, atol=1e-9)


def test_intercept_special_cases():
    p = np.array([500.0, 600.0])
    # stationary evader: go to it
    np.testing.assert_allclose(intercept_point([800.0, 100.0], p, [0.0, 0.0], 20.0), p)
    # equal speeds, head-on on the line: meet half way
    np.testing.assert_allclose(intercept_point([600.0, 600.0], p, [15.0, 0.0], 15.0), [550.0, 600.0])
    # equal speeds from behind: cannot catch up, follow
    np.testing.assert_allclose(intercept_point([400.0, 600.0], p, [15.0, 0.0], 15.0), [515.0, 600.0])
    # broadcasting over a batch of searchers gives the row-wise answers
    s = np.array([[1300.0, 1200.0], [400.0, 600.0]])
    batch = intercept_point(s, p, [15.0, 0.0], np.array([20.0, 15.0]))
    rows = [intercept_point(s[i], p, [15.0, 0.0], [20.0, 15.0][i]) for i in range(2)]
    np.testing.assert_allclose(batch, np.stack(rows))


def test_intercept_target_near_the_map_edge_is_clipped_inside():
    team = HeuristicTeam(CONFIG, seed=0)
    pos = np.tile([300.0, 300.0], (N, 1))
    pos[0] = [2000.0, 1050.0]
    evader, velocity = np.array([2380.0, 1000.0]), np.array([15.0, 0.0])
    raw = intercept_point(pos[0], evader + velocity, velocity, 20.0)
    assert raw[0] > CONFIG.map_size  # the meeting point lies beyond the east edge
    first = np.array([5, *evader, *velocity])
    team.predict(build_obs(5, pos, first))
    evader = evader + velocity
    actions, _ = team.predict(build_obs(6, pos, np.array([6, *evader, *velocity]), first))
    assert team.mode[0, 0] == MODE_TRACK
    assert (team.target >= 0).all() and (team.target <= CONFIG.map_size - 1).all()
    np.testing.assert_allclose(team.target[0, 0], [CONFIG.map_size - 1, evader[1]], atol=1e-6)
    assert actions[0, 0] > 0.99  # heads east, toward the clipped point


# -- tracking ----------------------------------------------------------------------------
def test_heuristic_reaches_a_stationary_evader():
    team = HeuristicTeam(CONFIG, seed=0)
    evader = np.array([1000.0, 700.0])
    pos = evader + np.array([[300, 0], [-250, 100], [0, -280], [150, 150], [-90, -60], [900, 800]], float)
    dists, hits = track(team, pos, evader, np.zeros(2), steps=30)
    assert hits == 0
    assert (dists[-10:] < 1.0).all()  # on the evader, and stays there
    # every searcher closes in at full speed until it is there
    closing = np.diff(np.vstack([np.linalg.norm(pos - evader, axis=1), dists]), axis=0)
    far = np.vstack([np.linalg.norm(pos - evader, axis=1), dists])[:-1] > V_MAX
    np.testing.assert_allclose(closing[far], -np.broadcast_to(V_MAX, far.shape)[far], atol=1.0)


@pytest.mark.parametrize("theta", [0.0, np.pi / 2, -np.pi / 2, np.pi, 3 * np.pi / 4])
def test_heuristic_catches_and_keeps_pace_with_a_straight_moving_evader(theta):
    team = HeuristicTeam(CONFIG, seed=1)
    r = rotation(theta)
    evader = np.array([1000.0, 1000.0])
    velocity = r @ [15.0, 0.0]
    offsets = [[-120, 40], [60, -150], [200, 100], [-40, -90], [0, 180], [-600, 300]]
    pos = np.rint(evader + np.array([r @ o for o in offsets]))
    dists, hits = track(team, pos, evader, velocity, steps=50)
    assert hits == 0
    assert (dists[-15:] < 2.0).all(), dists[-1]


def test_heuristic_detours_around_the_mountain():
    team = HeuristicTeam(CONFIG, seed=0)
    cx, cy = CONFIG.mountain_centers[0]
    evader = np.array([cx + 160.0, cy])  # east of the mountain, stationary
    pos = np.tile(evader + np.array([0.0, -400.0]), (N, 1))
    pos[0] = [cx - 160.0, cy]  # west of it: the straight line crosses both arms
    pos[1] = [cx + 80.0, cy + 80.0]  # in the north-east notch, the way out is the notch corner
    pos[2] = [cx - 60.0, cy - 150.0]  # below the south arm's west side
    dists, hits = track(team, pos, evader, np.zeros(2), steps=40)
    assert hits == 0  # never steered into the mountain
    assert (dists[-5:, :3] < 1.0).all()


# -- EED ---------------------------------------------------------------------------------
def test_eed_radius_grows_while_nobody_detects_and_shrinks_while_tracking():
    team = EEDTeam(CONFIG, seed=0)
    rng = np.random.default_rng(0)
    pos = rng.uniform(500, 1400, (N, 2))
    start_record = np.array([0.0, *START, 0.0, 0.0])
    radii = []
    for t in range(60):  # only the start camera's detection at t = 0
        team.predict(np.concatenate([build_obs(t, pos, start_record)] * 2))
        radii.append(team.repulsion_radius.copy())
    radii = np.array(radii)
    assert (np.diff(radii, axis=0) >= 0).all() and (radii[-1] > radii[1]).all()
    assert radii[-1, 0] == pytest.approx(team.radius_max)
    detected = np.zeros(N, dtype=bool)
    detected[0] = True
    previous = None
    for t in range(60, 80):  # copy 0 tracks the evader, copy 1 still sees nothing
        record = np.array([t, 1000.0 + t, 900.0, 1.0, 0.0])
        tracked = build_obs(t, pos, record, previous, detected)
        team.predict(np.concatenate([tracked, build_obs(t, pos, start_record)]))
        previous = record
        radii = np.vstack([radii, team.repulsion_radius])
    assert (np.diff(radii[60:, 0]) <= 0).all() and radii[-1, 0] == pytest.approx(team.radius_min)
    assert radii[-1, 1] == pytest.approx(team.radius_max)


def test_eed_tracks_a_detected_evader():
    team = EEDTeam(CONFIG, seed=0)
    evader = np.array([800.0, 900.0])
    pos = evader + np.array([[200, 0], [-150, 100], [0, -220], [120, 120], [-60, -60], [700, 500]], float)
    dists, hits = track(team, pos, evader, np.array([10.0, 5.0]), steps=60)
    assert hits == 0
    # the swarm stays on the evader: the closest searcher within ~10 cells, the parties
    # within detection range, the helicopter (its fast, noisy PSO steps) a bit wider
    assert np.median(dists[-20:].min(axis=1)) < 10.0
    assert np.median(dists[-20:, :-1], axis=0).max() < 30.0
    assert np.median(dists[-20:, -1]) < 80.0


# -- the predict contract ----------------------------------------------------------------
@pytest.mark.parametrize("cls", [RandomTeam, HeuristicTeam, EEDTeam])
def test_predict_sees_observations_only(cls):
    params = list(inspect.signature(cls(CONFIG).predict).parameters)
    assert params == ["observation", "state", "episode_start", "deterministic"]
    # the layout the teams read carries no true evader position, only the team's detections
    assert tuple(cls(CONFIG).layout.fields) == BASE_FIELDS + DETECTION_FIELDS


def rollout_obs(env, seed: int, steps: int, team) -> list[np.ndarray]:
    """Observations of one episode (``(N, D)`` each) with ``team`` choosing the actions."""
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        o = np.stack([obs[a] for a in env.possible_agents])
        out.append(o)
        actions, _ = team.predict(o)
        obs, _, term, trunc, _ = env.step({a: actions[i] for i, a in enumerate(env.possible_agents)})
        if any(term.values()) or any(trunc.values()):
            break
    return out


def test_team_reads_the_env_grounding_schedule_from_the_observed_time():
    env = fugitive_escape.parallel_env(helicopter_flight_steps=20, helicopter_recharge_steps=6)
    team = HeuristicTeam(config_of(env), seed=0)
    obs, _ = env.reset(seed=1)
    ids = np.arange(N)[None]
    seen = []
    for _ in range(60):
        o = np.stack([obs[a] for a in env.possible_agents])
        grounded = team.grounded(team.decode(o[None].astype(np.float64)).t, ids)[0]
        np.testing.assert_array_equal(grounded, env.world.grounded())
        seen.append(grounded.any())
        actions, _ = team.predict(o)
        obs, *_ = env.step({a: actions[i] for i, a in enumerate(env.possible_agents)})
    assert any(seen) and not all(seen)


@pytest.mark.parametrize("name", TEAM_NAMES)
def test_same_observations_and_seed_give_the_same_actions(env, name):
    stream = rollout_obs(env, 3, 60, make_team(name, env, seed=5))
    a = [make_team(name, env, seed=5) for _ in range(2)]
    other = make_team(name, env, seed=6)
    acts = [np.stack([t.predict(o)[0] for o in stream]) for t in (*a, other)]
    np.testing.assert_array_equal(acts[0], acts[1])
    if name != "heuristic":  # the heuristic only draws at starts and restarts
        assert not np.array_equal(acts[0], acts[2])


@pytest.mark.parametrize("name", TEAM_NAMES)
def test_batch_equals_per_copy_predicts(name):
    envs = [fugitive_escape.parallel_env() for _ in range(3)]
    obs = [e.reset(seed=s)[0] for e, s in zip(envs, (11, 12, 13), strict=True)]
    batch, single, mixed, permuted = (make_team(name, CONFIG, seed=7) for _ in range(4))
    perm = np.array([3, 0, 5, 1, 4, 2])
    agents = envs[0].possible_agents
    for _ in range(70):
        o = [np.stack([ob[a] for a in agents]) for ob in obs]
        both, _ = batch.predict(np.concatenate([o[0], o[1]]))
        np.testing.assert_array_equal(both[:N], single.predict(o[0])[0])  # copy 0 alone
        mix, _ = mixed.predict(np.concatenate([o[2], o[1]]))  # another episode in copy 0
        np.testing.assert_array_equal(both[N:], mix[N:])  # copy 1 does not depend on it
        # rows in another order: each row's identity one-hot says who it is
        np.testing.assert_array_equal(permuted.predict(o[0][perm])[0], both[:N][perm])
        steps = [both[:N], both[N:], mix[:N]]
        for i, (e, act) in enumerate(zip(envs, steps, strict=True)):
            obs[i] = e.step({a: act[j] for j, a in enumerate(agents)})[0]


def test_episode_start_resets_only_that_copy():
    rng = np.random.default_rng(2)
    pos = rng.uniform(200, 1200, (N, 2))
    teams = [HeuristicTeam(CONFIG, seed=3), HeuristicTeam(CONFIG, seed=3)]
    eeds = [EEDTeam(CONFIG, seed=3), EEDTeam(CONFIG, seed=3)]
    previous = None
    for t in range(1, 15):  # both copies see detections every step
        record = np.array([t, 900.0 + 10 * t, 800.0, 10.0, 0.0])
        obs = np.concatenate([build_obs(t, pos, record, previous)] * 2)
        for team in (*teams, *eeds):
            team.predict(obs)
        previous = record
    t = 15
    record = np.array([t, 1050.0, 800.0, 10.0, 0.0])
    obs = np.concatenate([build_obs(t, pos, record, previous)] * 2)
    per_row = np.repeat([False, True], N)  # SB3 VecEnvs give one flag per row
    flags = [None, np.array([False, True])]
    out = [team.predict(obs, episode_start=f)[0] for team, f in zip(teams, flags, strict=True)]
    np.testing.assert_array_equal(out[0][:N], out[1][:N])  # copy 0 untouched
    assert teams[0].n_detections.tolist() == [15, 15]
    assert teams[1].n_detections.tolist() == [15, 1]  # copy 1 forgot its history
    assert teams[1].mode[0].tolist() == [MODE_TRACK] * N
    assert teams[1].mode[1].tolist() == [MODE_FIRST] * N  # its "first" detection again
    radius = [eed.predict(obs, episode_start=f)[0] for eed, f in zip(eeds, [None, per_row], strict=True)]
    np.testing.assert_array_equal(radius[0][:N], radius[1][:N])
    assert eeds[1].repulsion_radius[0] == eeds[0].repulsion_radius[0] == pytest.approx(eeds[0].radius_min)
    assert eeds[1].repulsion_radius[1] > eeds[0].repulsion_radius[1]


@pytest.mark.parametrize("name", TEAM_NAMES)
def test_actions_bounded_and_finite_on_random_observations(env, name):
    space = env.observation_space(env.possible_agents[0])
    space.seed(0)
    team = make_team(name, env, seed=0)
    for _ in range(25):
        obs = np.stack([space.sample() for _ in range(4 * N)])
        actions, state = team.predict(obs, episode_start=np.zeros(4, dtype=bool))
        assert state is None
        assert actions.shape == (4 * N, 2) and actions.dtype == np.float32
        assert np.isfinite(actions).all()
        assert (np.abs(actions) <= 1).all() and (np.linalg.norm(actions, axis=1) <= 1 + 1e-6).all()


def test_random_team_draws_uniform_direction_and_speed():
    team = RandomTeam(CONFIG, seed=0)
    obs = np.concatenate([build_obs(0, np.full((N, 2), 1000.0))] * 50)
    a = np.concatenate([team.predict(obs)[0] for _ in range(40)]).astype(np.float64)
    norm = np.linalg.norm(a, axis=1)
    assert abs(norm.mean() - 0.5) < 0.02 and norm.max() <= 1.0
    assert np.linalg.norm(a.mean(axis=0)) < 0.02  # no preferred direction


def test_bad_input_and_factory(env):
    team = make_team("heuristic", env, seed=0)
    d = team.layout.size
    with pytest.raises(ValueError, match="shape"):
        team.predict(np.zeros((N + 1, d)))
    with pytest.raises(ValueError, match="shape"):
        team.predict(np.zeros((N, d + 1)))
    with pytest.raises(ValueError, match="NaN"):
        team.predict(np.full((N, d), np.nan))
    with pytest.raises(ValueError, match="episode_start"):
        team.predict(np.zeros((N, d)), episode_start=np.zeros(3, dtype=bool))
    with pytest.raises(ValueError, match="unknown team"):
        make_team("greedy", env)
    assert config_of(env) is env.config
    assert config_of({"detection_factor": 7.0}).detection_factor == 7.0
    assert isinstance(make_team("eed", CONFIG), EEDTeam)


# -- calibration smoke test --------------------------------------------------------------
def test_scripted_teams_detect_far_more_than_random(env):
    rates = {}
    for name in TEAM_NAMES:
        team = make_team(name, env, seed=0)
        rates[name] = []
        for seed in (1000, 1001, 1002):
            obs, _ = env.reset(seed=seed)
            start = True
            while True:
                o = np.stack([obs[a] for a in env.possible_agents])
                actions, _ = team.predict(o, episode_start=np.array([start]))
                start = False
                obs, _, term, trunc, infos = env.step(
                    {a: actions[i] for i, a in enumerate(env.possible_agents)}
                )
                if any(term.values()) or any(trunc.values()):
                    break
            rates[name].append(infos[env.possible_agents[0]]["episode_metrics"]["detection_rate"])
    means = {k: float(np.mean(v)) for k, v in rates.items()}
    assert means["random"] < 0.05, means
    assert means["heuristic"] > 0.3 and means["eed"] > 0.3, means  # pinned below: the heuristic


def test_heuristic_reproduces_the_committed_table3_episodes_bit_for_bit():
    """The committed Table 3's heuristic row (0.552 over 50 episodes): its first 5 episodes,
    rerun, are the same to the last bit (the whole row would take a minute)."""
    import json
    import pathlib

    from sb3_pmc.common.evaluation import EVAL_SEED, evaluate_teams

    table = json.loads((pathlib.Path(__file__).parents[1] / "results" / "table3.json").read_text())
    row = next(r for r in table["rows"] if r.get("spec") == "heuristic")
    assert row["summary"]["detection_rate_mean"] == pytest.approx(0.5523511502304487, abs=1e-15)
    committed = row["episodes"][:5]
    assert [e["seed"] for e in committed] == [EVAL_SEED + i for i in range(5)]
    (rerun,) = evaluate_teams(["heuristic"], 5, progress=False)
    assert rerun["episodes"] == committed
