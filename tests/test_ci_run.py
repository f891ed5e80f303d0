"""``.ci/run`` on a bare machine: what it installs before ``make test`` (with stub commands)."""

from __future__ import annotations

import os
import pathlib
import shutil
import stat
import subprocess

import pytest

CI_RUN = pathlib.Path(__file__).resolve().parent.parent / ".ci" / "run"

# python3 whose `-m venv` fails ("ensurepip is not available") until apt-get installed
# python3-venv; apt-get, sudo and make only log what they are asked
STUBS = {
    "python3": """#!/bin/sh
if [ "$1" = "-m" ] && [ "$2" = "venv" ] && [ ! -e "$LOG.venv" ]; then
    echo "ensurepip is not available" >&2; exit 1
fi
""",
    "apt-get": """#!/bin/sh
echo "apt-get $*" >> "$LOG"
case "$*" in *python3-venv*) touch "$LOG.venv";; esac
""",
    "sudo": '#!/bin/sh\nexec "$@"\n',
    "make": '#!/bin/sh\necho "make $* SB3_PMC_REQUIRE_POSTGRES=$SB3_PMC_REQUIRE_POSTGRES" >> "$LOG"\n',
    "initdb": "#!/bin/sh\n",  # PostgreSQL present: only the venv is missing
}


def _run(tmp_path: pathlib.Path, venv_works: bool) -> list[str]:
    repo, bin_dir, log = tmp_path / "repo", tmp_path / "bin", tmp_path / "log"
    (repo / ".ci").mkdir(parents=True)
    shutil.copy(CI_RUN, repo / ".ci" / "run")
    bin_dir.mkdir()
    for name, text in STUBS.items():
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(stat.S_IRWXU)
    if venv_works:
        (tmp_path / "log.venv").touch()
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "LOG": str(log)}
    subprocess.run(["bash", str(repo / ".ci" / "run")], env=env, check=True, timeout=60)
    return log.read_text().splitlines()


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_ci_run_installs_python3_venv_when_venv_does_not_work(tmp_path):
    assert _run(tmp_path, venv_works=False) == [
        "apt-get update -qq",
        "apt-get install -y -qq python3-venv",
        "make test SB3_PMC_REQUIRE_POSTGRES=1",
    ]


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_ci_run_installs_nothing_when_venv_works(tmp_path):
    assert _run(tmp_path, venv_works=True) == ["make test SB3_PMC_REQUIRE_POSTGRES=1"]
