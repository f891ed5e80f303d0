"""Diagnostics of a trained team: the swap, the lead override, contact, critics, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import ObservationLayout
from sb3_pmc import diagnose as diagnose_command
from sb3_pmc.common import diagnostics as dg
from sb3_pmc.teams.steering import clip_unit

TINY = {"max_timesteps": 30}
CONFIG = FugitiveConfig.from_kwargs(**TINY)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """An untrained MADDPG (8 hidden units) on an untrained PMC filter (hidden=4), saved."""
    from sb3_pmc.common.extractors import FilterFeaturesExtractor, filter_features_kwargs
    from sb3_pmc.common.vec_env import make_parallel_vec_env
    from sb3_pmc.filters import PMCFilter
    from sb3_pmc.maddpg import MADDPG

    folder = tmp_path_factory.mktemp("diag")
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
    th.manual_seed(0)
    PMCFilter(venv.layout, hidden=4).save(folder / "pmc.pt")
    model = MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=10_000, buffer_size=2_000, device="cpu",
        policy_kwargs={"net_arch": [8], "features_extractor_class": FilterFeaturesExtractor,
                       "features_extractor_kwargs": filter_features_kwargs(folder / "pmc.pt", layout=venv.layout)},
    )  # fmt: skip
    model.save(folder / "model.zip")
    yield model, venv, folder
    venv.close()


def _varied_obs(venv, steps: int = 6) -> np.ndarray:
    """Observations a few random steps into an episode (detection fields not all at t = 0)."""
    rng = np.random.default_rng(1)
    obs = venv.reset()
    for _ in range(steps):
        obs, *_ = venv.step(rng.uniform(-1, 1, size=(venv.num_envs, 2)).astype(np.float32))
    return obs


def test_default_seed_is_the_validation_seed():
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    assert dg.DEFAULT_SEED == VALIDATION_SEED


def test_agent_groups():
    assert dg.agent_indices(CONFIG, "parties").tolist() == [0, 1, 2, 3, 4]
    assert dg.agent_indices(CONFIG, "helicopters").tolist() == [5]
    assert dg.agent_indices(CONFIG, "all").tolist() == list(range(6))
    assert dg.agent_indices(CONFIG, ["helicopter_0", 1]).tolist() == [1, 5]
    with pytest.raises(ValueError):
        dg.agent_indices(CONFIG, "pilots")


@pytest.mark.parametrize("agents", ["parties", "helicopters", ["party_1", "helicopter_0"]])
def test_swap_replaces_exactly_the_chosen_agents_actions(tiny, agents):
    model, venv, _ = tiny
    obs = _varied_obs(venv)
    layout = venv.layout
    swapped, _ = dg.TopGaussianSwap(model, CONFIG, agents=agents, detour=False).predict(obs)
    own, _ = model.predict(obs, deterministic=True)

    # the expected swap from the extractor's own features: g0 is the heaviest Gaussian
    extractor = model.policy.actor.features_extractor
    names = extractor.feature_names
    with th.no_grad():
        features = extractor(th.as_tensor(obs)).numpy().astype(np.float64)
    offset = features[:, [names.index("g0.dmu_x"), names.index("g0.dmu_y")]] * layout.map_size
    ids = np.argmax(layout.get(obs, "identity"), axis=1)
    speed = np.where(ids >= CONFIG.n_search_parties, CONFIG.helicopter_speed, CONFIG.search_party_speed)
    chosen = np.isin(ids, dg.agent_indices(CONFIG, agents))
    expected = own.copy()
    expected[chosen] = clip_unit(offset / speed[:, None])[chosen]

    np.testing.assert_array_equal(swapped[~chosen], own[~chosen])  # untouched, bit for bit
    np.testing.assert_allclose(swapped, expected, atol=1e-5)  # the whole array
    assert not np.allclose(swapped[chosen], own[chosen])  # the swap did change them


def test_swap_gap_runs_both_arms_on_the_same_episodes(tiny):
    from sb3_pmc.common.evaluation import evaluate_policy_episodes

    model, _, _ = tiny
    result = dg.swap_gap(model, 2, seed=7, env_kwargs=TINY)
    as_is = evaluate_policy_episodes(model, 2, 7, TINY, progress=False)
    assert result["as_is"]["per_episode"] == [e["detection_rate"] for e in as_is]
    assert result["as_is"]["seeds"] == result["swapped"]["seeds"] == [7, 8]
    assert result["gap"] == pytest.approx(
        result["swapped"]["detection_rate"] - result["as_is"]["detection_rate"]
    )
    assert result["agents"] == [f"party_{i}" for i in range(5)]
    assert result["swapped"]["replaced_share"] == 1.0
    # a baseline of other episodes is refused
    with pytest.raises(ValueError, match="same episodes"):
        dg.swap_gap(model, 2, seed=9, env_kwargs=TINY, baseline=as_is)


def test_a_model_without_filter_has_no_swap():
    from sb3_pmc.teams import make_team

    with pytest.raises(ValueError, match="filter"):
        dg.TopGaussianSwap(make_team("heuristic", CONFIG, seed=0), CONFIG)


def _row(layout: ObservationLayout, agent: int, t: int, own, last) -> np.ndarray:
    """One observation with the fields the lead override reads, set by name."""
    obs = np.zeros(layout.size, dtype=np.float32)
    obs[layout["identity"].start + agent] = 1.0
    obs[layout["time"]] = t / layout.max_timesteps
    obs[layout["own_position"]] = np.asarray(own) / layout.map_size
    scale = np.array(
        [layout.max_timesteps, layout.map_size, layout.map_size, layout.velocity_scale, layout.velocity_scale]
    )
    obs[layout["last_detection"]] = np.asarray(last, dtype=np.float64) / scale
    return obs


def test_lead_targets_on_hand_made_observations():
    layout = ObservationLayout.for_config(CONFIG)
    rows = np.stack(
        [
            _row(layout, 0, 10, (100, 100), (10, 120, 100, 15, 0)),  # fresh (age 0), 20 cells away
            _row(layout, 1, 11, (100, 100), (10, 120, 100, 15, 0)),  # age 1: two steps on
            _row(layout, 2, 12, (100, 100), (10, 120, 100, 15, 0)),  # age 2: too old
            _row(layout, 3, 10, (100, 100), (10, 200, 100, 15, 0)),  # 100 cells away: too far
        ]
    )
    mask, target = dg.lead_targets(layout, rows, radius=50, max_age=1)
    assert mask.tolist() == [True, True, False, False]
    np.testing.assert_allclose(target[0], [135, 100], atol=1e-3)
    np.testing.assert_allclose(target[1], [150, 100], atol=1e-3)

    # the override replaces only those rows, and only for the chosen agents
    class Still:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 2), dtype=np.float32), state

    actions, _ = dg.LeadOverride(Still(), CONFIG, agents=["party_1", "party_2"]).predict(rows)
    np.testing.assert_allclose(actions, [[0, 0], [1, 0], [0, 0], [0, 0]], atol=1e-6)


def test_contact_counting_on_a_hand_made_sequence():
    seq = [True, True, False, False, True, False, True, True, False, False]
    assert dg.contact_events(seq) == {"losses": 3, "redetect_steps": [2, 1], "unrecovered": 1}
    assert dg.contact_events([False, False]) == {"losses": 0, "redetect_steps": [], "unrecovered": 0}
    assert dg.contact_events([]) == {"losses": 0, "redetect_steps": [], "unrecovered": 0}


def _info(t: int, detected: list[bool], final: bool = False, mode: str = "cruise") -> dict:
    info = {
        "t": t,
        "evader_position": np.array([1000.0, 1000.0]),
        "evader_velocity": np.array([10.0, 0.0]),
        "detected_by": np.array(detected),
        "camera_detected": False,
        "evader_mode": mode,
        "TimeLimit.truncated": False,
    }
    if final:
        info["episode_metrics"] = {"detection_rate": float(np.mean(detected)), "length": t}
    return info


def test_the_tracker_follows_copies_that_end_at_different_steps():
    n = CONFIG.n_searchers
    tracker = dg.ContactTracker(CONFIG)
    layout = tracker.layout
    obs = np.zeros((2 * n, layout.size), dtype=np.float32)
    obs[:, layout["own_position"]] = 0.5
    reset = [{"t": 0} for _ in range(2 * n)]
    tracker(obs, reset)
    # copy 0 sees: hit, miss, hit (ends at t = 3); copy 1: hit, hit, miss, miss, hit (ends at t = 5)
    det0 = [[True] + [False] * (n - 1), [False] * n, [False, True] + [False] * (n - 2)]
    det1 = [[True] * n, [True] * n, [False] * n, [False] * n, [False] * (n - 1) + [True]]
    for t in range(1, 6):
        infos, rows = [], []
        if t <= 3:
            infos += [_info(t, det0[t - 1], final=t == 3)] * n
            rows.append(obs[:n])
        infos += [_info(t, det1[t - 1], final=t == 5)] * n
        rows.append(obs[n:])
        tracker(np.concatenate(rows), infos)
    assert [e["detected"] for e in tracker.episodes] == [
        [True, False, True],
        [True, True, False, False, True],
    ]
    assert tracker.episodes[1]["helicopter"] == [True, True, False, False, True]
    summary = dg.summarise_contact(tracker)
    assert summary["contact"]["losses_per_episode"] == 1.0
    assert summary["contact"]["median_steps_to_redetect"] == 1.5  # gaps of 1 and 2 steps
    assert summary["detectors"]["share_of_detections"]["helicopter"] == pytest.approx(3 / 5)


def test_distance_over_r100_on_a_hand_made_state():
    c = CONFIG
    visibility = np.full((c.map_size, c.map_size), 0.5)
    positions = np.array(
        [[100.0, 100.0], [130.0, 100.0], [500.0, 500.0], [600.0, 600.0], [700.0, 700.0], [100.0, 110.0]]
    )
    r100 = dg.searcher_r100(c, visibility, positions, evader_speed=10.0)
    party = c.detection_factor * 0.5 * c.search_party_detection_k * 10.0 + 1.0  # 16
    heli = c.detection_factor * 0.5 * c.helicopter_detection_k * 10.0 + 1.0  # 11
    np.testing.assert_allclose(r100, [party] * 5 + [heli])
    evader = np.array([100.0, 132.0])
    out = dg.distance_ratios(positions, evader, r100)
    assert out["nearest_index"] == 5 and out["nearest"] == pytest.approx(22 / heli)
    assert out["best"] == pytest.approx(22 / heli)
    grounded = np.array([True] * 5 + [False])
    out = dg.distance_ratios(positions, evader, r100, active=grounded)  # the helicopter grounded
    assert out["nearest_index"] == 0 and out["nearest"] == pytest.approx(32 / party)
    assert out["best"] == pytest.approx(min(32, np.hypot(30, 32)) / party)
    assert dg.distance_ratios(positions, evader, r100, active=np.zeros(6, bool))["nearest"] is None


def test_contact_profile_of_the_heuristic_agrees_with_the_env_rules():
    """Within r100 of a searcher detection is certain; beyond 3 r100 of every one, impossible."""
    from sb3_pmc.common.evaluation import evaluate_policy_episodes
    from sb3_pmc.teams import make_team

    kwargs = {"max_timesteps": 120}
    config = FugitiveConfig.from_kwargs(**kwargs)
    tracker = dg.ContactTracker(config)
    evaluate_policy_episodes(
        make_team("heuristic", config, seed=0), 2, 3, kwargs, progress=False, on_step=tracker
    )
    det = np.concatenate([e["detected"] for e in tracker.episodes])
    nearest = np.concatenate([e["nearest"] for e in tracker.episodes]).astype(float)
    best = np.concatenate([e["best"] for e in tracker.episodes]).astype(float)
    assert (nearest < 1).any() and (best > 3).any()  # both cases occur on these episodes
    assert det[nearest < 1].all() and not det[best > 3].any()
    assert (best <= nearest).all()

    profile = dg.summarise_contact(tracker)
    assert profile["n_episodes"] == 2 and profile["steps"] == len(det)
    assert profile["nearest_over_r100"]["share_below_1"] == pytest.approx(np.mean(nearest < 1))
    bins = profile["detection_by_nearest_over_r100"]
    assert sum(b["steps"] for b in bins) == len(det)
    assert "detection_by_confidence" not in profile  # the heuristic has no filter
    assert set(profile["evader_modes"]) <= {"cruise", "evade", "hide", "give_up"}


def test_contact_profile_with_a_filter_splits_by_confidence(tiny):
    model, _, _ = tiny
    profile = dg.contact_profile(model, 1, seed=3, env_kwargs=TINY)
    bins = profile["detection_by_confidence"]
    assert sum(b["steps"] for b in bins) == profile["steps"]
    # the untrained filter (hidden=4, torch seed 0) spreads its weight over the Gaussians: its
    # heaviest weighs under 0.25 at each of the 30 steps, and the team detects nothing
    assert profile["steps"] == 30 and profile["detection_rate"] == 0.0
    assert [(b["low"], b["high"], b["steps"]) for b in bins] == [
        (0.0, 0.25, 30), (0.25, 0.5, 0), (0.5, 0.75, 0), (0.75, 0.9, 0), (0.9, 1.0, 0)
    ]  # fmt: skip
    assert [b["detection_rate"] for b in bins] == [0.0, None, None, None, None]


# critic_action_alignment of the tiny model on 24 states (seed 0), as this revision computes
# them: from one validation episode, and from the replay buffer after 30 random env steps
ALIGNMENT = {
    "episodes": {
        "n_cosines": 120, "cosine_mean": -0.5678492257531869, "cosine_median": -0.5740636193987213,
        "cosine_positive_share": 0.1, "actor_cosine_mean": -0.1613275326001155,
        "share_actor_preferred": 0.9583333333333334, "q_actor_minus_top_mean": 0.00011802232378007223,
    },
    "buffer": {
        "n_cosines": 120, "cosine_mean": -0.2825858088528097, "cosine_median": -0.5660761015483611,
        "cosine_positive_share": 0.35, "actor_cosine_mean": -0.1529705610503886,
        "share_actor_preferred": 0.7083333333333334, "q_actor_minus_top_mean": 9.035619586938992e-05,
    },
}  # fmt: skip
PER_PARTY_COSINE = [-0.4293697109853336, -0.6273334428795004, -0.9372705907496915, 0.15251483020890755,
                    -0.9977872143603156]  # fmt: skip


def _filled(model, venv):
    """The tiny model with 30 random env steps in its buffer (no update before
    learning_starts), the same whatever ran before on the module's model and env."""
    if model.replay_buffer.size() == 0:
        from sb3_pmc.common.vec_env import make_parallel_vec_env

        # on an env of its own (the module's env keeps its state for the other tests), seeded
        fresh = make_parallel_vec_env(n_copies=2, env_kwargs=TINY, seed=0)
        model.set_env(fresh)
        model.set_random_seed(0)  # the random actions
        model.learn(venv.num_envs * 15)
        model.set_env(venv)
        fresh.close()
    np.random.seed(0)  # the buffer sampler draws from numpy's global generator
    return model


