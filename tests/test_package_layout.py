"""The package's shape: commands at the top, libraries in subpackages that never import them."""

from __future__ import annotations

import ast
import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import sb3_pmc
from sb3_pmc import _legacy
from sb3_pmc.__main__ import COMMANDS

PACKAGE = Path(sb3_pmc.__file__).parent
#: top-level modules that are not commands
INFRASTRUCTURE = {"__init__", "__main__", "_legacy", "version"}
COMMAND_MODULES = {p.stem for p in PACKAGE.glob("*.py")} - INFRASTRUCTURE


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports (``from a import b`` counts as ``a`` and ``a.b``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def test_every_top_level_module_is_a_command_of_python_m_sb3_pmc():
    assert {module.split(".")[1] for module, _ in COMMANDS.values()} == COMMAND_MODULES
    for module, _ in COMMANDS.values():
        assert callable(importlib.import_module(module).main)


@pytest.mark.parametrize("library", sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.glob("*/*.py")))
def test_no_library_module_imports_a_command(library):
    commands = {f"sb3_pmc.{m}" for m in COMMAND_MODULES} | set(_legacy.MOVED)
    assert not _imports(PACKAGE / library) & commands


def test_the_algorithm_knows_no_env_and_the_env_knows_no_sb3_pmc():
    for path in (PACKAGE / "maddpg").glob("*.py"):
        assert not {m for m in _imports(path) if m.split(".")[0] == "fugitive_escape"}, path.name
    import fugitive_escape

    for path in Path(fugitive_escape.__file__).parent.glob("*.py"):
        assert not {m for m in _imports(path) if m.split(".")[0] == "sb3_pmc"}, path.name


@pytest.mark.parametrize("old", sorted(_legacy.MOVED))
def test_a_moved_module_keeps_its_old_import_path(old):
    new = importlib.import_module(_legacy.MOVED[old])
    assert importlib.import_module(old) is new
    assert new.__spec__.name == _legacy.MOVED[old]  # the alias does not rename the module


def test_python_m_sb3_pmc_lists_and_runs_commands():
    run = [sys.executable, "-m", "sb3_pmc"]
    listed = subprocess.run(run, capture_output=True, text=True, check=True).stdout
    assert all(f"  {name} " in listed for name in COMMANDS)
    helped = subprocess.run([*run, "evaluate", "--help"], capture_output=True, text=True, check=True).stdout
    assert "--teams" in helped
    bad = subprocess.run([*run, "trian"], capture_output=True, text=True)
    assert bad.returncode != 0 and "unknown command 'trian'" in bad.stderr


def test_no_public_name_shadows_one_of_sb3s():
    import stable_baselines3.common.callbacks as sb3_callbacks
    import stable_baselines3.common.env_util as sb3_env_util

    import sb3_pmc.common.vec_env as vec_env
    import sb3_pmc.zoo.callbacks as callbacks

    sb3_names = set(dir(sb3_callbacks)) | set(dir(sb3_env_util))
    ours = {
        name
        for module in (vec_env, callbacks)
        for name, value in vars(module).items()
        if not name.startswith("_")
        and (inspect.isclass(value) or inspect.isfunction(value))
        and value.__module__.startswith("sb3_pmc")
    }
    assert not ours & sb3_names
    with pytest.warns(DeprecationWarning, match="make_parallel_vec_env"):
        assert vec_env.make_vec_env is vec_env.make_parallel_vec_env
