"""The README's Python snippets run as written."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_snippets_run(monkeypatch):
    monkeypatch.chdir(README.parent)  # the snippets name pretrained/ relative to the repo
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks
    namespace: dict = {}
    exec(compile("\n".join(blocks), str(README), "exec"), namespace)  # our own README, not input
    assert namespace["actions"].shape == (48, 2)  # 8 copies x 6 agents
    assert len(namespace["infos"]) == 48
    assert namespace["sac"].num_timesteps == 300  # journey 4: SAC with the filter extractor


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
