"""The oracle reference team (told the evader's true position, not observation-only): its
actions, how the evaluation harness hands it the position (and to no other team), its spec
and label, and its reference row in Table 3 and the generalisation grid."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import fugitive_escape
from sb3_pmc import evaluate as evaluate_command
from sb3_pmc.common import evaluation
from sb3_pmc.common.provenance import provenance
from sb3_pmc.paper import table3
from sb3_pmc.paper.generalisation import grid_markdown, run_grid
from sb3_pmc.teams import ORACLE_LABEL, HeuristicTeam, OracleTeam, config_of, make_team

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"max_timesteps": 60}


def _reset(seed: int):
    env = fugitive_escape.parallel_env()
    obs, infos = env.reset(seed=seed)
    batch = np.stack([obs[a] for a in env.possible_agents])
    return env, batch, np.asarray(infos[env.possible_agents[0]]["evader_position"], dtype=np.float64)


# -- the team ----------------------------------------------------------------------------
def test_the_oracle_drives_every_searcher_at_full_speed_straight_at_the_true_position():
    env, batch, evader = _reset(2)  # seed 2: no mountain between any searcher and the evader
    own = env.world.positions.astype(np.float64)
    team = OracleTeam(config_of(env), seed=0)
    team.observe_true_state(evader[None])
    actions, _ = team.predict(batch, episode_start=np.array([True]))
    offset = evader - own
    expected = offset / np.linalg.norm(offset, axis=1, keepdims=True)  # all farther than a step
    np.testing.assert_allclose(actions, expected.astype(np.float32), rtol=0, atol=1e-6)


def test_the_oracle_lands_on_a_position_within_reach_and_detours_a_mountain_in_the_way():
    env, batch, _ = _reset(2)
    own = env.world.positions.astype(np.float64)
    team = OracleTeam(config_of(env), seed=0)
    target = own[0] + np.array([6.0, -8.0])  # 10 cells from search party 0, which moves 20
    team.observe_true_state(target[None])
    actions, _ = team.predict(batch, episode_start=np.array([True]))
    np.testing.assert_allclose(actions[0], [0.3, -0.4], rtol=0, atol=1e-6)
    # seed 0: the straight line of searcher 3 crosses the mountain, the others' do not
    env, batch, evader = _reset(0)
    own = env.world.positions.astype(np.float64)
    team.observe_true_state(evader[None])
    actions, _ = team.predict(batch, episode_start=np.array([True]))
    offset = evader - own
    straight = offset / np.linalg.norm(offset, axis=1, keepdims=True)
    free = [0, 1, 2, 4, 5]
    np.testing.assert_allclose(actions[free], straight[free].astype(np.float32), rtol=0, atol=1e-6)
    assert np.linalg.norm(actions[3] - straight[3]) > 0.1  # heads for a detour corner
    assert np.linalg.norm(actions[3]) == pytest.approx(1.0, abs=1e-6)  # still at full speed


def test_the_oracle_refuses_to_act_without_a_fresh_true_position():
    env, batch, evader = _reset(2)
    team = OracleTeam(config_of(env), seed=0)
    with pytest.raises(ValueError, match="needs the evader's true position before every predict"):
        team.predict(batch)
    team.observe_true_state(evader[None])
    team.predict(batch)
    with pytest.raises(ValueError, match="needs the evader's true position before every predict"):
        team.predict(batch)  # a position serves one step only
    team.observe_true_state(np.stack([evader, evader]))
    with pytest.raises(ValueError, match="position for 2 copies, the observation holds 1"):
        team.predict(batch)
    with pytest.raises(ValueError, match=r"shape \(n_copies, 2\)"):
        team.observe_true_state(evader)
    with pytest.raises(ValueError, match="unknown team 'oracle'"):
        make_team("oracle", env)  # not a scripted search team: no warm-up, no make_team


def test_the_oracle_detects_far_more_than_random_on_short_fixed_seed_episodes():
    oracle, random = evaluation.evaluate_teams(["oracle", "random"], 3, env_kwargs=SHORT, progress=False)
    got = [e["detection_rate"] for e in oracle["episodes"]]
    assert [e["seed"] for e in oracle["episodes"]] == [e["seed"] for e in random["episodes"]]
    assert min(got) > 0.3 and max(e["detection_rate"] for e in random["episodes"]) < 0.05, got


# -- the harness: the true position reaches only the team that asks --------------------
class _Spy(OracleTeam):
    """The oracle, recording what it is given and sees at every call."""

    def __init__(self, config):
        super().__init__(config, seed=0)
        self.given: list[np.ndarray] = []
        self.seen: list[np.ndarray] = []

    def observe_true_state(self, evader_position):
        self.given.append(np.array(evader_position))
        super().observe_true_state(evader_position)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(observation))
        return super().predict(observation, state, episode_start, deterministic)


class _Blind(HeuristicTeam):
    """An observation-only team that would accept a position if it were offered one."""

    calls = 0

    def observe_true_state(self, evader_position):
        type(self).calls += 1


def test_the_harness_gives_the_true_position_before_every_step_to_a_team_that_asks_only():
    env = fugitive_escape.parallel_env()
    config, n = config_of(env), len(env.possible_agents)
    spy = _Spy(config)
    infos_seen: list[list[dict]] = []
    episodes = evaluation.evaluate_policy_episodes(
        spy, 2, batch=2, progress=False, on_step=lambda _obs, infos: infos_seen.append(infos)
    )
    lengths = [e["length"] for e in episodes]
    assert lengths[0] != lengths[1]  # one copy goes on after the other's episode ended
    assert len(spy.given) == len(spy.seen) == max(lengths)
    layout = spy.layout
    for k, (given, obs) in enumerate(zip(spy.given, spy.seen, strict=True)):
        assert given.shape == (2, 2)
        live = [c for c in range(2) if k <= lengths[c]]
        assert len(infos_seen[k]) == len(live) * n
        for j, c in enumerate(live):  # what the env's infos said of the step before this call
            if k < lengths[c]:
                np.testing.assert_array_equal(given[c], infos_seen[k][j * n]["evader_position"])
        # the first call of an episode (and of the one after an ended episode): its start
        for c in range(2):
            if k == 0 or k == lengths[c]:
                start = layout.get(obs[c * n], "evader_start") * config.map_size
                np.testing.assert_allclose(given[c], start, rtol=0, atol=1e-2)
    # after the shorter episode's end: the next episode's start, not the ended one's last position
    short = int(np.argmin(lengths))
    end = infos_seen[lengths[short]][short * n]
    assert "episode_metrics" in end and not np.array_equal(
        spy.given[lengths[short]][short], end["evader_position"]
    )

    _Blind.calls = 0
    blind = _Blind(config, seed=0)
    assert evaluation.needs_true_state(spy) and not evaluation.needs_true_state(blind)
    assert evaluation.evaluate_policy_episodes(
        blind, 2, batch=2, progress=False
    ) == evaluation.evaluate_policy_episodes(HeuristicTeam(config, seed=0), 2, batch=2, progress=False)
    assert _Blind.calls == 0


def test_other_teams_rows_are_bit_identical_beside_the_oracle():
    """The committed Table 3's Heuristic and PMC(Heu)+Highest-Prob episodes (the first two),
    evaluated after the oracle in one call: every episode's metrics the same to the bit, and
    only the oracle's row carries the reference mark."""
    committed = json.loads((ROOT / "results" / "table3.json").read_text())["rows"]
    specs = ["oracle", "heuristic", "highest-prob:pretrained/pmc_heuristic.pt"]
    rows = evaluation.evaluate_teams(specs, 2, progress=False)
    assert [r["team"] for r in rows] == [ORACLE_LABEL, "Heuristic", "PMC(Heu)+Highest-Prob"]
    for row, index in zip(rows[1:], (0, 2), strict=True):
        assert committed[index]["team"] == row["team"]
        assert row["episodes"] == committed[index]["episodes"][:2]
        assert "reference" not in row and set(row) == {"team", "spec", "summary", "episodes"}
    assert rows[0]["reference"] == evaluation.REFERENCE_NOTE


