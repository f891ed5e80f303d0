"""``python -m sb3_pmc.train --resume`` goes on with the run's own flags: a SIGKILLed training
process resumed with ``--resume`` alone, flags given again overriding the saved ones (and
logged), run-defining flags refused, ``evaluations.npz`` across a change of episode count."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from test_zoo import NAME, TINY, train_args, write_conf

from sb3_pmc.maddpg import MADDPG
from sb3_pmc.train import ConfigError, build_parser
from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.callbacks import read_evaluations, write_evaluations
from sb3_pmc.zoo.experiment import FIXED_ON_RESUME, OWN_ON_RESUME, RESTORED_ON_RESUME, given_flags

VARIANT = NAME.removeprefix("FugitiveEscape-v0-")


def steps_of(run: Path) -> list[int]:
    """The env steps of the run's checkpoints, in order."""
    names = (p.name for p in run.glob("rl_model_*_steps.zip"))
    return sorted(int(n.removeprefix("rl_model_").removesuffix("_steps.zip")) for n in names)


def test_a_killed_run_resumes_with_its_own_flags(tmp_path):
    """SIGKILL after the first checkpoint, then ``--resume -f --variant`` and nothing else:
    the original evaluation and checkpoint schedule, episode count, replay buffer and
    TensorBoard folder go on to the full length."""
    conf = write_conf(tmp_path / "tiny.yml", {NAME: {**TINY, "n_timesteps": 960}})
    logs, tb = tmp_path / "logs", tmp_path / "tb"
    run = logs / "maddpg" / f"{NAME}_1"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    train = [sys.executable, "-m", "sb3_pmc.train", "-f", str(logs), "--variant", VARIANT]
    first = [
        *train, "-conf", str(conf), "-tb", str(tb), "--seed", "3", "--eval-freq", "120",
        "--save-freq", "120", "--eval-episodes", "3", "--save-replay-buffer", "--num-threads", "1",
        "--verbose", "0", "--no-progress",
    ]  # fmt: skip
    with (tmp_path / "first.log").open("w") as log:
        proc = subprocess.Popen(first, cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            while not (run / "rl_model_120_steps.zip").exists():
                assert proc.poll() is None, (tmp_path / "first.log").read_text()
                assert time.monotonic() < deadline, "no checkpoint after 60 s"
                time.sleep(0.01)
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / f"{NAME}.zip").exists()  # killed part-way (960 env steps take seconds)
    killed_at = steps_of(run)[-1]
    assert killed_at < 960

    resumed = subprocess.run(
        [*train, "--resume"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert resumed.stdout.splitlines() == [
        f"Resuming {run} from {run / f'rl_model_{killed_at}_steps.zip'} ({killed_at} env steps)"
    ]  # no override line; --verbose 0 restored (no "Log path", no checkpoint lines)
    model = MADDPG.load(run / f"{NAME}.zip")
    assert model.env_steps == 960 and model.num_timesteps == 960 * 6
    assert steps_of(run) == list(range(120, 961, 120))  # --save-freq 120, not 50 000
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], np.arange(120, 961, 120))  # --eval-freq 120
        np.testing.assert_array_equal(d["n_episodes"], np.full(8, 3))  # --eval-episodes 3
        assert d["results"].shape == d["ep_lengths"].shape == (8, 3)
        assert d["ep_lengths"].dtype.kind == "i" and np.isfinite(d["results"]).all()
    # --save-replay-buffer restored: the final buffer and only the newest checkpoint's
    assert (run / "replay_buffer.pkl").is_file()
    assert [p.name for p in run.glob("rl_model_replay_buffer_*")] == ["rl_model_replay_buffer_960_steps.pkl"]
    # -tb restored: the resumed session writes to the run's TensorBoard folder
    acc = EventAccumulator(str(tb / NAME / "MADDPG_1"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("eval/team_reward")][-1] == 960


@pytest.mark.filterwarnings("ignore:no replay buffer saved")
def test_flags_given_again_override_the_saved_ones_and_are_logged(tmp_path, capsys):
    write_conf(tmp_path / "tiny.yml", {NAME: {**TINY, "n_timesteps": 120}})
    run = train_main(train_args(tmp_path, "--eval-freq", "60", "--save-freq", "60"))
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [60, 120])
    capsys.readouterr()

    # --eval-episodes 5 is the parser's default: given, it still overrides the saved 2
    logs = ["-f", str(tmp_path / "logs"), "--env", NAME]
    train_main(["--resume", *logs, "-n", "240", "--eval-episodes", "5", "--eval-freq", "60"])
    out = capsys.readouterr().out.splitlines()
    assert [line for line in out if "(saved)" in line] == [
        "--eval-episodes: 2 (saved) -> 5 (given)",  # --eval-freq 60: given, not changed
        "--n-timesteps: 120 (saved) -> 240 (given)",
    ]
    assert not [line for line in out if line.startswith("Log path")]  # --verbose 0 restored
    assert steps_of(run) == [60, 120, 180, 240]  # --save-freq 60 restored
    nan = np.nan
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [60, 120, 180, 240])
        np.testing.assert_array_equal(d["n_episodes"], [2, 2, 5, 5])
        # rows of 2 episodes padded with NaN to the 5 of the resumed session
        lengths = [[30, 30, nan, nan, nan]] * 2 + [[30] * 5] * 2
        np.testing.assert_array_equal(d["ep_lengths"], lengths)
        np.testing.assert_array_equal(np.isnan(d["results"]), np.isnan(lengths))
        padded = d["results"]

    # args.yml keeps the original flags: the next resume evaluates 2 episodes again, and
    # reads the padded file back (unpadded) without trouble
    assert yaml.safe_load((run / NAME / "args.yml").read_text())["eval_episodes"] == 2
    train_main(["--resume", *logs, "-n", "300"])
    history = read_evaluations(run / "evaluations.npz")
    assert history["timesteps"] == [60, 120, 180, 240, 300]
    assert history["n_episodes"] == [2, 2, 5, 5, 2]
    assert [len(r) for r in history["results"]] == [2, 2, 5, 5, 2]
    assert history["ep_lengths"][:4] == [[30] * 2] * 2 + [[30] * 5] * 2
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["results"][:4], padded)
    assert "--resume" in (run / NAME / "command.txt").read_text().splitlines()[-1]


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--seed", "1"], "--seed 1 given, but {run} has 0; --seed defines the run"),
        (["--n-envs", "3"], "--n-envs 3 given, but {run} has n_envs: 2;"),
        (
            ["--env-kwargs", "max_timesteps:40"],
            "--env-kwargs max_timesteps:40 given, but {run} has max_timesteps: 30;",
        ),
        (["-params", "batch_size:16"], "--hyperparams batch_size:16 given, but {run} has batch_size: 32;"),
        (["-conf", "other.yml"], "--conf-file other.yml given, but {run} has "),
    ],
)
@pytest.mark.filterwarnings("ignore:no replay buffer saved")
def test_run_defining_flags_that_differ_are_refused_on_resume(tmp_path, flags, message):
    write_conf(tmp_path / "tiny.yml", {NAME: {**TINY, "n_timesteps": 16}})
    run = train_main(train_args(tmp_path, "--eval-freq", "-1", "--save-freq", "-1"))
    before = sorted(p.name for p in run.rglob("*"))
    resume = ["--resume", "-f", str(tmp_path / "logs"), "--env", NAME, "-n", "32"]
    with pytest.raises(ConfigError) as err:
        train_main([*resume, *flags])
    assert str(err.value).startswith("--resume: " + message.format(run=run))
    assert str(err.value).endswith("cannot change on resume (leave it out)")
    assert sorted(p.name for p in run.rglob("*")) == before
    # the same values as the run's are accepted (as rl-zoo scripts repeat the whole command)
    same = ["--seed", "0", "--n-envs", "2", "--env-kwargs", "max_timesteps:30", "-params", "batch_size:32"]
    train_main([*resume, *same, "-conf", str(tmp_path / "tiny.yml")])
    assert MADDPG.load(run / f"{NAME}.zip").env_steps == 32


