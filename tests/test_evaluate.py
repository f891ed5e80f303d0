"""The evaluation harness: reproducibility, shared seeds, metric definitions, outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fugitive_escape.metrics import EpisodeMetrics
from sb3_pmc import evaluate as evaluate_command
from sb3_pmc.common import evaluation as evaluate

SMALL = {"max_timesteps": 40}


# (detection_rate, closest_distance, reward) of the first 4 evaluation episodes (seeds
# 100000-100003, max_timesteps 40), as this revision computes them; every episode runs all 40
# steps without reaching a hideout
PINNED = {
    "Heuristic": [
        (0.575, 0.11054154605922524, -0.18210333375962143),
        (0.325, 0.15144652829617017, -0.2314568362548516),
        (0.45, 0.0739545554050119, 0.26884683956788175),
        (0.875, 0.007541723346226263, 1.377729648762944),
    ],
    "Random": [
        (0.0, 0.5777072219903429, -2.416187311459827),
        (0.0, 0.345853167537508, -1.6068099218920477),
        (0.0, 0.2613598740925454, -1.6907556913170587),
        (0.0, 0.20808767723442304, -1.4931918986694392),
    ],
}


def test_evaluation_of_a_fixed_policy_reproduces_the_pinned_episodes():
    rows = evaluate.evaluate_teams(["heuristic", "random"], 4, env_kwargs=SMALL, batch=3, progress=False)
    assert [r["team"] for r in rows] == list(PINNED)
    for row in rows:
        eps = row["episodes"]
        assert [e["seed"] for e in eps] == [evaluate.EVAL_SEED + i for i in range(4)]
        assert [(e["length"], e["reached_hideout"]) for e in eps] == [(40, False)] * 4
        got = [(e["detection_rate"], e["closest_distance"], e["reward"]) for e in eps]
        np.testing.assert_allclose(got, PINNED[row["team"]], rtol=1e-9, atol=0, err_msg=row["team"])
        assert row["summary"]["detection_rate_mean"] == pytest.approx(np.mean([g[0] for g in got]), abs=1e-15)


def test_rows_share_seeds_and_keep_the_order_given():
    rows = evaluate.evaluate_teams(["random", "eed", "heuristic"], 3, env_kwargs=SMALL, progress=False)
    assert [r["team"] for r in rows] == ["Random", "EED", "Heuristic"]
    seeds = [[e["seed"] for e in r["episodes"]] for r in rows]
    assert seeds[0] == seeds[1] == seeds[2] == [evaluate.EVAL_SEED + i for i in range(3)]


@pytest.mark.parametrize("team", ["heuristic", "eed", "random"])
def test_batching_does_not_change_the_episodes(team):
    # the heuristic and EED keep a memory per copy (mode, spiral, detections seen) and draw
    # per copy; an episode must not depend on the episodes batched beside it
    one = evaluate.evaluate_teams([team], 5, env_kwargs=SMALL, batch=1, progress=False)
    three = evaluate.evaluate_teams([team], 5, env_kwargs=SMALL, batch=3, progress=False)
    five = evaluate.evaluate_teams([team], 5, env_kwargs=SMALL, batch=5, progress=False)
    assert one[0]["episodes"] == three[0]["episodes"] == five[0]["episodes"]
    if team != "random":
        assert len({e["detection_rate"] for e in one[0]["episodes"]}) > 1  # episodes that differ


def test_episode_metrics_on_a_hand_made_episode():
    m = EpisodeMetrics()
    m.update(searcher_detected=True, closest_distance=0.1, team_reward=2.0)
    m.update(searcher_detected=False, closest_distance=0.3, team_reward=-1.0)
    m.update(searcher_detected=True, closest_distance=0.2, team_reward=5.0)
    m.update(searcher_detected=False, closest_distance=0.4, team_reward=-2.0)
    assert m.summary(reached_hideout=True) == {
        "detection_rate": 0.5,
        "closest_distance": pytest.approx(0.25),
        "reward": 1.0,
        "length": 4,
        "reached_hideout": True,
    }


def test_env_metrics_match_a_recomputation_from_the_steps():
    import fugitive_escape
    from sb3_pmc.teams import make_team

    env = fugitive_escape.parallel_env()
    team = make_team("heuristic", env.config, seed=0)
    obs, _ = env.reset(seed=9)
    agents = env.possible_agents
    det, closest, reward = [], [], []
    while env.agents:
        act, _ = team.predict(np.stack([obs[a] for a in agents]))
        obs, rew, _, _, infos = env.step({a: act[i] for i, a in enumerate(agents)})
        info = infos[agents[0]]
        det.append(info["detected_by"].any())
        closest.append(np.min(np.linalg.norm(env.world.positions - info["evader_position"], axis=1)) / 2428)
        reward.append(sum(rew.values()))
    m = info["episode_metrics"]
    assert m["detection_rate"] == pytest.approx(np.mean(det))
    assert m["closest_distance"] == pytest.approx(np.mean(closest))
    assert m["reward"] == pytest.approx(np.mean(reward))
    assert m["length"] == len(det)


def test_command_line_writes_json_csv_and_markdown(tmp_path, capsys):
    out = tmp_path / "results" / "table"
    evaluate_command.main(
        ["--teams", "random", "heuristic", "-n", "2", "--env-kwargs", "max_timesteps:20", "--out", str(out)]
    )
    printed = capsys.readouterr().out
    assert "Heuristic" in printed and "detect. rate" in printed
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["provenance"]["command"].startswith("python")
    assert [r["team"] for r in data["rows"]] == ["Random", "Heuristic"]
    csv_lines = out.with_suffix(".csv").read_text().splitlines()
    assert csv_lines[0].startswith("# command:")
    md = out.with_suffix(".md").read_text()
    assert "| Heuristic | 2 |" in md
    assert "| Heuristic | 0.52 ± 0.28 | 0.06 ± 0.05 | 0.82 ± 0.73 |" in md  # the paper, for reference


def test_unknown_team_is_a_clear_error(capsys):
    with pytest.raises(SystemExit):
        evaluate_command.main(["--teams", "genius"])
    assert "unknown team 'genius'" in capsys.readouterr().err


def _evaluate(argv: list[str]) -> None:
    """``python -m sb3_pmc.evaluate`` in this process; a Ctrl-C escaping it fails the test."""
    try:
        evaluate_command.main(argv)
    except KeyboardInterrupt:
        pytest.fail("Ctrl-C escaped the command as a KeyboardInterrupt traceback")


@pytest.mark.parametrize(
    ("teams", "message"),
    [
        (["a=heuristic", "a=eed"], "the teams 'a=heuristic' and 'a=eed' are both labelled 'a'"),
        (["random", "random"], "the teams 'random' and 'random' are both labelled 'Random'"),
        (["Heuristic=random", "heuristic"], "the teams 'Heuristic=random' and 'heuristic' are both labelled 'Heuristic'"),
    ],
)  # fmt: skip
def test_two_teams_of_one_label_are_refused_in_one_line(teams, message, capsys, monkeypatch):
    monkeypatch.setattr(evaluate_command, "evaluate_teams", None)  # never reached
    with pytest.raises(SystemExit) as stop:
        _evaluate(["--teams", *teams, "-n", "1"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"python -m sb3_pmc.evaluate: error: {message}; name one with LABEL=SPEC"
    )


def test_a_missing_model_is_a_one_line_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        _evaluate(["--teams", "heuristic", str(tmp_path / "absent.zip"), "-n", "1"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert (
        err.strip().splitlines()[-1]
        == f"python -m sb3_pmc.evaluate: error: no model at {tmp_path / 'absent.zip'}"
    )
    assert "Traceback" not in err


def test_help_lists_every_team_spec_and_the_three_files(capsys):
    with pytest.raises(SystemExit):
        evaluate_command.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for form in (
        "random, heuristic, eed",
        "highest-prob:CKPT",
        "filter-search:CKPT",
        "MODEL.zip",
        "LABEL=SPEC",
    ):
        assert form in text, form
    assert "write OUT.json (every episode), OUT.csv and OUT.md" in text


def test_ctrl_c_keeps_the_finished_teams_marked_partial(tmp_path, monkeypatch, capsys):
    out = tmp_path / "table"
    whole = evaluate.evaluate_teams(["random", "eed"], 2, env_kwargs=SMALL, progress=False)
    episodes = evaluate.evaluate_policy_episodes

    def interrupted(team, n, seed, env_kwargs, batch, progress, desc):
        if desc == "Heuristic":
            raise KeyboardInterrupt
        return episodes(team, n, seed, env_kwargs, batch, progress, desc)

    monkeypatch.setattr(evaluate, "evaluate_policy_episodes", interrupted)
    with pytest.raises(SystemExit) as stop:
        _evaluate(["--teams", "random", "eed", "heuristic", "-n", "2", "--env-kwargs", "max_timesteps:40",
                   "--out", str(out)])  # fmt: skip
    assert stop.value.code == 130
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines()[-1] == (
        f"interrupted: wrote the 2 finished team(s) to {out}.json, {out}.csv and {out}.md (marked partial)"
    )
    assert "EED" in captured.out  # the finished teams' table is printed too
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["partial"] == "Partial: interrupted (Ctrl-C) after 2 of 3 teams"
    assert data["teams_requested"] == ["random", "eed", "heuristic"]
    assert data["rows"] == json.loads(json.dumps(whole))
    md = out.with_suffix(".md").read_text()
    assert "**Partial: interrupted (Ctrl-C) after 2 of 3 teams**" in md
    assert "| EED | 2 |" in md and "| Heuristic |" not in md.split("The paper's")[0]


def test_render_writes_a_gif_of_the_first_episode(tmp_path):
    rows = evaluate.evaluate_teams(
        ["random"], 1, env_kwargs={"max_timesteps": 6}, render_dir=tmp_path, progress=False
    )
    assert (tmp_path / f"random_seed{evaluate.EVAL_SEED}.gif").is_file()
    assert rows[0]["gif"].endswith(".gif")


def test_rendered_episode_is_the_tables_first_episode(tmp_path):
    rows = evaluate.evaluate_teams(
        ["heuristic"], 1, env_kwargs={"max_timesteps": 30}, render_dir=tmp_path, progress=False
    )
    import fugitive_escape
    from fugitive_escape.render import record_episode
    from sb3_pmc.teams import make_team

    team = make_team("heuristic", fugitive_escape.FugitiveConfig(max_timesteps=30), seed=0)
    team.seed_copies([evaluate.EVAL_SEED])
    env = fugitive_escape.parallel_env(render_mode="rgb_array", max_timesteps=30)
    agents = env.possible_agents

    def act(obs, _env):
        a, _ = team.predict(np.stack([obs[x] for x in agents]))
        return {x: a[i] for i, x in enumerate(agents)}

    metrics = record_episode(env, act, tmp_path / "again.gif", seed=evaluate.EVAL_SEED)
    expected = {k: v for k, v in rows[0]["episodes"][0].items() if k != "seed"}
    assert metrics == expected


def test_on_step_sees_every_state_of_the_recorded_episodes_once():
    seen_rows, seen_t = [], []

    def on_step(obs, infos):
        assert len(obs) == len(infos)
        seen_rows.append(len(obs))
        seen_t.extend(info["t"] for info in infos)

    from sb3_pmc.teams import make_team

    team = make_team("random", fugitive_escape_config(), seed=0)
    episodes = evaluate.evaluate_policy_episodes(
        team, 3, env_kwargs=SMALL, batch=3, progress=False, on_step=on_step
    )
    # every agent row of every step, t = 0 included, until each copy's first episode ends
    assert sum(seen_rows) == sum((e["length"] + 1) * 6 for e in episodes)
    assert seen_t.count(0) == 3 * 6


def fugitive_escape_config():
    import fugitive_escape

    return fugitive_escape.FugitiveConfig(**SMALL)


def _saved_model(tmp_path, variant: str, ckpt_name: str = "pmc_heuristic.pt", env_kwargs=None):
    """A small untrained MADDPG saved to ``tmp_path`` (its layout from ``env_kwargs``)."""
    import torch as th

    from sb3_pmc.common.extractors import (
        FilterFeaturesExtractor,
        filter_features_kwargs,
        observation_variant_kwargs,
    )
    from sb3_pmc.common.vec_env import make_parallel_vec_env
    from sb3_pmc.filters import PMCFilter
    from sb3_pmc.maddpg import MADDPG

    venv = make_parallel_vec_env(n_copies=1, env_kwargs=env_kwargs or SMALL, seed=0)
    if variant == "filter":
        th.manual_seed(0)
        PMCFilter(venv.layout).save(tmp_path / ckpt_name)
        fx = filter_features_kwargs(str(tmp_path / ckpt_name), layout=venv.layout)
    else:
        fx = observation_variant_kwargs(variant, venv.layout)
    model = MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=10, buffer_size=600,
        policy_kwargs={"net_arch": [8], "features_extractor_class": FilterFeaturesExtractor,
                       "features_extractor_kwargs": fx},
    )  # fmt: skip
    path = tmp_path / f"{variant}.zip"
    model.save(path)
    venv.close()
    return path


@pytest.mark.parametrize(
    ("variant", "ckpt", "label"),
    [
        ("base", None, "BaseObs+MADDPG"),
        ("detections", None, "Detections+MADDPG"),
        ("filter", "pmc_heuristic.pt", "PMC(Heu)+MADDPG"),
        ("filter", "pmc_random.pt", "PMC(Random)+MADDPG"),
        ("filter", "my_filter.pt", "PMC+MADDPG"),
    ],
)
def test_a_saved_model_is_a_team_labelled_like_the_paper(tmp_path, variant, ckpt, label):
    from fugitive_escape.config import FugitiveConfig

    path = _saved_model(tmp_path, variant, ckpt or "unused.pt")
    got, _ = evaluate.resolve_team(str(path), FugitiveConfig.from_kwargs(**SMALL), 0)
    assert got == label
    rows = evaluate.evaluate_teams(
        [str(path), f"mine={path}"], n_episodes=2, env_kwargs=SMALL, progress=False
    )
    assert [r["team"] for r in rows] == [label, "mine"]
    assert rows[0]["episodes"] == rows[1]["episodes"]  # the same model on the same seeds


def test_a_model_for_another_env_layout_or_a_missing_file_is_refused(tmp_path):
    from fugitive_escape.config import FugitiveConfig

    path = _saved_model(tmp_path, "base", env_kwargs={"max_timesteps": 40, "n_search_parties": 3})
    with pytest.raises(
        ValueError, match="trained with n_search_parties=3, but the env has n_search_parties=5"
    ):
        evaluate.resolve_team(str(path), FugitiveConfig.from_kwargs(**SMALL), 0)
    # observations of another size: no override runs it
    with pytest.raises(ValueError, match="observes 29 numbers per searcher"), pytest.warns(UserWarning):
        evaluate.resolve_team(str(path), FugitiveConfig.from_kwargs(**SMALL), 0, allow_env_mismatch=True)
    with pytest.raises(FileNotFoundError, match="no model at"):
        evaluate.resolve_team(str(tmp_path / "absent.zip"), FugitiveConfig.from_kwargs(**SMALL), 0)


def test_a_model_at_another_filter_reads_that_filter_and_keeps_its_networks(tmp_path):
    import torch as th

    from fugitive_escape.config import FugitiveConfig
    from fugitive_escape.observation import ObservationLayout
    from sb3_pmc.filters import FilterCheckpointError, PMCFilter, load_filter

    config = FugitiveConfig.from_kwargs(**SMALL)
    path = _saved_model(tmp_path, "filter", "pmc_heuristic.pt")
    th.manual_seed(1)
    PMCFilter(ObservationLayout.for_config(config), hidden=6, motion_input="estimate_last").save(
        tmp_path / "other.pt"
    )
    _, plain = evaluate.resolve_team(str(path), config, 0)
    label, swapped = evaluate.resolve_team(f"{path}@{tmp_path / 'other.pt'}", config, 0)
    assert label == "PMC(Heu)+MADDPG [filter other.pt]"
    other = load_filter(tmp_path / "other.pt")
    for e in (m for m in swapped.policy.modules() if hasattr(m, "replace_filter")):
        assert e.filter.hparams == other.hparams and not list(e.filter.parameters())
        for k, v in other.state_dict().items():
            np.testing.assert_array_equal(e.filter.state_dict()[k].numpy(), v.numpy())
    for a, b in zip(plain.policy.actor.parameters(), swapped.policy.actor.parameters(), strict=True):
        np.testing.assert_array_equal(a.detach().numpy(), b.detach().numpy())  # the networks stay
    obs = np.random.default_rng(0).random((6, plain.observation_space.shape[0]), dtype=np.float32)
    assert not np.array_equal(
        plain.predict(obs, deterministic=True)[0], swapped.predict(obs, deterministic=True)[0]
    )
    # its own filter again: the same actions
    _, same = evaluate.resolve_team(f"{path}@{tmp_path / 'pmc_heuristic.pt'}", config, 0)
    np.testing.assert_array_equal(
        plain.predict(obs, deterministic=True)[0], same.predict(obs, deterministic=True)[0]
    )
    PMCFilter(ObservationLayout.for_config(config), n_gaussians=4).save(tmp_path / "four.pt")
    with pytest.raises(
        FilterCheckpointError, match="has 4 Gaussians, the extractor's features are built for 8"
    ):
        evaluate.resolve_team(f"{path}@{tmp_path / 'four.pt'}", config, 0)
    with pytest.raises(ValueError, match="the model reads no filter"):
        evaluate.resolve_team(f"{_saved_model(tmp_path, 'base')}@{tmp_path / 'other.pt'}", config, 0)
    with pytest.raises(FileNotFoundError, match="no filter checkpoint at"):
        evaluate.resolve_team(f"{path}@{tmp_path / 'absent.pt'}", config, 0)


def test_a_filter_team_given_a_model_zip_says_the_zip_is_a_team_spec_of_its_own(tmp_path, capsys):
    from fugitive_escape.config import FugitiveConfig

    path = _saved_model(tmp_path, "base")
    for mode in ("highest-prob", "filter-search"):
        # today: "FileNotFoundError: no model at highest-prob:..." (a traceback)
        with pytest.raises(ValueError) as err:
            evaluate.resolve_team(f"{mode}:{path}", FugitiveConfig.from_kwargs(**SMALL), 0)
        assert str(err.value) == (
            f"'{mode}:{path}': {mode}: takes a filter checkpoint (.pt, e.g. {mode}:pretrained/pmc_heuristic.pt), "
            f"not the model zip {path}; a model zip is a team spec of its own: --teams {path}"
        )
    with pytest.raises(SystemExit) as exit_:
        evaluate_command.main(["--teams", f"highest-prob:{path}", "-n", "1"])
    assert exit_.value.code == 2
    assert "a model zip is a team spec of its own" in capsys.readouterr().err.splitlines()[-1]


def test_the_terminal_table_keeps_its_columns_for_a_long_team_label():
    """The shipped team's 50-character label used to push its numbers past the header's."""
    summary = {f"{m}_{s}": 0.5 for m in evaluate.METRIC_NAMES for s in ("mean", "std")}
    long_label = "PMC(Heu)+LastDet@50c+Residual(Highest-Prob)+MADDPG"
    table = evaluate.format_table(
        [{"team": long_label, "summary": summary}, {"team": "EED", "summary": summary}]
    )
    head, rule, first, second = table.splitlines()
    assert first.startswith(long_label + "  ") and second.startswith("EED ")
    end = head.index("detect. rate") + len("detect. rate")  # each value ends under its header
    assert first[end - len("0.500 ±0.500") : end] == second[end - len("0.500 ±0.500") : end] == "0.500 ±0.500"
    assert len(rule) == len(head)