@pytest.mark.parametrize("source", ["episodes", "buffer"])
def test_critic_alignment_returns_finite_cosines(tiny, source):
    model, venv, _ = tiny
    if source == "buffer":
        _filled(model, venv)
    out = dg.critic_action_alignment(model, 24, seed=0, env_kwargs=TINY, source=source, n_episodes=1)
    assert out["source"] == ("replay_buffer" if source == "buffer" else "episodes")
    assert out["n_states"] == 24 and out["n_cosines"] > 0
    for value in [out["cosine_mean"], out["cosine_median"], out["actor_cosine_mean"]] + [
        p["cosine_mean"] for p in out["per_party"].values() if p["cosine_mean"] is not None
    ]:
        assert np.isfinite(value) and -1.0 <= value <= 1.0
    assert 0.0 <= out["share_actor_preferred"] <= 1.0 and np.isfinite(out["q_actor_minus_top_mean"])
    assert list(out["per_party"]) == [f"party_{i}" for i in range(5)]
    expected = ALIGNMENT[source]
    assert out["n_cosines"] == expected["n_cosines"]
    got = {k: out[k] for k in expected if k != "n_cosines"}
    assert got == pytest.approx({k: v for k, v in expected.items() if k != "n_cosines"}, rel=1e-6, abs=1e-9)
    if source == "episodes":
        per_party = [p["cosine_mean"] for p in out["per_party"].values()]
        np.testing.assert_allclose(per_party, PER_PARTY_COSINE, rtol=1e-6)


