"""``python -m sb3_pmc.train --optimize``: Optuna studies of tiny MADDPG trials on SQLite and
on a real PostgreSQL server (started here, stopped after): several workers drain one study
with every trial once, a worker killed with SIGKILL has its trial retried, pruning stops a
trial, the best block trains as it is, and bad storages are one-line errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState

from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.hyperparams_opt import HYPERPARAMS_SAMPLER, NET_ARCHS
from sb3_pmc.zoo.optimize import Objective, run_worker
from sb3_pmc.zoo.storage import StorageError, make_storage

ROOT = Path(__file__).resolve().parent.parent
NAME = "FugitiveEscape-v0-Detections"
TINY = {
    "n_timesteps": 240,
    "n_envs": 2,
    "env_kwargs": {"max_timesteps": 30},
    "learning_rate": 1e-3,
    "buffer_size": 1000,
    "learning_starts": 30,
    "batch_size": 32,
    "train_freq": 8,
    "gradient_steps": 1,
    "noise_type": "normal",
    "noise_std": 0.3,
    "policy_kwargs": {"net_arch": [8], "features_extractor": {"variant": "detections"}},
}


def conf(tmp_path: Path, **changes) -> Path:
    path = tmp_path / "tiny.yml"
    path.write_text(yaml.safe_dump({NAME: {**TINY, **changes}}))
    return path


def optimize_args(
    tmp_path: Path, storage: str, study: str, *extra: str, conf_path: Path | None = None
) -> list[str]:
    return [
        "--env", NAME, "-conf", str(conf_path or conf(tmp_path)), "-f", str(tmp_path / "logs"),
        "--seed", "0", "--eval-episodes", "1", "--verbose", "0", "--no-progress",
        "--optimize", "--storage", storage, "--study-name", study, "--sampler", "random",
        "--pruner", "none", "--n-evaluations", "1", "--heartbeat-interval", "1", "--grace-period", "2",
        "--optimization-log-path", str(tmp_path / "trials"), "--no-optim-plots", *extra,
    ]  # fmt: skip


def worker(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "tests")}
    return subprocess.Popen(
        [sys.executable, "-m", "sb3_pmc.train", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def finish(proc: subprocess.Popen, timeout: float = 300) -> str:
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out[-3000:]
    return out


def states(storage: str, study: str) -> list[tuple[int, str]]:
    trials = optuna.load_study(study_name=study, storage=storage).get_trials(deepcopy=False)
    return [(t.number, t.state.name) for t in trials]


# -- several workers, one study ----------------------------------------------------------
def test_two_workers_finish_a_study_with_every_trial_once(tmp_path, storage_url):
    args = optimize_args(tmp_path, storage_url, "two", "--max-total-trials", "4")
    procs = [worker(args), worker(args)]
    for p in procs:
        finish(p)
    study = optuna.load_study(study_name="two", storage=storage_url)
    trials = study.get_trials(deepcopy=False)
    assert [(t.number, t.state) for t in trials] == [(n, TrialState.COMPLETE) for n in range(4)]
    for t in trials:  # each trial trained once, in its own folder, by one of the workers
        run = Path(t.user_attrs["run_dir"])
        assert run == tmp_path / "trials" / f"trial_{t.number}" and (run / "evaluations.npz").is_file()
        assert t.user_attrs["seed"] == 0 and t.user_attrs["n_timesteps"] == 240
        assert 0.0 <= t.value <= 1.0 and t.intermediate_values.keys() == {1}
    assert sorted(p.name for p in (tmp_path / "trials").glob("trial_*")) == [f"trial_{n}" for n in range(4)]
    assert len({t.user_attrs["worker"] for t in trials}) in (1, 2)


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
def test_a_worker_killed_mid_trial_has_its_trial_retried(tmp_path, storage_url):
    # trials long enough to be killed in the middle of one
    args = optimize_args(
        tmp_path, storage_url, "killed", "--max-total-trials", "2", conf_path=conf(tmp_path, n_timesteps=1500)
    )
    first = worker(args)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # until trial 0 trains (its run folder has its config)
        if (tmp_path / "trials" / "trial_0" / NAME / "config.yml").is_file():
            break
        assert first.poll() is None, first.communicate()[0][-3000:]
        time.sleep(0.2)
    else:
        pytest.fail("trial 0 never started")
    os.kill(first.pid, signal.SIGKILL)
    first.communicate(timeout=30)
    assert states(storage_url, "killed") == [(0, "RUNNING")]
    # past the grace period (2 s) since its last beat: trial 0 is stale when the next worker
    # asks for its first trial (a worker that starts sooner runs a new trial first and the
    # retry after it, which made this test depend on how fast Python starts)
    time.sleep(3)
    finish(worker(args))
    study = optuna.load_study(study_name="killed", storage=storage_url)
    trials = study.get_trials(deepcopy=False)
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE, TrialState.COMPLETE]
    retried = [t for t in trials if RetryHeartbeatStaleTrialCallback.retried_trial_number(t) is not None]
    assert [(t.number, RetryHeartbeatStaleTrialCallback.retried_trial_number(t)) for t in retried] == [(1, 0)]
    assert retried[0].params == trials[0].params  # the same trial, run again
    assert len({t.user_attrs["worker"] for t in trials}) == 2


# -- in one process -----------------------------------------------------------------------
class AlwaysPrune(optuna.pruners.BasePruner):
    def prune(self, study, trial) -> bool:
        return True


def test_the_pruner_stops_a_trial_at_its_first_evaluation(tmp_path):
    args = optimize_args(tmp_path, "unused", "pruned")
    study = optuna.create_study(direction="maximize", pruner=AlwaysPrune())
    objective = Objective(args, HYPERPARAMS_SAMPLER["maddpg"], 240, 4, tmp_path / "trials")
    run_worker(study, None, objective, n_trials=1)
    (trial,) = study.get_trials(deepcopy=False)
    assert trial.state == TrialState.PRUNED and list(trial.intermediate_values) == [1]
    evaluations = (tmp_path / "trials" / "trial_0" / "evaluations.npz").resolve()
    import numpy as np

    with np.load(evaluations) as e:  # one evaluation of the 4 (every 60 env steps), then stopped
        assert e["timesteps"].tolist() == [60]


def test_the_best_block_trains_as_it_is_and_reports_every_trial(tmp_path):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    out = train_main(optimize_args(tmp_path, storage, "best", "--n-trials", "2"))
    assert out == tmp_path / "trials"
    best = yaml.safe_load((out / "best_best.yml").read_text())
    study = optuna.load_study(study_name="best", storage=storage)
    hp = best[NAME]
    params = study.best_trial.params
    assert hp["policy_kwargs"]["net_arch"] == NET_ARCHS[params["net_arch"]]
    assert {k: hp[k] for k in ("learning_rate", "batch_size", "gamma", "tau")} == {
        k: params[k] for k in ("learning_rate", "batch_size", "gamma", "tau")
    }
    assert hp["n_timesteps"] == 240 and hp["policy_kwargs"]["features_extractor"] == {"variant": "detections"}
    report = (out / "report_best.csv").read_text().splitlines()
    assert [r.split(":")[0] for r in report[:3]] == ["# command", "# git", "# machine"]
    report = report[3:]
    assert report[0].startswith("number,state,value,") and [r.split(",")[:2] for r in report[1:]] == [
        ["0", "COMPLETE"],
        ["1", "COMPLETE"],
    ]
    run = train_main(
        ["--env", NAME, "-conf", str(out / "best_best.yml"), "-f", str(tmp_path / "again"), "--seed", "0",
         "--eval-episodes", "1", "--verbose", "0", "--no-progress", "-n", "60"]
    )  # fmt: skip
    assert (run / f"{NAME}.zip").is_file()


def test_the_study_pictures_are_written(tmp_path):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    args = [a for a in optimize_args(tmp_path, storage, "pics", "--n-trials", "2") if a != "--no-optim-plots"]
    out = train_main(args)
    page = (out / "study_pics.md").read_text()
    assert "Trials: 2 complete." in page and "Git revision:" in page
    for plot in ("optimization_history", "intermediate_values", "param_importances"):
        png = out / f"{plot}_pics.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({plot}_pics.png)" in page


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("not a url", r"--storage 'not a url': not a database URL"),
        ("nosuchdb://x/y", r"--storage nosuchdb://x/y: cannot open the database"),
        (
            "postgresql://u:secret@127.0.0.1:1/db",
            r"--storage postgresql://u:\*\*\*@127.0.0.1:1/db: cannot open",
        ),
    ],
)
def test_a_bad_or_unreachable_storage_is_a_clear_error(url, message):
    with pytest.raises(StorageError, match=message) as err:
        make_storage(url)
    assert "\n" not in str(err.value) and "secret" not in str(err.value)


def test_the_cli_gives_one_line_and_status_2_for_a_bad_storage_or_flag(tmp_path):
    for extra, message in (
        (["--storage", "postgresql://u@127.0.0.1:1/db"], "cannot open the database"),
        (["--n-trials", "0"], "--n-trials 0: must be >= 1"),
        (["--grace-period", "1"], "--grace-period 1: must be > --heartbeat-interval"),
        (["--resume"], "--optimize trains new runs: no --resume, no --trained-agent"),
        (["--storage", "sqlite:////proc/x/o.db"], "cannot create the database's folder /proc/x"),
    ):
        args = optimize_args(tmp_path, f"sqlite:///{tmp_path / 'x.db'}", "bad")
        args = args[: args.index("--storage")] + args[args.index("--study-name") :] + extra
        if "--storage" not in extra:
            args += ["--storage", f"sqlite:///{tmp_path / 'x.db'}"]
        proc = subprocess.run(
            [sys.executable, "-m", "sb3_pmc.train", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr


def test_the_storage_password_never_reaches_a_file():
    from sb3_pmc.zoo.storage import redact_argv

    argv = ["--optimize", "--storage", "postgresql://u:secret@db:5432/o", "--study-name", "s"]
    assert redact_argv(argv) == [
        "--optimize",
        "--storage",
        "postgresql://u:***@db:5432/o",
        "--study-name",
        "s",
    ]
    assert redact_argv(["--storage=postgresql://u:secret@db/o"]) == ["--storage=postgresql://u:***@db/o"]
    assert redact_argv(["--storage", "sqlite:///x.db"]) == ["--storage", "sqlite:///x.db"]


def test_sigterm_ends_the_worker_its_trial_failed_and_the_outputs_written(tmp_path):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    args = optimize_args(
        tmp_path, storage, "term", "--max-total-trials", "5", conf_path=conf(tmp_path, n_timesteps=3000)
    )
    proc = worker(args)
    deadline = time.monotonic() + 120
    while not (tmp_path / "trials" / "trial_0" / NAME / "config.yml").is_file():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0][-3000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out[-3000:]
    assert states(storage, "term") == [(0, "FAIL")]  # not a short run told complete
    assert (tmp_path / "trials" / "report_term.csv").is_file()


# -- trials that would train nothing --------------------------------------------------------
@pytest.mark.parametrize(
    ("n", "changes", "message"),
    [
        ("30", {}, "n_timesteps 30 <= learning_starts 30 (env steps): the run ends before updates start"),
        ("24", {}, "n_timesteps 24 <= learning_starts 30 (env steps)"),
        ("240", {"actor_learning_starts": 240}, "n_timesteps 240 <= actor_learning_starts 240 (env steps)"),
    ],
)
def test_a_trial_length_at_or_below_learning_starts_is_refused_before_the_study(
    tmp_path, n, changes, message
):
    from sb3_pmc.train import ConfigError

    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    args = optimize_args(
        tmp_path, storage, "short", "-n", n, "--n-trials", "1", conf_path=conf(tmp_path, **changes)
    )
    with pytest.raises(ConfigError) as err:
        train_main(args)
    line = str(err.value)
    assert line.startswith(f"--optimize: {message}") and line.endswith(
        "(--allow-no-updates runs such trials)"
    )
    assert "\n" not in line and not (tmp_path / "optuna.db").exists()  # no study, no FAIL trial


def test_allow_no_updates_runs_such_a_trial(tmp_path, capsys):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    train_main(optimize_args(tmp_path, storage, "short", "-n", "24", "--n-trials", "1", "--allow-no-updates"))
    assert states(storage, "short") == [(0, "COMPLETE")]
    assert "warning: n_timesteps 24 <= learning_starts 30 (env steps)" in capsys.readouterr().err


def test_an_uncreatable_sqlite_folder_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for url, folder, why in (
        ("sqlite:////proc/x/o.db", "/proc/x", "No such file or directory"),
        (f"sqlite:///{blocker}/sub/o.db", f"{blocker}/sub", "Not a directory"),
    ):
        with pytest.raises(StorageError) as err:
            make_storage(url)
        assert str(err.value) == f"--storage {url}: cannot create the database's folder {folder} ({why})"