def test_a_diagnostic_wrapper_passes_the_true_position_on_to_the_oracle():
    from sb3_pmc.common.diagnostics import ActionOverride

    class Unchanged(ActionOverride):
        def override(self, obs, ids):
            return np.zeros(len(obs), dtype=bool), np.zeros((len(obs), 2), dtype=np.float32)

    config = config_of(fugitive_escape.parallel_env(**SHORT))
    wrapped = Unchanged(OracleTeam(config, seed=0), config)
    assert evaluation.needs_true_state(wrapped)
    alone = evaluation.evaluate_policy_episodes(
        OracleTeam(config, seed=0), 2, env_kwargs=SHORT, progress=False
    )
    assert evaluation.evaluate_policy_episodes(wrapped, 2, env_kwargs=SHORT, progress=False) == alone
    assert not evaluation.needs_true_state(Unchanged(HeuristicTeam(config, seed=0), config))


# -- spec, label, tables -----------------------------------------------------------------
def test_the_oracle_spec_resolves_to_a_row_labelled_not_observation_only(capsys):
    config = config_of(fugitive_escape.parallel_env())
    label, team = evaluation.resolve_team("oracle", config, 0)
    assert isinstance(team, OracleTeam) and team.needs_true_state
    assert label == ORACLE_LABEL == "Oracle (true evader position; not observation-only)"
    # renamed, the row still says what it is
    (row,) = evaluation.evaluate_teams(["Ceiling=oracle"], 1, env_kwargs={"max_timesteps": 5}, progress=False)
    assert row["team"] == "Ceiling" and row["reference"] == evaluation.REFERENCE_NOTE
    md = evaluation.to_markdown([row], provenance())
    assert f"Reference row Ceiling: {evaluation.REFERENCE_NOTE}." in md
    with pytest.raises(ValueError, match="oracle \\(told the evader's true position\\)"):
        evaluation.resolve_team("oracel", config, 0)
    with pytest.raises(SystemExit):
        evaluate_command.main(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "oracle a reference, NOT observation-only" in help_text


def test_the_oracle_renders_a_gif_of_the_tables_first_episode(tmp_path):
    config = config_of(fugitive_escape.parallel_env())
    path = evaluation.render_first_episode("oracle", config, SHORT, evaluation.EVAL_SEED, 0, tmp_path)
    assert path.is_file() and path.stat().st_size > 1000


def test_table3_ends_with_the_oracle_reference_row_left_out_of_the_claims(monkeypatch, tmp_path):
    asked = []

    def fake(specs, n_episodes, progress=True, env_kwargs=None):
        asked.append(list(specs))
        return [
            {"team": ORACLE_LABEL, "summary": _summary(0.9), "reference": evaluation.REFERENCE_NOTE}
            if s == "oracle"
            else {"team": s, "summary": _summary(0.5)}
            for s in specs
        ]

    monkeypatch.setattr(table3, "evaluate_teams", fake)
    runs = [{"variant": "PMC-Heu", "seed": 1, "episodes": [_episode(0.6)]}]
    rows = table3.stage_evaluation(tmp_path, runs, 1, progress=False)
    assert asked[-1] == ["oracle"] and "oracle" not in asked[0]
    assert [r["team"] for r in rows][-2:] == ["PMC(Heu)+MADDPG", ORACLE_LABEL]
    claims = table3.claim_check(rows)
    assert claims[0].startswith("Best detection rate: PMC(Heu)+MADDPG (0.600)")
    result = {
        "provenance": provenance(), "budget": 0.2, "train_env_steps": 1, "seeds": [1], "episodes": 1,
        "rows": rows, "claims": claims, "stage_wall_s": {},
    }  # fmt: skip
    md = table3.table_markdown(result)
    assert f"| {ORACLE_LABEL} | 0.900 ± 0.000 | — |" in md
    assert f"Reference row {ORACLE_LABEL}: {evaluation.REFERENCE_NOTE}." in md


def test_the_generalisation_grid_has_the_oracle_as_a_marked_reference_row(monkeypatch, tmp_path):
    grid = run_grid(["heuristic", "oracle"], ["trained", "map 1"], 1, {"max_timesteps": 30}, progress=False)
    assert grid["teams"] == ["Heuristic", ORACLE_LABEL]
    assert grid["reference"] == {ORACLE_LABEL: evaluation.REFERENCE_NOTE}
    assert all("summary" in grid["cells"][c][ORACLE_LABEL] for c in grid["conditions"])
    md = grid_markdown(grid, provenance())
    assert f"| {ORACLE_LABEL} | " in md and f"Reference row {ORACLE_LABEL}: " in md
    assert "Reference row Heuristic" not in md
    # the command's default rows end with it
    from sb3_pmc import generalisation as cli

    teams = []
    monkeypatch.setattr(cli, "run_grid", lambda t, *a, **k: teams.append(t) or {})
    monkeypatch.setattr(cli, "write_grid", lambda grid, out: [])
    cli.main(["--out", str(tmp_path / "grid")])
    assert teams[0][-1] == "oracle"


def _summary(dr: float) -> dict[str, float]:
    return evaluation.summarise([_episode(dr)])


def _episode(dr: float) -> dict[str, float]:
    return {
        "detection_rate": dr,
        "closest_distance": 0.1,
        "reward": 1.0,
        "length": 100,
        "reached_hideout": True,
    }
