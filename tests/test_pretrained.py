"""The shipped agents in ``pretrained/``: they load in a fresh process with the SB3 API, act,
and evaluate as their model card says."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_pmc import enjoy as enjoy_command

PRETRAINED = Path(__file__).resolve().parent.parent / "pretrained"
CARD = json.loads((PRETRAINED / "model_card.json").read_text())
#: every shipped folder: pretrained/ and any subfolder with a model card of its own
FOLDERS = [PRETRAINED, *sorted(d for d in PRETRAINED.iterdir() if (d / "model_card.json").is_file())]
CARDS = {f: json.loads((f / "model_card.json").read_text()) for f in FOLDERS}

FRESH_PROCESS = """
import json, sys
from sb3_pmc import MADDPG
from sb3_pmc.common.evaluation import EVAL_SEED, evaluate_policy_episodes, summarise
model = MADDPG.load(sys.argv[1], device="cpu")
print(json.dumps(summarise(evaluate_policy_episodes(model, int(sys.argv[2]), EVAL_SEED, progress=False))))
"""


def test_the_folder_is_small_and_holds_the_filter_the_models_and_the_card():
    names = {p.name for p in PRETRAINED.iterdir()}
    assert {"pmc_heuristic.pt", "FugitiveEscape-v0.zip", "MODEL_CARD.md", "model_card.json"} <= names
    assert len(CARD["models"]) >= 3  # one per training seed
    assert sum(p.stat().st_size for p in PRETRAINED.rglob("*") if p.is_file()) < 30e6


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda f: f.name)
def test_the_card_records_the_sha256_of_every_shipped_file(folder):
    from sb3_pmc.common.safe_load import sha256_of, verify_shipped
    from sb3_pmc.paper.table3 import shipped_files

    card = CARDS[folder]
    assert set(card["sha256"]) == set(shipped_files(card)) >= {card["filter"], *card["models"]}
    for name, digest in card["sha256"].items():
        assert sha256_of(folder / name) == digest == verify_shipped(folder / name), name
    assert all(digest in (folder / "MODEL_CARD.md").read_text() for digest in card["sha256"].values())


@pytest.mark.parametrize(
    "folder, name",
    [(f, n) for f in FOLDERS for n in sorted(CARDS[f]["models"])],
    ids=lambda x: getattr(x, "name", x),
)
def test_a_pretrained_agent_loads_in_a_fresh_process_and_matches_its_model_card(folder, name):
    n = 5
    out = subprocess.run(
        [sys.executable, "-c", FRESH_PROCESS, str(folder / name), str(n)],
        capture_output=True, text=True, check=True, cwd="/",  # no repo files but the zip
    ).stdout  # fmt: skip
    got = json.loads(out.splitlines()[-1])
    card = CARDS[folder]["models"][name]
    # the same 5 episodes the card recorded: they reproduce bit for bit here, so every number
    # (means and stds of every metric) must agree to 1e-9 (float noise across platforms only)
    assert got == pytest.approx(card["first_5_episodes"], rel=1e-9, abs=1e-12)
    assert got["episodes"] == card["first_5_episodes"]["episodes"] == n


def test_enjoy_plays_the_pretrained_folder(tmp_path, capsys):
    results = enjoy_command.main(
        ["--algo", "maddpg", "--env", "FugitiveEscape-v0", "-f", str(PRETRAINED), "--gif", str(tmp_path / "e.gif"),
         "-n", "40", "--gif-every", "10"]
    )  # fmt: skip
    assert results == [None]  # stopped by -n before the end
    assert (tmp_path / "e.gif").is_file()
    assert "Loaded" in capsys.readouterr().out


def test_enjoy_writes_its_gif_under_the_working_directory_never_into_the_model_folder(tmp_path, monkeypatch):
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(PRETRAINED / "FugitiveEscape-v0.zip", models)
    monkeypatch.chdir(tmp_path)
    flags = ["-f", "models", "-n", "4", "--gif-every", "2"]
    enjoy_command.main(flags)
    assert (tmp_path / "videos" / "models" / "FugitiveEscape-v0_seed100000.gif").is_file()
    enjoy_command.main([*flags, "-o", str(tmp_path / "out"), "--seed", "7"])
    assert (tmp_path / "out" / "models" / "FugitiveEscape-v0_seed7.gif").is_file()
    assert [p.name for p in models.iterdir()] == ["FugitiveEscape-v0.zip"]  # nothing written beside the model
