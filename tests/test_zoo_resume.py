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
from stable_baselines3.common.callbacks import BaseCallback
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from test_zoo import NAME, TINY, tensorboard_steps, train_args, write_conf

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
    # whatever the killed process wrote past its checkpoint is gone: every tag's env steps
    # increase, each once; the evaluations' are those of evaluations.npz
    steps = tensorboard_steps(tb / NAME / "MADDPG_1")
    assert steps["eval/team_reward"] == list(range(120, 961, 120))
    assert {tag: sorted(set(s)) for tag, s in steps.items()} == steps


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


# -- what a resume continues: TensorBoard, the final save, the best model ------------------
class Killed(Exception):
    """A crash in the middle of training (the process dies: no final save, no evaluation)."""


class KillAt(BaseCallback):
    """Raise :class:`Killed` once the run reaches ``env_steps``, after the built-in callbacks
    (a checkpoint due at that step is written first)."""

    def __init__(self, env_steps: int) -> None:
        super().__init__()
        self.env_steps = env_steps

    def _on_step(self) -> bool:
        if self.model.env_steps >= self.env_steps:
            raise Killed
        return True


def kill_at(env_steps: int, args: list[str]) -> None:
    with pytest.raises(Killed):
        train_main(args, callbacks=[KillAt(env_steps)])


@pytest.mark.filterwarnings("ignore:no replay buffer saved")
def test_a_resumed_run_goes_on_in_tensorboard_without_a_second_point_at_any_step(tmp_path):
    """Killed at 200 env steps, its last checkpoint at 120: the killed session's points past
    120 (evaluation, episodes and SB3's dump at 180) are replaced by the resumed session's,
    on one x-axis (env steps), each step once."""
    write_conf(tmp_path / "tiny.yml", {NAME: {**TINY, "n_timesteps": 240}})
    args = train_args(tmp_path, "--eval-freq", "60", "--save-freq", "120", "--eval-episodes", "1")
    kill_at(200, args)
    run, tb = tmp_path / "logs" / "maddpg" / f"{NAME}_1", tmp_path / "tb_logs" / NAME / "MADDPG_1"
    assert steps_of(run) == [120] and not (run / f"{NAME}.zip").exists()
    assert tensorboard_steps(tb)["eval/team_reward"] == [60, 120, 180]
    checkpoint_updates = MADDPG.load(run / "rl_model_120_steps.zip")._n_updates

    train_main(["--resume", "-f", str(tmp_path / "logs"), "--env", NAME])
    assert [p.name for p in (tb.parent).iterdir()] == ["MADDPG_1"]  # the run's folder, reused
    steps = tensorboard_steps(tb)
    assert steps["eval/team_reward"] == [60, 120, 180, 240]  # 180 once: the resumed session's
    assert {"rollout/team_reward", "train/critic_loss", "time/fps"} <= set(steps)
    assert steps == {tag: [60, 120, 180, 240] for tag in steps}
    # the points at 180 and 240 are the resumed session's: its evaluations, its losses
    acc = EventAccumulator(str(tb))
    acc.Reload()
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [60, 120, 180, 240])
        np.testing.assert_allclose(
            [e.value for e in acc.Scalars("eval/team_reward")], d["results"][:, 0], rtol=1e-6
        )
    # SB3's update counter goes on from the checkpoint's: with no buffer saved, updates
    # start learning_starts (30) env steps after 120; then one per rollout of 8 env steps,
    # the 12 ending at 152, 160, ..., 240
    assert MADDPG.load(run / f"{NAME}.zip")._n_updates == checkpoint_updates + 12


@pytest.mark.parametrize(
    ("eval_freq", "evaluations"),
    [
        ("100", [100, 200, 240]),  # the final evaluation was due: done by the resume
        ("120", [120, 240]),  # one at the end already: not repeated
    ],
)
def test_resume_finishes_a_run_killed_after_its_last_checkpoint(tmp_path, capsys, eval_freq, evaluations):
    """Killed right after the checkpoint at the run's last step, before the final
    evaluation and save: ``--resume`` has no step to train but writes ``<env>.zip`` (and the
    final evaluation a finished run has), then has nothing left to do."""
    write_conf(tmp_path / "tiny.yml", {NAME: {**TINY, "n_timesteps": 240}})
    args = train_args(tmp_path, "--eval-freq", eval_freq, "--save-freq", "120", "--eval-episodes", "1")
    kill_at(240, [*args, "--save-replay-buffer"])
    run = tmp_path / "logs" / "maddpg" / f"{NAME}_1"
    assert steps_of(run) == [120, 240] and not (run / f"{NAME}.zip").exists()
    capsys.readouterr()

    resume = ["--resume", "-f", str(tmp_path / "logs"), "--env", NAME]
    train_main(resume)
    assert capsys.readouterr().out.splitlines() == [
        f"Resuming {run} from {run / 'rl_model_240_steps.zip'} (240 env steps)",
        f"{run} has 240 env steps of 240 in rl_model_240_steps.zip but was not finished: finishing it",
    ]
    final = MADDPG.load(run / f"{NAME}.zip")
    assert final.env_steps == 240
    assert final._n_updates == MADDPG.load(run / "rl_model_240_steps.zip")._n_updates  # nothing trained
    assert (run / "replay_buffer.pkl").is_file()  # --save-replay-buffer restored
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], evaluations)
    best = MADDPG.load(run / "best_model.zip").env_steps
    assert best in evaluations
    steps = tensorboard_steps(tmp_path / "tb_logs" / NAME / "MADDPG_1")
    assert steps["eval/team_reward"] == evaluations

    train_main(resume)  # finished now
    assert (
        capsys.readouterr().out.splitlines()[-1] == f"{run} already has 240 env steps of 240; nothing to do"
    )
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], evaluations)