def test_every_flag_has_a_resume_rule():
    from sb3_pmc.zoo.optimize import OPTIMIZE_DESTS  # a search's flags: refused with --resume

    dests = {a.dest for a in build_parser()._actions} - {"help"}
    rules = [*RESTORED_ON_RESUME, *FIXED_ON_RESUME, *OWN_ON_RESUME, *OPTIMIZE_DESTS]
    assert sorted(rules) == sorted(dests)  # each flag in exactly one list


def test_given_flags_counts_a_default_value_as_given():
    assert given_flags(["--eval-episodes", "5", "--resume", "-tb", "", "--no-progress"]) == {
        "eval_episodes",
        "resume",
        "tensorboard_log",
        "progress",
    }
    assert given_flags([]) == set()


def test_evaluations_round_trip_ragged_and_old_files(tmp_path):
    history = {
        "timesteps": [10, 20, 30],
        "n_episodes": [2, 3, 1],
        "results": [[1.0, 2.0], [3.0, 4.0, 5.0], [6.0]],
        "ep_lengths": [[7, 8], [9, 10, 11], [12]],
        "reached_hideout": [[True, False], [False, True, True], [True]],
    }
    write_evaluations(tmp_path / "evaluations.npz", history)
    nan = np.nan
    with np.load(tmp_path / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["results"], [[1, 2, nan], [3, 4, 5], [6, nan, nan]])
        np.testing.assert_array_equal(d["reached_hideout"], [[1, 0, nan], [0, 1, 1], [1, nan, nan]])
        np.testing.assert_array_equal(d["timesteps"], [10, 20, 30])
    assert read_evaluations(tmp_path / "evaluations.npz") == history
    assert read_evaluations(tmp_path / "evaluations.npz", max_env_steps=20) == {
        k: v[:2] for k, v in history.items()
    }
    # a file of an older version: no n_episodes, rows of one length, exact dtypes
    np.savez(
        tmp_path / "old.npz",
        timesteps=[10, 20],
        results=[[1.0, 2.0], [3.0, 4.0]],
        ep_lengths=[[5, 6], [7, 8]],
    )
    old = read_evaluations(tmp_path / "old.npz")
    assert old == {
        "timesteps": [10, 20],
        "results": [[1, 2], [3, 4]],
        "ep_lengths": [[5, 6], [7, 8]],
        "n_episodes": [2, 2],
    }
    write_evaluations(tmp_path / "again.npz", old)
    with np.load(tmp_path / "again.npz") as d:
        assert d["ep_lengths"].dtype.kind == "i" and d["results"].dtype.kind == "f"