def test_diagnostics_scalars_are_finite_floats(tiny):
    model, venv, _ = tiny
    _filled(model, venv)  # the critic alignment reads the buffer once it holds transitions
    scalars = dg.diagnostics_scalars(model, 2, seed=5, env_kwargs=TINY, n_states=16)
    assert {
        "detection_rate",
        "median_distance_r100",
        "losses_per_episode",
        "swap_gap",
        "critic_cosine",
    } <= set(scalars)
    assert all(isinstance(v, float) and np.isfinite(v) for v in scalars.values())
    # the untrained team detects nothing in the 2 episodes: no contact lost, no swap gap
    assert scalars == pytest.approx(
        {"detection_rate": 0.0, "median_distance_r100": 74.84675185187396, "inside_r100_share": 0.0,
         "losses_per_episode": 0.0, "helicopter_rate_airborne": 0.0, "swap_gap": 0.0,
         "critic_cosine": -0.2671541009431765, "critic_prefers_actor": 0.675},
        rel=1e-6, abs=1e-9,
    )  # fmt: skip


def test_command_line_writes_its_json(tiny, tmp_path, capsys):
    _, _, folder = tiny
    out = tmp_path / "diag" / "model.json"
    diagnose_command.main(
        [str(folder / "model.zip"), "--episodes", "2", "--seed", "11", "--env-kwargs", "max_timesteps:30",
         "--states", "16", "--out", str(out), "--no-progress"]
    )  # fmt: skip
    printed = capsys.readouterr().out
    assert "swap gap" in printed and "Heuristic" in printed and "losses per episode" in printed
    data = json.loads(out.read_text())
    assert data["provenance"]["command"] and data["first_seed"] == 11 and data["episodes"] == 2
    res = data["results"]
    assert res["against"]["label"] == "Heuristic"
    assert [e["seed"] for e in res["model"]["contact"]["episodes"]] == [11, 12]
    assert {"swap", "critic", "lead_override", "contact"} <= set(res["model"])
    assert {"lead_override", "contact"} <= set(res["against"])