#: the fake evaluation's team rewards by env steps, episode by episode (seed 200 000 + i)
FAKE_REWARDS = {
    60: [1.0],
    120: [0.5],
    180: [1.2, -3.0, -3.0],  # beats 60's on its episode; its mean (-1.6) is below 60's 1.0
    240: [1.1, -2.0, -2.0],  # beats 180 on the same 3 episodes (-0.97 > -1.6)
    300: [1.05],  # above 60's 1.0, below 240's 1.1 on the same episode
}


@pytest.mark.filterwarnings("ignore:no replay buffer saved")
def test_best_model_compares_evaluations_like_for_like_across_eval_episodes(tmp_path, capsys, monkeypatch):
    """``--resume --eval-episodes 3`` after a run of 1, then back to 1: a new evaluation is
    the best when it beats the best on the episodes both have (the same seeds), never a
    mean of 3 episodes against one of 1."""
    import sb3_pmc.zoo.callbacks as callbacks

    def fake_episodes(model, n_episodes, seed, env_kwargs, **kwargs):
        rewards = FAKE_REWARDS[model.env_steps]
        assert seed == callbacks.VALIDATION_SEED and n_episodes == len(rewards)
        metrics = {"detection_rate": 0.0, "closest_distance": 0.5, "length": 30, "reached_hideout": False}
        return [{"reward": r, **metrics} for r in rewards]

    monkeypatch.setattr(callbacks, "evaluate_policy_episodes", fake_episodes)
    write_conf(tmp_path / "tiny.yml", {NAME: {**TINY, "n_timesteps": 120}})
    run = train_main(train_args(tmp_path, "--eval-freq", "60", "--save-freq", "60", "--eval-episodes", "1"))
    resume = ["--resume", "-f", str(tmp_path / "logs"), "--env", NAME, "--verbose", "1"]

    def best() -> int:
        return MADDPG.load(run / "best_model.zip").env_steps

    assert best() == 60
    capsys.readouterr()
    train_main([*resume, "-n", "240", "--eval-episodes", "3"])
    assert best() == 240
    out = capsys.readouterr().out.splitlines()
    assert (
        "best_model.zip: the evaluation at 60 env steps had 1 episodes, these have 3: compared "
        "on the 1 they share (seeds 200000..200000)"
    ) in out
    assert [line.partition(": ")[2] for line in out if line.startswith("Eval at")] == [
        "team reward -1.600, detection rate 0.000, closest distance 0.500 - new best (compared with "
        "the best, at 60 env steps, on the first 1 episodes)",
        "team reward -0.967, detection rate 0.000, closest distance 0.500 - new best",
    ]
    train_main([*resume, "-n", "300"])  # --eval-episodes 1 again (args.yml)
    assert best() == 240  # 1.05 < 1.1 on the episode both have
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [60, 120, 180, 240, 300])
        np.testing.assert_array_equal(d["n_episodes"], [1, 1, 3, 3, 1])


def test_dropping_tensorboard_points_spares_older_files_and_reads_a_cut_file(tmp_path):
    """The points past the step go from the files opened since the run started; another
    run's older file in the same folder is left byte for byte; a file cut mid-record by a
    kill loses the partial record only."""
    from torch.utils.tensorboard import SummaryWriter

    from sb3_pmc.zoo.callbacks import drop_tensorboard_events_after

    older = SummaryWriter(str(tmp_path))
    for step in (10, 20, 30):
        older.add_scalar("eval/team_reward", step / 10, step)
    older.close()
    (older_file,) = tmp_path.iterdir()
    older_bytes = older_file.read_bytes()
    time.sleep(0.01)
    since = time.time()
    time.sleep(0.01)
    mine = SummaryWriter(str(tmp_path), filename_suffix=".mine")
    for step in (10, 20, 30, 40):
        mine.add_scalar("eval/team_reward", -step / 10, step)
        mine.add_scalar("train/critic_loss", step, step)
    mine.close()
    (mine_file,) = tmp_path.glob("*.mine")
    data = mine_file.read_bytes()
    mine_file.write_bytes(data[:-5])  # the last record (critic_loss at 40) cut by a kill

    assert drop_tensorboard_events_after(tmp_path, 20, since=since) == 3  # 30, 30, 40
    assert older_file.read_bytes() == older_bytes
    acc = EventAccumulator(str(mine_file))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("eval/team_reward")] == [(10, -1.0), (20, -2.0)]
    assert [(e.step, e.value) for e in acc.Scalars("train/critic_loss")] == [(10, 10.0), (20, 20.0)]
    assert drop_tensorboard_events_after(tmp_path, 20, since=since) == 0  # nothing left past 20
    # without since: every file (older's 20 and 30, mine's two points at 20)
    assert drop_tensorboard_events_after(tmp_path, 10) == 4
    acc = EventAccumulator(str(older_file))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("eval/team_reward")] == [(10, 1.0)]
