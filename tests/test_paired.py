"""``python -m sb3_pmc.paired``: an evaluation's teams against a reference, episode by episode."""

from __future__ import annotations

import json

import pytest

from sb3_pmc import paired as command
from sb3_pmc.evaluation.paired import paired_rows, sign_test_p


def _evaluation(**teams: list[float]) -> dict:
    rows = [
        {"team": t, "summary": {"episodes": len(d)}, "episodes": [{"detection_rate": x} for x in d]}
        for t, d in teams.items()
    ]
    prov = {
        "command": "python -m sb3_pmc.evaluate ...",
        "git_revision": "abc",
        "machine": "m",
        "date_utc": "d",
    }
    return {"provenance": prov, "first_seed": 200020, "rows": rows}


def test_the_sign_test_of_known_splits():
    assert sign_test_p(5, 0) == pytest.approx(2 / 32)
    assert sign_test_p(0, 5) == pytest.approx(2 / 32)
    assert sign_test_p(3, 3) == 1.0 and sign_test_p(0, 0) == 1.0
    assert sign_test_p(9, 1) == pytest.approx(2 * 11 / 1024)


def test_each_team_against_the_reference_on_the_same_episodes():
    ev = _evaluation(rule=[0.5, 0.8, 0.9, 0.2], team=[0.6, 0.8, 0.95, 0.1], same=[0.5, 0.8, 0.9, 0.2])
    rows = paired_rows(ev, "rule")
    assert [r["team"] for r in rows] == ["team", "same"]
    team, same = rows
    assert (team["better"], team["worse"], team["ties"], team["episodes"]) == (2, 1, 1, 4)
    assert team["mean_difference"] == pytest.approx((0.1 + 0 + 0.05 - 0.1) / 4)
    diffs = [0.1, 0.0, 0.05, -0.1]
    mean = sum(diffs) / 4
    se = (sum((d - mean) ** 2 for d in diffs) / 3) ** 0.5 / 2
    assert team["standard_error"] == pytest.approx(se)
    assert team["sign_test_p"] == pytest.approx(sign_test_p(2, 1))
    assert (same["better"], same["worse"], same["ties"], same["mean_difference"]) == (0, 0, 4, 0.0)


def test_a_missing_reference_or_unpaired_rows_are_refused_by_name():
    with pytest.raises(ValueError, match="no team 'oracle' in the evaluation; its teams: rule, team"):
        paired_rows(_evaluation(rule=[0.5], team=[0.6]), "oracle")
    with pytest.raises(ValueError, match="'team' ran 1 episodes, 'rule' 2: not paired"):
        paired_rows(_evaluation(rule=[0.5, 0.6], team=[0.6]), "rule")


def test_the_command_prints_and_writes_the_table(tmp_path, capsys):
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(_evaluation(rule=[0.5, 0.8], team=[0.6, 0.9])))
    out = tmp_path / "paired.md"
    command.main([str(path), "--reference", "rule", "team", "--out", str(out)])
    printed = capsys.readouterr().out
    assert "against rule:" in printed and "+0.1000" in printed and "more 2, less 0, same 0" in printed
    assert "against team:" in printed and "-0.1000" in printed
    text = out.read_text()
    assert text.startswith("# Detection rate against reference teams, episode by episode\n\nCommand: `")
    assert "## Against rule\n\n| team | episodes |" in text and "## Against team\n" in text
    assert "| team | 2 | +0.1000 | 0.0000 | 2 / 0 / 0 | 0.5 |" in text
    assert "| rule | 2 | -0.1000 | 0.0000 | 0 / 2 / 0 | 0.5 |" in text
    assert (
        "The evaluation: `python -m sb3_pmc.evaluate ...` at git `abc` (d); 2 episodes from seed 200020"
        in text
    )


@pytest.mark.parametrize("content", [None, "not json", "{}"])
def test_a_missing_or_wrong_file_is_one_line(tmp_path, capsys, content):
    path = tmp_path / "eval.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(SystemExit) as stop:
        command.main([str(path), "--reference", "rule"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert str(path) in err and ("no such file" in err or "is not an evaluation's JSON" in err)