@pytest.mark.parametrize(
    ("argv", "model"),
    [(["heuristic"], "heuristic"), (["eed", "--against", "mine=eed"], "eed"), (["Heuristic=heuristic"], "Heuristic=heuristic")],
)  # fmt: skip
def test_a_team_is_not_diagnosed_against_itself(argv, model, capsys, monkeypatch):
    monkeypatch.setattr(diagnose_command, "diagnose", None)  # never reached
    with pytest.raises(SystemExit) as stop:
        diagnose_command.main(argv)
    assert stop.value.code == 2
    against = argv[-1] if "--against" in argv else "heuristic"
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"python -m sb3_pmc.diagnose: error: {model} would be diagnosed against itself (--against {against}); "
        "compare it with another team, e.g. --against eed"
    )


def test_the_same_model_file_by_two_paths_is_itself(tiny, capsys, monkeypatch):
    _, _, folder = tiny
    monkeypatch.setattr(diagnose_command, "diagnose", None)
    with pytest.raises(SystemExit):
        diagnose_command.main(
            [str(folder / "model.zip"), "--against", str(folder / ".." / folder.name / "model.zip")]
        )
    assert "would be diagnosed against itself" in capsys.readouterr().err


def test_own_action_gradients_are_each_critics_gradient_in_its_own_action(tiny):
    model, venv, _ = tiny
    states = _varied_obs(venv).reshape(2, CONFIG.n_searchers, -1)
    actions, grad, q = dg.own_action_gradients(model.policy, states)
    policy = model.policy
    obs = th.as_tensor(states)
    with th.no_grad():
        features = policy.critic.features(obs)
    for i in range(CONFIG.n_searchers):  # one agent at a time, the plain way
        x = th.as_tensor(actions).clone().requires_grad_(True)
        qi = policy.critic.q_from_features(features, x, 0)[:, i]
        (gi,) = th.autograd.grad(qi.sum(), x)
        np.testing.assert_allclose(grad[:, i], gi[:, i].numpy(), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(q[:, i], qi.detach().numpy(), rtol=1e-6)
    # Q of the actor's own actions tried as "other" actions is the same Q
    np.testing.assert_allclose(dg.own_action_q(policy, states, th.as_tensor(actions)), q, rtol=1e-6)
