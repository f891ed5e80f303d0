"""Every command checks its outputs before the work, a full disk ends with one line naming the
file (nothing half-written), and Ctrl-C ends with one line keeping what finished."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import fugitive_escape
import sb3_pmc
from sb3_pmc import bench as bench_command
from sb3_pmc import collect as collect_command
from sb3_pmc import demo as demo_command
from sb3_pmc import diagnose as diagnose_command
from sb3_pmc import enjoy as enjoy_command
from sb3_pmc import evaluate as evaluate_command
from sb3_pmc import fit_filter as fit_filter_command
from sb3_pmc import generalisation as generalisation_command
from sb3_pmc import learning_ablation as learning_ablation_command
from sb3_pmc import online_comparison as online_comparison_command
from sb3_pmc import reproduce as reproduce_command
from sb3_pmc import shift_dataset as shift_dataset_command
from sb3_pmc.common import evaluation
from sb3_pmc.common import provenance as prov_module
from sb3_pmc.data import dataset as ds
from sb3_pmc.data.rollout import collect_episodes

ROOT = Path(__file__).resolve().parent.parent
#: the code under test, for the subprocesses (PYTHONPATH)
CODE_PATH = os.pathsep.join(str(Path(m.__file__).resolve().parent.parent) for m in (sb3_pmc, fugitive_escape))


def _no_work(*args, **kwargs):
    raise AssertionError("the work started before the outputs were checked")


@pytest.fixture
def blocked(tmp_path) -> Path:
    """A path no command can write in: its parent is a file (refused even as root)."""
    (tmp_path / "file").write_text("x")
    return tmp_path / "file" / "out"


# (command module, the attribute doing its work, argv given the blocked path)
CASES = {
    "evaluate --out": (evaluate_command, "evaluate_teams", lambda b: ["--teams", "random", "-n", "1", "--out", b]),
    "evaluate --render": (evaluate_command, "evaluate_teams", lambda b: ["--teams", "random", "-n", "1", "--render", b]),
    "diagnose --out": (diagnose_command, "diagnose", lambda b: ["heuristic", "--against", "random", "--out", f"{b}.json"]),
    "generalisation --out": (generalisation_command, "run_grid", lambda b: ["--teams", "random", "--out", b]),
    "collect --out": (collect_command, "collect_by_seed", lambda b: ["--policy", "random", "--episodes", "1", "--out", b]),
    "learning_ablation --out": (learning_ablation_command, "load_records", lambda b: ["--tables-only", "--out", b]),
    "learning_ablation --records": (learning_ablation_command, "load_records", lambda b: ["--tables-only", "--records", b]),
    "online_comparison --out": (online_comparison_command, "measure_all", lambda b: ["--out", b]),
    "online_comparison --records": (online_comparison_command, "measure_all", lambda b: ["--records", b]),
    "shift_dataset --out": (shift_dataset_command, "write_shifted", lambda b: ["--data", "data/heuristic_train", "--out", b]),
    "demo --out": (demo_command, "run_demo", lambda b: ["--out", b]),
    "fit_filter --out": (fit_filter_command, "load_dataset", lambda b: ["--model", "pmc", "--data", "data/heuristic_train", "--out", f"{b}.pt"]),
    "bench --out": (bench_command, "bench_env", lambda b: ["env", "--out", f"{b}.json"]),
    "reproduce --out": (reproduce_command, "reproduce", lambda b: ["--out", b]),
    "reproduce --work": (reproduce_command, "reproduce", lambda b: ["--work", b]),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_an_unwritable_output_is_refused_before_the_work_in_one_line(case, blocked, monkeypatch, capsys):
    module, work, argv = CASES[case]
    option = case.split()[1]
    monkeypatch.chdir(ROOT)  # the commands' default inputs (pretrained/...) are relative to it
    monkeypatch.setattr(module, work, _no_work, raising=False)
    with pytest.raises(SystemExit) as stop:
        module.main(argv(str(blocked)))
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert re.fullmatch(
        rf"python -m sb3_pmc\.\w+: error: {option}: cannot write in {blocked.parent}\S*: .+", err
    ), err
    assert not (blocked.parent.parent / "out").exists()


def test_the_output_check_leaves_no_folder_or_probe_behind(tmp_path):
    from sb3_pmc.common.cli import check_output_folder

    check_output_folder(tmp_path / "a" / "b")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "c").mkdir()
    check_output_folder(tmp_path / "c")
    assert list((tmp_path / "c").iterdir()) == []
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match=r"^--records: cannot write in .*f: not a folder$"):
        check_output_folder(tmp_path / "f", "--records")


class _FullDisk:
    """``os`` as the atomic writes of :mod:`sb3_pmc.common.provenance` see it, every file they
    open being ``/dev/full`` (a real ENOSPC on the first flush)."""

    def __getattr__(self, name):
        return getattr(os, name)

    @staticmethod
    def fdopen(fd, mode):
        os.close(fd)
        return open("/dev/full", mode)


@pytest.fixture
def full_disk(monkeypatch):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    monkeypatch.setattr(prov_module, "os", _FullDisk())


def test_an_atomic_write_on_a_full_disk_names_the_file_and_leaves_it_as_it_was(tmp_path, full_disk):
    (tmp_path / "t.json").write_text("old")
    with pytest.raises(OSError) as err:
        prov_module.write_text(tmp_path / "t.json", "new")
    assert (err.value.errno, err.value.filename) == (errno.ENOSPC, str(tmp_path / "t.json"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]  # no temp file left
    assert (tmp_path / "t.json").read_text() == "old"


def test_evaluate_on_a_full_disk_ends_with_one_line_naming_the_file(tmp_path, full_disk, capsys):
    out = tmp_path / "table"
    with pytest.raises(SystemExit) as stop:
        evaluate_command.main(
            ["--teams", "random", "-n", "1", "--env-kwargs", "max_timesteps:5", "--out", str(out)]
        )
    assert (
        stop.value.code
        == f"python -m sb3_pmc.evaluate: error: cannot write {out}.json: No space left on device"
    )
    assert list(tmp_path.iterdir()) == []


def test_a_disk_filling_at_evaluates_second_file_leaves_all_three_as_they_were(tmp_path, monkeypatch):
    out = tmp_path / "table"
    argv = ["--teams", "random", "-n", "1", "--env-kwargs", "max_timesteps:5", "--out", str(out)]
    evaluate_command.main(argv)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert sorted(before) == ["table.csv", "table.json", "table.md"]

    class FillsUp(_FullDisk):
        opened = 0

        def fdopen(self, fd, mode):
            FillsUp.opened += 1
            return os.fdopen(fd, mode) if FillsUp.opened == 1 else _FullDisk.fdopen(fd, mode)

    monkeypatch.setattr(prov_module, "os", FillsUp())
    with pytest.raises(SystemExit) as stop:
        evaluate_command.main([*argv, "--seed", "7"])
    assert (
        stop.value.code
        == f"python -m sb3_pmc.evaluate: error: cannot write {out}.csv: No space left on device"
    )
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no temp file either


def test_diagnose_on_a_full_disk_ends_with_one_line_naming_the_file(tmp_path, full_disk):
    out = tmp_path / "d.json"
    with pytest.raises(SystemExit) as stop:
        diagnose_command.main(["random", "--against", "eed", "--episodes", "1", "--states", "4", "--no-progress",
                               "--env-kwargs", "max_timesteps:5", "--out", str(out)])  # fmt: skip
    assert (
        stop.value.code == f"python -m sb3_pmc.diagnose: error: cannot write {out}: No space left on device"
    )
    assert list(tmp_path.iterdir()) == []


def test_collect_on_a_full_disk_ends_with_one_line_and_leaves_no_folder(tmp_path, full_disk):
    out = tmp_path / "data" / "random"
    with pytest.raises(SystemExit) as stop:
        collect_command.main(
            ["--policy", "random", "--episodes", "1", "--out", str(out), "--env-kwargs", "max_timesteps:5"]
        )
    assert (
        stop.value.code
        == f"python -m sb3_pmc.collect: error: cannot write {out / ds.DATA_FILE}: No space left on device"
    )
    assert list(tmp_path.iterdir()) == []


def test_generalisation_on_a_full_disk_ends_with_one_line_naming_the_file(tmp_path, full_disk):
    out = tmp_path / "grid"
    with pytest.raises(SystemExit) as stop:
        generalisation_command.main(["--teams", "random", "--conditions", "trained", "-n", "1", "--no-progress",
                                     "--env-kwargs", "max_timesteps:5", "--out", str(out)])  # fmt: skip
    assert (
        stop.value.code
        == f"python -m sb3_pmc.generalisation: error: cannot write {out}.md: No space left on device"
    )
    assert list(tmp_path.iterdir()) == []


# --- Ctrl-C: a real SIGINT to the command's process group, as a terminal sends it


def _interrupt_when(cmd: list[str], ready, cwd: Path, timeout: float = 120) -> tuple[int, str]:
    """Run ``cmd`` in ``cwd`` (not a checkout: ``-m`` imports from the working folder first)
    in its own process group, send SIGINT to the group once ``ready(output)``; return its
    exit status and output."""
    env = dict(os.environ, PYTHONPATH=CODE_PATH)
    proc = subprocess.Popen(
        cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True
    )
    buf = bytearray()
    reader = threading.Thread(
        target=lambda: [buf.extend(b) for b in iter(lambda: proc.stdout.read1(4096), b"")]
    )
    reader.start()
    start = time.monotonic()
    try:
        while not ready(buf.decode(errors="replace")):
            assert proc.poll() is None, f"it ended before the interrupt:\n{buf.decode(errors='replace')}"
            assert time.monotonic() - start < timeout, "never ready"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        reader.join()
    return proc.returncode, buf.decode(errors="replace")


def test_ctrl_c_in_evaluate_keeps_the_finished_teams_marked_partial(tmp_path):
    out = tmp_path / "table"
    kwargs = ["--env-kwargs", "max_timesteps:30"]
    code, output = _interrupt_when(
        [sys.executable, "-m", "sb3_pmc.evaluate", "--teams", "random", "heuristic", "--batch", "1",
         "-n", "20", *kwargs, "--out", str(out)],
        lambda text: "Heuristic:" in text,
        tmp_path,
    )  # fmt: skip
    assert code == 130, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output
    assert output.strip().splitlines()[-1] == (
        f"interrupted: wrote the 1 finished team(s) to {out}.json, {out}.csv and {out}.md (marked partial)"
    )
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["partial"] == "Partial: interrupted (Ctrl-C) after 1 of 2 teams"
    assert data["teams_requested"] == ["random", "heuristic"]
    # the kept row is the one an uninterrupted evaluation gives
    whole = evaluation.evaluate_teams(
        ["random"], 20, env_kwargs={"max_timesteps": 30}, batch=1, progress=False
    )
    assert data["rows"] == json.loads(json.dumps(whole))
    assert "**Partial: interrupted (Ctrl-C) after 1 of 2 teams**" in out.with_suffix(".md").read_text()
    assert "# Partial: interrupted (Ctrl-C) after 1 of 2 teams" in out.with_suffix(".csv").read_text()


def _episodes_done(text: str) -> int:
    done = re.findall(r"\| *(\d+)/\d+ \[", text)
    return int(done[-1]) if done else 0


def test_ctrl_c_in_collect_keeps_the_finished_episodes_as_a_refused_partial_dataset(tmp_path):
    out = tmp_path / "d"
    code, output = _interrupt_when(
        [sys.executable, "-m", "sb3_pmc.collect", "--policy", "random", "--episodes", "2000", "--workers", "2",
         "--out", str(out), "--env-kwargs", "max_timesteps:20"],
        lambda text: _episodes_done(text) >= 3,
        tmp_path,
    )  # fmt: skip
    assert code == 130, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output  # nor from the workers
    last = output.strip().splitlines()[-1]
    resume = (
        f"python -m sb3_pmc.collect --policy random --episodes 2000 --workers 2 --out {out} "
        "--env-kwargs max_timesteps:20 --resume"
    )
    assert re.fullmatch(
        rf"interrupted: wrote the \d+ finished episodes of 2000 to {out} as a partial dataset \(loaders refuse it\); "
        rf"complete it with {re.escape(resume)}",
        last,
    ), last
    with pytest.raises(ds.DatasetError, match=rf"partial dataset .*; complete it with {re.escape(resume)}$"):
        ds.load_dataset(out)
    partial = ds.load_dataset(out, allow_partial=True)
    seeds = partial.metadata["seeds"]
    assert len(seeds) >= 3
    expected = collect_episodes("random", seeds, {"max_timesteps": 20})
    for name in ds.ARRAYS:
        np.testing.assert_array_equal(partial[name], expected[name])


def test_ctrl_c_in_generalisation_ends_its_worker_processes_with_one_line(tmp_path):
    out = tmp_path / "grid"
    start = time.monotonic()
    code, output = _interrupt_when(
        [sys.executable, "-m", "sb3_pmc.generalisation", "--jobs", "2", "--teams", "heuristic", "--conditions",
         "trained", "map 1", "map 2", "-n", "200", "--env-kwargs", "max_timesteps:60", "--out", str(out)],
        lambda text: "conditions:" in text,
        tmp_path,
    )  # fmt: skip
    assert code == 130, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output  # nor from the workers
    assert output.strip().splitlines()[-1] == "interrupted: the grid had not finished; nothing written"
    assert time.monotonic() - start < 60  # the workers were ended, not waited for
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("module", "work", "argv", "line"),
    [
        (diagnose_command, "diagnose", ["heuristic", "--against", "eed"], "the diagnosis had not finished; nothing written"),
        (learning_ablation_command, "load_records", ["--tables-only"],
         "the finished runs' records are kept in results/learning_ablation; the same command resumes"),
        (online_comparison_command, "measure_all", [],
         "the measured runs' records are kept in results/online_filter; the same command resumes"),
    ],
)  # fmt: skip
def test_ctrl_c_ends_the_other_commands_with_one_line(module, work, argv, line, monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(module, work, interrupted)
    try:
        with pytest.raises(SystemExit) as stop:
            module.main(argv)
    except KeyboardInterrupt:
        pytest.fail("Ctrl-C escaped the command as a KeyboardInterrupt traceback")
    assert stop.value.code == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"interrupted: {line}"


def test_a_ctrl_c_inside_sigint_deferred_is_raised_when_the_block_is_left():
    from sb3_pmc.common.cli import sigint_deferred

    reached = []
    with pytest.raises(KeyboardInterrupt), sigint_deferred():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)  # the signal is handled here: recorded, not raised
        reached.append(True)
    assert reached == [True]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_enjoy_refuses_an_unwritable_gif_before_it_plays(blocked, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(enjoy_command, "play_episode", _no_work)
    with pytest.raises(SystemExit) as stop:
        enjoy_command.cli(
            ["--algo", "maddpg", "--env", "FugitiveEscape-v0", "-f", "pretrained/", "--gif", f"{blocked}.gif"]
        )
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert re.fullmatch(rf"error: --gif: cannot write in {blocked.parent}\S*: .+", err), err
