"""The README's main command (``make demo`` runs ``python -m sb3_pmc.demo``)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from PIL import Image

from sb3_pmc.demo import run_demo


def test_demo_writes_a_gif_and_returns_the_metrics(tmp_path):
    m = run_demo(tmp_path, seed=1, max_steps=12, every=3)
    assert set(m) >= {"detection_rate", "closest_distance", "reward", "length", "reached_hideout", "gif"}
    assert m["length"] == 12
    with Image.open(m["gif"]) as gif:
        assert gif.n_frames >= 4


@pytest.mark.slow
def test_demo_command_line_full_episode(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "sb3_pmc.demo", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "detection rate" in out and "GIF of the map" in out
    assert (tmp_path / "episode_heuristic_seed0.gif").is_file()
