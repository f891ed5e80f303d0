"""A non-editable install works: the wheel holds every package and the default YAML configs,
and the commands run from it, away from the repository.

The wheel is built offline (``pip wheel --no-deps --no-build-isolation --no-index``) from a
copy of the source tree, so the repository gets no ``build/`` or ``*.egg-info``, installed
with ``pip install --target`` and run with ``python -S -s`` from an empty folder: no ``.pth``
file is read (the editable install's finder would serve a module missing from the wheel
from the repository), and ``PYTHONPATH`` is the target folder followed by the venv's
site-packages, for the dependencies only.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: source folders of the distribution (setup.cfg's package_dir), copied to build the wheel
SOURCE_DIRS = ("sb3_pmc", "envs", "zoo_configs")
#: import name -> its folder in the repository (setup.cfg's package_dir roots)
ROOTS = {"sb3_pmc": REPO / "sb3_pmc", "fugitive_escape": REPO / "envs" / "fugitive_escape"}
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "dist")


def repo_packages() -> dict[str, Path]:
    """Every package of the source tree (a folder with ``__init__.py``), by dotted name."""
    out = {}
    for name, root in ROOTS.items():
        for init in sorted(root.rglob("__init__.py")):
            rel = init.parent.relative_to(root)
            out[".".join([name, *rel.parts])] = init.parent
    return out


def run(args: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 120):
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the repository's source."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for path in REPO.iterdir():  # setup.cfg, pyproject.toml, README.md, MANIFEST.in...
        if path.is_file():
            shutil.copy2(path, src / path.name)
    for name in SOURCE_DIRS:
        shutil.copytree(REPO / name, src / name, ignore=IGNORE)
    dist = tmp / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(dist), str(src)], src)
    (found,) = dist.glob("sb3_pmc-*.whl")
    return found


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> tuple[Path, Path, dict[str, str]]:
    """``(target folder, an empty working folder outside the repository, environment)``."""
    tmp = tmp_path_factory.mktemp("install")
    target, work = tmp / "site", tmp / "work"
    work.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    run([*pip, "install", "--no-deps", "--no-index", "--target", str(target), str(wheel)], tmp)
    deps = [*site.getsitepackages(), sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    deps = list(dict.fromkeys(p for p in deps if Path(p).is_dir()))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    env.update(PYTHONPATH=os.pathsep.join([str(target), *deps]), OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    assert REPO not in work.resolve().parents
    return target, work, env


def test_the_wheel_holds_every_package_module_and_config(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = repo_packages()
    assert {"sb3_pmc", "sb3_pmc.zoo", "sb3_pmc.filters", "fugitive_escape"} <= set(packages)
    missing = [p for p in packages if f"{p.replace('.', '/')}/__init__.py" not in names]
    assert not missing, f"packages missing from the wheel (list them in setup.cfg's packages): {missing}"
    for name, root in ROOTS.items():
        for module in root.rglob("*.py"):
            if "__pycache__" not in module.parts:
                assert f"{name}/{module.relative_to(root).as_posix()}" in names, module
    for config in (REPO / "zoo_configs").glob("*.yml"):
        assert f"sb3_pmc/zoo_configs/{config.name}" in names, config
    assert {"sb3_pmc/zoo_configs/maddpg.yml", "sb3_pmc/zoo_configs/filters.yml"} <= names
    assert not {n for n in names if n.startswith(("tests/", "zoo_configs/", "envs/"))}
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    scripts = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "sb3-pmc = sb3_pmc.__main__:main" in scripts  # the console script


CHECK = """
import importlib, json, sys
mods = {name: importlib.import_module(name).__file__ for name in sys.argv[1:]}
from sb3_pmc import fit_filter
from sb3_pmc.filters.fit import load_filter_config
from sb3_pmc.zoo import train
from sb3_pmc.zoo.config import default_config_path, load_config_file, select_block, validate_hyperparams

path = default_config_path("maddpg")
blocks = load_config_file(path)
hp = validate_hyperparams(select_block(blocks, "FugitiveEscape-v0", path), str(path))
print(json.dumps({
    "modules": mods,
    "no_site": sys.flags.no_site,
    "maddpg": str(path),
    "blocks": sorted(blocks),
    "n_timesteps": hp["n_timesteps"],
    "train_default": str(train.DEFAULT_CONF),
    "filters": str(fit_filter.DEFAULT_CONF),
    "pmc_epochs": load_filter_config(fit_filter.DEFAULT_CONF, "pmc")["epochs"],
}))
"""


def test_the_installed_package_finds_its_configs_away_from_the_repository(installed):
    target, work, env = installed
    packages = sorted(repo_packages())
    out = json.loads(run([sys.executable, "-S", "-s", "-c", CHECK, *packages], work, env).stdout)
    assert out["no_site"]
    for name, file in out["modules"].items():  # each from the wheel, none from the repository
        assert Path(file).is_relative_to(target), (name, file)
    configs = target / "sb3_pmc" / "zoo_configs"
    assert Path(out["maddpg"]) == Path(out["train_default"]) == configs / "maddpg.yml"
    assert Path(out["filters"]) == configs / "filters.yml"
    assert "FugitiveEscape-v0" in out["blocks"]
    assert {b for b in out["blocks"] if b.startswith("FugitiveEscape-v0-")}  # the variant blocks
    assert out["n_timesteps"] > 0 and out["pmc_epochs"] >= 1


def test_the_installed_commands_run(installed):
    _, work, env = installed
    python = [sys.executable, "-S", "-s", "-m"]
    helped = run([*python, "sb3_pmc.train", "--help"], work, env).stdout
    assert "--algo" in helped and "--env" in helped
    evaluated = run([*python, "sb3_pmc.evaluate", "--teams", "heuristic", "-n", "1"], work, env).stdout
    assert "Heuristic" in evaluated
    assert not any(work.iterdir())  # nothing written to the working folder
