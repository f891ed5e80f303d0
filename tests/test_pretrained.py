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
env_kwargs = json.loads(sys.argv[3]) or None  # the env the card's models play (several evaders)
print(json.dumps(summarise(evaluate_policy_episodes(model, int(sys.argv[2]), EVAL_SEED, env_kwargs, progress=False))))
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
    # each folder's default model in the default run, its other seeds' with -m slow (a fresh
    # process and 5 episodes each: about 10 s)
    [
        (f, n) if n == CARDS[f]["default_model"] else pytest.param(f, n, marks=pytest.mark.slow)
        for f in FOLDERS
        for n in sorted(CARDS[f]["models"])
    ],
    ids=lambda x: getattr(x, "name", x),
)
def test_a_pretrained_agent_loads_in_a_fresh_process_and_matches_its_model_card(folder, name):
    n = 5
    out = subprocess.run(
        [sys.executable, "-c", FRESH_PROCESS, str(folder / name), str(n), json.dumps(CARDS[folder].get("env_kwargs", {}))],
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


def _flip_a_weight_byte(path: Path) -> None:
    """Change one byte inside a tensor of the torch archive ``path`` (it still loads)."""
    import struct
    import zipfile

    content = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        info = next(i for i in archive.infolist() if i.filename.endswith("/data/2"))
    start = info.header_offset
    name_len, extra_len = struct.unpack("<HH", content[start + 26 : start + 30])
    content[start + 30 + name_len + extra_len + 3] ^= 0x01
    path.write_bytes(bytes(content))


@pytest.fixture
def changed_filter(tmp_path) -> Path:
    """A copy of pretrained/ whose pmc_heuristic.pt has one byte changed (in its weights)."""
    folder = tmp_path / "pretrained"
    shutil.copytree(PRETRAINED, folder, ignore=shutil.ignore_patterns("paper"))
    _flip_a_weight_byte(folder / "pmc_heuristic.pt")
    return folder / "pmc_heuristic.pt"


def test_a_changed_byte_of_the_shipped_filter_is_refused_by_load_filter_with_both_hashes(changed_filter):
    import torch

    from sb3_pmc.common.safe_load import ShippedFileMismatch, sha256_of
    from sb3_pmc.filters import FilterCheckpointError, ShippedFilterMismatch, load_filter

    torch.load(changed_filter, weights_only=True)  # still a readable checkpoint: only the card tells
    with pytest.raises(ShippedFilterMismatch) as err:
        load_filter(changed_filter)
    assert isinstance(err.value, FilterCheckpointError) and isinstance(err.value, ShippedFileMismatch)
    message = str(err.value)
    want = f"sha256 expected {CARD['sha256']['pmc_heuristic.pt']}, got {sha256_of(changed_filter)}"
    assert message.startswith(
        f"{changed_filter} is not the file its model card {changed_filter.parent / 'model_card.json'}"
    )
    assert want in message and "\n" not in message
    # the file as shipped, copied anywhere beside its card, loads
    shutil.copy(PRETRAINED / "pmc_heuristic.pt", changed_filter)
    assert load_filter(changed_filter).arch == load_filter(PRETRAINED / "pmc_heuristic.pt").arch


def test_evaluate_and_training_refuse_a_changed_shipped_filter_in_one_line(changed_filter, tmp_path, capsys):
    import yaml

    from sb3_pmc import evaluate as evaluate_command
    from sb3_pmc.train import cli as train_cli

    with pytest.raises(SystemExit) as exit_:
        evaluate_command.main(["--teams", f"highest-prob:{changed_filter}", "-n", "1"])
    assert exit_.value.code == 2
    assert f"{changed_filter} is not the file its model card" in capsys.readouterr().err.splitlines()[-1]
    # training's filter_checkpoint
    block = {
        "n_timesteps": 16, "n_envs": 1, "learning_starts": 8, "buffer_size": 100, "batch_size": 8,
        "policy_kwargs": {"net_arch": [8], "features_extractor": {"variant": "filter",
                                                                  "filter_checkpoint": str(changed_filter)}},
    }  # fmt: skip
    conf = tmp_path / "conf.yml"
    conf.write_text(yaml.safe_dump({"FugitiveEscape-v0-PMC-Heu": block}))
    args = ["--env", "FugitiveEscape-v0-PMC-Heu", "-conf", str(conf), "-f", str(tmp_path / "logs"), "--seed", "0",
            "--eval-freq", "-1", "--save-freq", "-1", "--verbose", "0", "--no-progress"]  # fmt: skip
    with pytest.raises(SystemExit) as exit_:
        train_cli(args)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{changed_filter} is not the file its model card" in err
    assert "filter_checkpoint" in err


@pytest.mark.parametrize("loader", ["MADDPG.load", "load_maddpg"])
def test_the_learned_folder_acts_with_its_networks_alone_and_the_paper_folder_is_the_papers(loader):
    """``pretrained/learned/``: plain actors (no scripted prior added at act time), its card's
    block; ``pretrained/paper/``: the paper's PMC(Heu) observation. Both loaders read them."""
    from sb3_pmc import MADDPG
    from sb3_pmc.common.safe_load import load_maddpg

    load = MADDPG.load if loader == "MADDPG.load" else load_maddpg
    expect = {"learned": "PMC-Heu-Cloned", "paper": "PMC-Heu"}
    for sub, variant in expect.items():
        folder = PRETRAINED / sub
        assert CARDS[folder]["variant"] == variant
        for name in CARDS[folder]["models"]:
            model = load(folder / name, device="cpu")
            fx = model.actor.features_extractor
            assert not model.actor.residual and fx.prior_action is None, name
            if sub == "paper":
                assert (fx.append_last_detection, fx.offset_unit) == (False, None), name
