"""The README's main command (``make demo`` runs ``python -m sb3_pmc.demo``)."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
from PIL import Image

from sb3_pmc.common.safe_load import ShippedFileMismatch
from sb3_pmc.demo import main
from sb3_pmc.paper.demo import DEFAULT_FILTER, DEFAULT_MODEL, run_demo


def test_demo_compares_the_pretrained_team_with_heuristic_and_eed(tmp_path):
    import json

    r = run_demo(tmp_path, episodes=2, replay_steps=20, progress=False)
    shipped = json.loads((DEFAULT_MODEL.parent / "model_card.json").read_text())["row"][
        "team"
    ]  # Table 3 label
    assert [row["team"] for row in r["rows"]] == [shipped, "Heuristic", "EED"]
    assert all(row["summary"]["episodes"] == 2 for row in r["rows"])
    table = r["table"].read_text()
    assert shipped in table and "0.52 ± 0.28" in table  # the paper's Heuristic row beside ours
    with Image.open(r["bars"]) as bars:
        assert bars.size[0] > 300
    with Image.open(r["gif"]) as gif:
        assert gif.n_frames == 11  # the reset frame and every 2nd of 20 steps
    with Image.open(r["strip"]) as strip:
        assert strip.size[0] > strip.size[1]  # three frames wide, two teams high


def test_demo_without_the_model_says_where_it_looked(tmp_path):
    with pytest.raises(FileNotFoundError, match="no pretrained model at"):
        run_demo(tmp_path, model=tmp_path / "absent.zip")


def test_demo_refuses_a_model_or_filter_that_is_not_the_shipped_file(tmp_path, capsys):
    ship = tmp_path / "pretrained"
    ship.mkdir()
    for p in (DEFAULT_MODEL, DEFAULT_FILTER, DEFAULT_MODEL.parent / "model_card.json"):
        shutil.copy(p, ship)
    model, filt = ship / DEFAULT_MODEL.name, ship / DEFAULT_FILTER.name
    filt.write_bytes(filt.read_bytes() + b"\0")  # damaged
    with pytest.raises(ShippedFileMismatch, match=r"pmc_heuristic\.pt is not the file its model card"):
        run_demo(tmp_path / "out", model=model, filter_checkpoint=filt)
    shutil.copy(DEFAULT_MODEL.parent / "FugitiveEscape-v0_seed2000.zip", model)  # swapped
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "out"), "--model", str(model)])
    err = capsys.readouterr().err
    assert "FugitiveEscape-v0.zip is not the file its model card" in err and "sha256 expected" in err
    assert not (tmp_path / "out").exists()  # refused before any work


@pytest.mark.slow
def test_demo_command_line_default(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "sb3_pmc.demo", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    import json

    shipped_row = json.loads((DEFAULT_MODEL.parent / "model_card.json").read_text())["row"]["team"]
    # the shipped team under its Table 3 row's name (it used to look for the paper's row,
    # shipped before the residual team)
    assert f"\n{shipped_row}  " in out and "replay GIF" in out and "bar chart" in out
    for name in ("table.md", "bars.png", "replay.gif", "replay_strip.png"):
        assert (tmp_path / name).is_file(), name
    assert DEFAULT_MODEL.is_file()
