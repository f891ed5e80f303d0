"""The README's Python snippets run as written: each one on its own, in a fresh interpreter,
from the repository root (as a reader pastes it), never concatenated with the others."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def python_snippets(text: str) -> list[str]:
    """The ```python blocks of a markdown text, in order."""
    return re.findall(r"```python\n(.*?)```", text, re.S)


#: per snippet (found by a line it holds): a check appended to it, run in the same process
CHECKS = {
    'MADDPG.load("pretrained/FugitiveEscape-v0.zip"': (
        "assert not env.agents; assert 'detection_rate' in infos['party_0']['episode_metrics']"
    ),
    "sac = SAC(": "assert sac.num_timesteps == 300",
    "class ToLastDetection": (
        "s = summarise(evaluate_policy_episodes(team, n_episodes=1, progress=False)); "
        "assert s['episodes'] == 1 and 0 <= s['detection_rate_mean'] <= 1"
    ),
    "venv = make_parallel_vec_env(n_copies=8, seed=0)  # row i:": (
        "assert actions.shape == (48, 2) and len(infos) == 48 and rewards.shape == (48,)"
    ),
    "model = MADDPG(": "assert actions.shape == (48, 2); assert model.num_timesteps >= 6 * 200",
}


def _check_for(snippet: str) -> str:
    found = [check for marker, check in CHECKS.items() if marker in snippet]
    assert len(found) == 1, f"no (or more than one) check for the README snippet:\n{snippet[:300]}"
    return found[0]


def test_every_readme_snippet_has_a_check():
    snippets = python_snippets(README.read_text())
    assert len(snippets) == len(CHECKS)
    for snippet in snippets:
        _check_for(snippet)


@pytest.mark.parametrize("index", range(len(python_snippets(README.read_text()))))
def test_readme_snippet_runs_alone_in_a_fresh_interpreter(index, tmp_path):
    snippet = python_snippets(README.read_text())[index]
    script = tmp_path / f"snippet_{index}.py"
    script.write_text(snippet + "\n" + _check_for(snippet) + "\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, (
        f"README snippet {index} failed:\n{snippet}\n--- stderr ---\n{proc.stderr[-3000:]}"
    )


def test_the_snippet_test_catches_a_snippet_that_needs_another_one(tmp_path):
    """The way journey 5 used to fail: a name defined only in an earlier snippet."""
    script = tmp_path / "s.py"
    script.write_text("team = object()\nprint(env.layout)\n")
    proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode != 0 and "NameError" in proc.stderr


def test_readme_names_the_main_and_the_reproduction_commands():
    text = README.read_text()
    assert "make demo" in text and "python -m sb3_pmc.reproduce" in text
    for journey in ("Train from YAML", "TensorBoard", "MADDPG.load", "features extractor", "custom team"):
        assert journey in text, journey


def test_readme_names_the_two_setup_commands():
    text = README.read_text()
    assert "make demo" in text and "make test" in text
    ci = (README.parent / ".ci" / "run").read_text()
    assert "make test" in ci


def test_every_snippet_that_runs_a_network_sets_one_torch_thread():
    """The README says the snippets call ``torch.set_num_threads(1)``: journey 3 without it
    took 21 s instead of 7 s here."""
    for snippet in python_snippets(README.read_text()):
        if any(name in snippet for name in ("MADDPG", "SAC(", "FilterFeaturesExtractor")):
            assert "torch.set_num_threads(1)" in snippet, snippet[:300]


def _table_rows(text: str, heading: str) -> list[list[str]]:
    """The cells of the first markdown table after the paragraph that starts with ``heading``."""
    lines = text[text.index(heading) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start + 2 :]:  # past the header and its rule
        if not line.startswith("|"):
            break
        rows.append([c.strip().replace("**", "") for c in line.strip().strip("|").split("|")])
    return rows


def _pm(mean: float, std: float, digits: int) -> str:
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def test_readme_table3_rounds_the_committed_numbers():
    """Each Table 3 row of the README reads ``results/table3.json`` rounded once (the README
    used to print FC(Random)'s 0.1150 as 0.12, a rounding of the rounded 0.115)."""
    import json

    table = json.loads((ROOT / "results" / "table3.json").read_text())
    summaries = {row["team"]: row["summary"] for row in table["rows"]}
    rows = _table_rows(README.read_text(), "**Table 3**")
    assert len(rows) == len(summaries)
    for cells in rows:
        team = cells[0].split(" (")[0]
        s = summaries[team] if team in summaries else summaries[cells[0]]  # a label with "(" itself
        assert cells[1] == _pm(s["detection_rate_mean"], s["detection_rate_std"], 2), team
        seeds = (
            "–" if "seeds" not in s else _pm(s["seed_detection_rate_mean"], s["seed_detection_rate_std"], 3)
        )
        assert cells[2] == seeds, team
        assert cells[3] == _pm(s["closest_distance_mean"], s["closest_distance_std"], 3), team


def test_readme_learning_ablation_rounds_the_committed_numbers():
    """Each row of the README's learning-ablation table names its config and reads
    ``results/learning_ablation.json`` rounded once (``lead_residual``'s final 0.6547 used
    to be printed 0.66)."""
    import json

    ablation = json.loads((ROOT / "results" / "learning_ablation.json").read_text())
    records = {row["config"]: row for row in ablation["rows"]}
    rows = _table_rows(README.read_text(), "**Learning: what makes the learned team track**")
    assert rows
    for cells in rows:
        config = cells[1].strip("`")
        r = records[config]
        assert cells[2] == str(r["seeds"]), config
        assert cells[3] == _pm(r["final_detection_rate_mean"], r["final_detection_rate_std"], 2), config
        assert cells[4] == _pm(r["best_detection_rate_mean"], r["best_detection_rate_std"], 2), config
