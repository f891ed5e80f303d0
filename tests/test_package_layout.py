"""The package's shape: commands at the top, libraries in subpackages that never import them,
the subpackages in layers that import only the layers below (docs/design.md draws them)."""

from __future__ import annotations

import ast
import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import fugitive_escape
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


#: the subpackages from the bottom up: each imports only those before it (and the
#: infrastructure modules ``version`` / the package root); docs/design.md draws this order
LAYERS = ("common", "teams", "data", "filters", "features", "maddpg", "evaluation", "zoo", "paper")
#: imports that go against the layers or close a circle, each with why it stays for now: none
#: left (filters/ took zoo/schema.py, now common/schema.py, and filters/base.py imported the
#: package that imported it; the filter-fit records are keyed by what the filters do,
#: sb3_pmc.filters.probe, not by their text, so such edits refit nothing)
KNOWN_EXCEPTIONS: set[tuple[str, str]] = set()


def _module_name(path: Path) -> str:
    parts = ["sb3_pmc", *path.relative_to(PACKAGE).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _import_graph() -> dict[str, set[tuple[str, str]]]:
    """module -> ``(module it imports, name it takes)``, every ``import`` counted (function-local
    ones too); ``from a import b`` is the module ``a.b`` when there is one, else name ``b`` of ``a``."""
    graph: dict[str, set[tuple[str, str]]] = {}
    for name, path in MODULES.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: set[tuple[str, str]] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                edges |= {(a.name, "") for a in node.names if a.name in MODULES}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, *([node.module] if node.module else [])])
                for a in node.names:
                    if f"{base}.{a.name}" in MODULES:
                        edges.add((f"{base}.{a.name}", ""))
                    elif base in MODULES:
                        edges.add((base, a.name))
        graph[name] = {(m, n) for m, n in edges if m != name}
    return graph


GRAPH = _import_graph()


def _layer(module: str) -> str | None:
    """The subpackage of ``module`` (``None``: a top-level module or the package root)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and (PACKAGE / parts[1]).is_dir() else None


def test_every_subpackage_has_a_layer():
    assert {p.parent.name for p in PACKAGE.glob("*/__init__.py")} == set(LAYERS)


def test_common_imports_no_other_subpackage():
    up = {(m, t) for m, edges in GRAPH.items() if _layer(m) == "common" for t, _ in edges}
    assert not {(m, t) for m, t in up if _layer(t) not in ("common", None)}


def test_a_subpackage_imports_only_the_layers_below_it():
    wrong = {
        (m, t)
        for m, edges in GRAPH.items()
        for t, _ in edges
        if _layer(m) and _layer(t) and LAYERS.index(_layer(t)) > LAYERS.index(_layer(m))
    }
    assert wrong <= KNOWN_EXCEPTIONS, sorted(wrong - KNOWN_EXCEPTIONS)


def test_no_import_circle_between_modules():
    graph = {m: {t for t, _ in edges if (m, t) not in KNOWN_EXCEPTIONS} for m, edges in GRAPH.items()}
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> None:
        if module in path:
            raise AssertionError(" -> ".join([*path[path.index(module) :], module]))
        if module in done:
            return
        for target in sorted(graph[module]):
            visit(target, [*path, module])
        done.add(module)

    for module in sorted(graph):
        visit(module, [])


def _private_attributes(path: Path) -> set[str]:
    """``module._name`` read through a module this file imports (``import a.b as m``, ``from a
    import b`` where ``a.b`` is a module), as ``"a.b._name"``; dunders are public."""
    tree = ast.parse(path.read_text())
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            aliases |= {a.asname: a.name for a in node.names if a.asname and a.name in MODULES}
        elif isinstance(node, ast.ImportFrom) and node.module:
            aliases |= {
                a.asname or a.name: f"{node.module}.{a.name}"
                for a in node.names
                if f"{node.module}.{a.name}" in MODULES
            }
    return {
        f"{aliases[node.value.id]}.{node.attr}"
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and isinstance(node.value, ast.Name)
        and node.value.id in aliases
        and node.attr.startswith("_")
        and not node.attr.startswith("__")
    }


def test_no_module_takes_a_private_name_of_another():
    imported = {
        (m, t, n)
        for m, edges in GRAPH.items()
        for t, n in edges
        if n.startswith("_") and not n.startswith("__")
    }
    assert not imported
    read = {m: _private_attributes(p) for m, p in MODULES.items()}
    assert not {m: names for m, names in read.items() if names}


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


#: the most lines a function of the library may have (signature and docstring included)
MAX_FUNCTION_LINES = 80
#: the env's modules (the package imported, so the code under test is the one measured),
#: held to the same rule as the library's
ENV_PACKAGE = Path(fugitive_escape.__file__).parent
ENV_MODULES = {
    ".".join(("fugitive_escape", *p.relative_to(ENV_PACKAGE).with_suffix("").parts)): p
    for p in ENV_PACKAGE.rglob("*.py")
}


def test_no_function_of_the_library_is_over_80_lines():
    """A long function is cut into named steps that read top to bottom (issue 25); the
    commands' mains count as the library's functions, and the env's (envs/fugitive_escape/)
    are held to the same rule."""
    assert {"fugitive_escape.config", "fugitive_escape.render", "fugitive_escape.world"} <= set(ENV_MODULES)
    long = [
        f"{name}.{node.name} (line {node.lineno}): {node.end_lineno - node.lineno + 1} lines"
        for name, path in sorted({**MODULES, **ENV_MODULES}.items())
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)
