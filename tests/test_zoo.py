"""Training the zoo way: YAML schema and units, ``python -m sb3_pmc.train`` end to end (log
layout, TensorBoard, fresh-process loading), Ctrl-C, ``--resume``, ``-i`` and ``enjoy``."""

from __future__ import annotations

import csv
import pickle
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_pmc import enjoy as enjoy_command
from sb3_pmc.common.extractors import DetectionsFeaturesExtractor, FilterFeaturesExtractor
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.train import ConfigError
from sb3_pmc.train import cli as train_cli
from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.config import (
    ALGO_PRESETS,
    LinearSchedule,
    apply_overrides,
    env_steps_to_sb3,
    load_config_file,
    parse_schedule,
    resolve,
    select_block,
    validate_hyperparams,
)

ROOT = Path(__file__).resolve().parent.parent
NAME = "FugitiveEscape-v0-Detections"
ENV_KWARGS = {"max_timesteps": 30}
N_AGENTS = 6
TINY = {
    "n_timesteps": 240,
    "n_envs": 2,
    "env_kwargs": ENV_KWARGS,
    "learning_rate": "lin_1e-3",
    "buffer_size": 1000,
    "learning_starts": 30,
    "batch_size": 32,
    "train_freq": 8,
    "gradient_steps": 1,
    "noise_type": "normal",
    "noise_std": "lin_0.3",
    "policy_kwargs": {"net_arch": [8], "features_extractor": {"variant": "detections"}},
}


def write_conf(path: Path, blocks: dict) -> Path:
    path.write_text(yaml.safe_dump(blocks))
    return path


def train_args(work: Path, *extra: str, conf: Path | None = None, logs: str = "logs") -> list[str]:
    return [
        "--env", NAME, "-conf", str(conf or work / "tiny.yml"), "-f", str(work / logs),
        "-tb", str(work / f"tb_{logs}"), "--seed", "0", "--eval-episodes", "2", "--verbose", "0",
        "--no-progress", *extra,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("zoo")
    write_conf(work / "tiny.yml", {NAME: TINY})
    return work


@pytest.fixture(scope="module")
def trained(work) -> Path:
    """One tiny run: 240 env steps, evaluations and checkpoints every 120."""
    return train_main(train_args(work, "--eval-freq", "120", "--save-freq", "120"))


# -- an end-to-end run ----------------------------------------------------------------------
def test_tiny_run_writes_the_zoo_layout(trained, work):
    assert trained == work / "logs" / "maddpg" / f"{NAME}_1"
    files = sorted(str(p.relative_to(trained)) for p in trained.rglob("*") if p.is_file())
    assert files == sorted(
        [
            f"{NAME}.zip",
            "best_model.zip",
            "rl_model_120_steps.zip",
            "rl_model_240_steps.zip",
            "evaluations.npz",
            "progress_episodes.csv",
            f"{NAME}/config.yml",
            f"{NAME}/sb3_kwargs.yml",
            f"{NAME}/args.yml",
            f"{NAME}/command.txt",
        ]
    )
    assert yaml.safe_load((trained / NAME / "config.yml").read_text()) == TINY
    assert yaml.safe_load((trained / NAME / "args.yml").read_text())["seed"] == 0
    assert (trained / NAME / "command.txt").read_text().startswith("python -m sb3_pmc.train --env")
    assert not list(trained.glob(".*.tmp"))  # atomic writes leave no temp files


def test_tensorboard_has_eval_and_per_episode_tags(trained, work):
    runs = list((work / "tb_logs" / NAME).iterdir())
    assert [r.name for r in runs] == ["MADDPG_1"]
    acc = EventAccumulator(str(runs[0]))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"eval/detection_rate", "eval/closest_distance", "eval/team_reward"} <= tags
    assert {"rollout/team_reward", "rollout/detection_rate", "train/critic_loss"} <= tags
    assert "eval/filter_ll" not in tags  # no filter in this variant
    # one x-axis, env steps: evaluations every 120; SB3's dumps and the episodes' ends every
    # 60 (the 2 copies' 30-step episodes end together)
    every_60 = [60, 120, 180, 240]
    assert tensorboard_steps(runs[0]) == {
        **{
            f"eval/{k}": [120, 240]
            for k in ("closest_distance", "detection_rate", "length", "reached_hideout", "team_reward")
        },
        **{f"rollout/{k}": every_60 for k in ("detection_rate", "team_reward")},
        **{f"train/{k}": every_60 for k in ("actor_loss", "critic_loss", "learning_rate")},
        "time/fps": every_60,
    }
    # rollout/*: the mean of the episodes that ended at that step (progress_episodes.csv)
    with (trained / "progress_episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    for tag, column in (("rollout/team_reward", "team_reward"), ("rollout/detection_rate", "detection_rate")):
        means = [np.mean([float(r[column]) for r in rows if int(r["env_steps"]) == s]) for s in every_60]
        np.testing.assert_allclose([e.value for e in acc.Scalars(tag)], means, rtol=1e-5)
    with np.load(trained / "evaluations.npz") as d:
        np.testing.assert_allclose(
            [e.value for e in acc.Scalars("eval/team_reward")], d["results"].mean(axis=1), rtol=1e-6
        )


def tensorboard_steps(folder: Path) -> dict[str, list[int]]:
    """Each scalar tag of a TensorBoard run folder and its steps, in the order read."""
    acc = EventAccumulator(str(folder))
    acc.Reload()
    return {tag: [e.step for e in acc.Scalars(tag)] for tag in sorted(acc.Tags()["scalars"])}


def test_episode_csv_and_evaluations(trained):
    with (trained / "progress_episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == list(range(1, 9))
    assert all(int(r["length"]) == 30 for r in rows)
    # the 2 copies end together every 30 VecEnv steps = 60 env steps
    assert [int(r["env_steps"]) for r in rows] == [60, 60, 120, 120, 180, 180, 240, 240]
    with np.load(trained / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [120, 240])
        assert d["results"].shape == d["detection_rate"].shape == d["ep_lengths"].shape == (2, 2)
        np.testing.assert_array_equal(d["ep_lengths"], [[30, 30], [30, 30]])  # max_timesteps
        best = int(np.argmax(d["results"].mean(axis=1)))
        recorded = {k: d[k].copy() for k in ("results", "detection_rate", "closest_distance")}
    # this seeded run's numbers, stored (the untrained-then-240-step team detects nothing)
    np.testing.assert_allclose(
        recorded["results"],
        [[-2.192118468910701, -2.05061288983614], [-2.2033243679090253, -2.064240571902429]],
        rtol=1e-9,
    )
    np.testing.assert_array_equal(recorded["detection_rate"], [[0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(
        recorded["closest_distance"],
        [[0.35960122716389115, 0.1797528511953938], [0.35960122716389115, 0.19113530070449442]],
        rtol=1e-9,
    )
    best_model = MADDPG.load(trained / "best_model.zip")
    assert best_model.num_timesteps == [120, 240][best] * N_AGENTS
    # the recorded numbers are those of the saved models on the validation episodes
    from sb3_pmc.common.evaluation import evaluate_policy_episodes
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    final = MADDPG.load(trained / f"{NAME}.zip")
    for row, model in ((best, best_model), (1, final)):
        episodes = evaluate_policy_episodes(model, 2, VALIDATION_SEED, ENV_KWARGS, progress=False)
        for key, metric in (("results", "reward"), ("detection_rate", "detection_rate"),
                            ("closest_distance", "closest_distance")):  # fmt: skip
            np.testing.assert_allclose(
                recorded[key][row], [e[metric] for e in episodes], rtol=1e-12, err_msg=key
            )


def test_the_model_uses_sb3_units(trained):
    model = MADDPG.load(trained / f"{NAME}.zip")
    assert model.num_timesteps == 240 * N_AGENTS and model.env_steps == 240
    assert model.learning_starts == 30 * N_AGENTS
    assert model.buffer_size == 1000 * N_AGENTS
    assert model.train_freq.frequency == 8 // 2  # VecEnv steps of 2 copies
    assert model.lr_schedule(1.0) == pytest.approx(1e-3) and model.lr_schedule(0.0) == 0.0
    assert model.policy.actor.features_extractor.variant == "detections"
    sb3 = yaml.safe_load((trained / NAME / "sb3_kwargs.yml").read_text())
    assert sb3["total_timesteps"] == 240 * N_AGENTS and sb3["train_freq"] == 4


def test_model_loads_in_a_fresh_process_with_the_same_actions(trained, tmp_path):
    venv = make_parallel_vec_env(2, ENV_KWARGS, seed=123)
    obs = venv.reset()
    for _ in range(5):
        obs, *_ = venv.step(np.random.default_rng(0).uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
    venv.close()
    np.save(tmp_path / "obs.npy", obs)
    actions, _ = MADDPG.load(trained / f"{NAME}.zip").predict(obs, deterministic=True)
    script = textwrap.dedent(
        """
        import sys, numpy as np, torch
        torch.set_num_threads(1)
        from sb3_pmc.maddpg import MADDPG
        model = MADDPG.load(sys.argv[1])
        actions, _ = model.predict(np.load(sys.argv[2]), deterministic=True)
        np.save(sys.argv[3], actions)
        """
    )
    out = tmp_path / "actions.npy"
    subprocess.run(
        [sys.executable, "-c", script, str(trained / f"{NAME}.zip"), str(tmp_path / "obs.npy"), str(out)],
        check=True,
        cwd=tmp_path,
        timeout=120,
    )
    np.testing.assert_allclose(np.load(out), actions, atol=1e-6)


def test_enjoy_plays_the_run_and_writes_a_gif(trained, work, tmp_path, capsys):
    gif = tmp_path / "episode.gif"
    results = enjoy_command.main(
        ["--env", NAME, "-f", str(work / "logs"), "--episodes", "2", "--gif", str(gif)]
    )
    assert len(results) == 2 and all(r["length"] == 30 for r in results)
    assert gif.stat().st_size > 0 and gif.read_bytes()[:6] == b"GIF89a"
    assert "episode 1 (seed 100001): detection rate" in capsys.readouterr().out
    # a folder that holds <name>.zip directly (pretrained/); the run's env kwargs are not there,
    # and the model was trained with max_timesteps 30: refused under the default 4320
    pretrained = tmp_path / "pretrained"
    pretrained.mkdir()
    shutil.copy(trained / f"{NAME}.zip", pretrained)
    flags = ["--env", "FugitiveEscape-v0", "--variant", "Detections", "-f", str(pretrained), "--no-render",
             "-n", "10"]  # fmt: skip
    with pytest.raises(ValueError, match="trained with max_timesteps=30, but the env has max_timesteps=4320"):
        enjoy_command.main(flags)
    assert enjoy_command.main([*flags, "--env-kwargs", "max_timesteps:30"]) == [None]
    with pytest.raises(FileNotFoundError, match=r"best_model\.zip"):
        enjoy_command.main(["--env", NAME, "-f", str(pretrained), "--load-best", "--no-render"])


# -- Ctrl-C, --resume, -i -----------------------------------------------------------------
class InterruptAt(BaseCallback):
    """Raise KeyboardInterrupt once the run reaches ``env_steps`` (a Ctrl-C)."""

    def __init__(self, env_steps: int) -> None:
        super().__init__()
        self.env_steps = env_steps

    def _on_step(self) -> bool:
        if self.model.env_steps >= self.env_steps:
            raise KeyboardInterrupt
        return True


def test_ctrl_c_saves_and_resume_continues(work):
    args = train_args(work, "--eval-freq", "-1", "--save-freq", "60", "--save-replay-buffer", logs="logs_int")
    run = train_main(args, callbacks=[InterruptAt(150)])
    final = MADDPG.load(run / f"{NAME}.zip")
    assert final.env_steps == 150
    checkpoint = MADDPG.load(run / "rl_model_120_steps.zip")
    assert checkpoint.env_steps == 120
    assert (run / "replay_buffer.pkl").is_file()
    assert sorted(p.name for p in run.glob("rl_model_replay_buffer_*")) == [
        "rl_model_replay_buffer_120_steps.pkl"
    ]
    with (run / "progress_episodes.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 4  # 2 copies x 2 episodes of 30 steps

    resumed = train_main(
        ["--resume", *train_args(work, "--eval-freq", "-1", "--save-freq", "60", logs="logs_int")]
    )
    assert resumed == run  # the same run folder
    model = MADDPG.load(run / f"{NAME}.zip")
    # SB3 stops at the end of the rollout that reaches the total: up to train_freq (8) past it
    assert 240 <= model.env_steps < 240 + 8 and model.num_timesteps > final.num_timesteps
    assert MADDPG.load(run / "rl_model_180_steps.zip").env_steps == 180
    with (run / "progress_episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    # the episodes cut by the interrupt are lost: the resumed envs start afresh at 150
    assert [int(r["episode"]) for r in rows] == list(range(1, 7))
    assert [int(r["env_steps"]) for r in rows[4:]] == [150 + 60] * 2
    assert "--resume" in (run / NAME / "command.txt").read_text().splitlines()[-1]
    # nothing left to do: returns at once
    assert train_main(["--resume", *train_args(work, logs="logs_int")]) == run


class StopAt(BaseCallback):
    """End training early (a callback returning ``False``) at ``env_steps``."""

    def __init__(self, env_steps: int) -> None:
        super().__init__()
        self.env_steps = env_steps

    def _on_step(self) -> bool:
        return self.model.env_steps < self.env_steps


def test_a_short_run_still_evaluates_at_the_end(work):
    # 64 env steps, far below the default --eval-freq (50 000)
    run = train_main(train_args(work, "-n", "64", "--save-freq", "-1", logs="logs_short"))
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [64])
        np.testing.assert_array_equal(d["n_episodes"], [2])
    assert MADDPG.load(run / "best_model.zip").env_steps == 64
    # --eval-freq -1: never, not even at the end
    args = train_args(work, "-n", "64", "--save-freq", "-1", "--eval-freq", "-1", logs="logs_never")
    run = train_main(args)
    assert not (run / "evaluations.npz").exists() and not (run / "best_model.zip").exists()


def test_final_evaluation_after_an_early_stop_but_not_after_ctrl_c(work):
    args = train_args(work, "--eval-freq", "60", "--save-freq", "-1", logs="logs_stop")
    run = train_main(args, callbacks=[StopAt(90)])
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [60, 90])  # the last step of the run
    # Ctrl-C: the model is saved at once, no evaluation added
    args = train_args(work, "--eval-freq", "60", "--save-freq", "-1", logs="logs_int_eval")
    run = train_main(args, callbacks=[InterruptAt(90)])
    assert MADDPG.load(run / f"{NAME}.zip").env_steps == 90
    with np.load(run / "evaluations.npz") as d:
        np.testing.assert_array_equal(d["timesteps"], [60])


def test_trained_agent_starts_a_new_run(trained, work):
    args = train_args(
        work, "-i", str(trained / f"{NAME}.zip"), "-n", "64", "--eval-freq", "-1", logs="logs_i"
    )
    run = train_main(args)
    assert run == work / "logs_i" / "maddpg" / f"{NAME}_1"
    model = MADDPG.load(run / f"{NAME}.zip")
    assert model.env_steps == 64  # counted afresh, as the zoo's -i
    start = MADDPG.load(trained / f"{NAME}.zip")
    shapes = {k: v.shape for k, v in model.policy.state_dict().items()}
    assert shapes == {k: v.shape for k, v in start.policy.state_dict().items()}


# -- the filter variant ---------------------------------------------------------------------
def test_filter_variant_trains_and_logs_the_filter_likelihood(work):
    import fugitive_escape
    from sb3_pmc.filters import PMCFilter

    checkpoint = work / "pmc.pt"
    torch.manual_seed(0)  # the filter's initial weights: the pinned numbers below depend on them
    PMCFilter(fugitive_escape.make("FugitiveEscape-v0", **ENV_KWARGS).unwrapped.layout, hidden=4).save(
        checkpoint
    )
    block = {
        **TINY,
        "n_timesteps": 60,
        "policy_kwargs": {
            "net_arch": [8],
            "features_extractor": {"variant": "filter", "filter_checkpoint": str(checkpoint)},
        },
    }
    conf = write_conf(work / "filter.yml", {NAME: block})
    run = train_main(
        train_args(work, "--eval-freq", "60", "--diagnostics-episodes", "1", conf=conf, logs="logs_filter")
    )
    model = MADDPG.load(run / f"{NAME}.zip")
    extractor = model.policy.actor.features_extractor
    assert isinstance(extractor, FilterFeaturesExtractor) and extractor.variant == "filter"
    assert model.policy_kwargs["features_extractor_kwargs"]["filter_spec"]["arch"] == "pmc"
    with np.load(run / "evaluations.npz") as d:
        assert d["filter_ll"].shape == (1,) and np.isfinite(d["filter_ll"]).all()
        recorded_ll = float(d["filter_ll"][0])
    # the recorded value: the checkpoint filter's mean log-likelihood of the true position
    # (map units) over every searcher observation of the 2 validation episodes of the model
    from sb3_pmc.common.evaluation import evaluate_policy_episodes
    from sb3_pmc.filters import load_filter, log_likelihood
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    filt, lls = load_filter(checkpoint), []

    def score(obs, infos):
        truth = np.stack([i["evader_position"] for i in infos]) / 2428.0
        with torch.no_grad():
            lls.append(
                log_likelihood(filt(torch.as_tensor(obs)), torch.as_tensor(truth, dtype=torch.float32))
            )

    evaluate_policy_episodes(model, 2, VALIDATION_SEED, ENV_KWARGS, progress=False, on_step=score)
    assert sum(len(x) for x in lls) == 2 * 31 * N_AGENTS  # the reset and 30 steps, every searcher
    assert recorded_ll == pytest.approx(float(torch.cat(lls).double().mean()), rel=1e-5)
    assert recorded_ll == pytest.approx(-2.2408957481384277, rel=1e-6)  # this seeded run's, stored
    acc = EventAccumulator(str(work / "tb_logs_filter" / NAME / "MADDPG_1"))
    acc.Reload()
    assert "eval/filter_ll" in acc.Tags()["scalars"]
    # --diagnostics-episodes: where the team falls short, at each evaluation
    assert {"diag/swap_gap", "diag/median_distance_r100", "diag/losses_per_episode"} <= set(
        acc.Tags()["scalars"]
    )
    steps = tensorboard_steps(work / "tb_logs_filter" / NAME / "MADDPG_1")
    assert {"eval/filter_ll", "train/critic_loss", "rollout/team_reward"} <= set(steps)
    assert steps == {tag: [60] for tag in steps}


def test_an_online_filter_logs_its_loss_on_the_env_step_axis(work):
    """``train/filter_nll`` (the filter fitted during the run) on the same x-axis as every
    other scalar: the env step of the run's one evaluation and dump."""
    import fugitive_escape
    from sb3_pmc.filters import PMCFilter

    checkpoint = work / "pmc_online.pt"
    torch.manual_seed(0)
    PMCFilter(fugitive_escape.make("FugitiveEscape-v0", **ENV_KWARGS).unwrapped.layout, hidden=4).save(
        checkpoint
    )
    block = {
        **TINY,
        "n_timesteps": 60,
        "policy_kwargs": {
            "net_arch": [8],
            "features_extractor": {"variant": "filter", "filter_checkpoint": str(checkpoint)},
        },
        "online_filter": {"batch_size": 16},
    }
    conf = write_conf(work / "filter_online.yml", {NAME: block})
    train_main(
        train_args(work, "--eval-freq", "60", "--diagnostics-episodes", "1", conf=conf, logs="logs_online")
    )
    steps = tensorboard_steps(work / "tb_logs_online" / NAME / "MADDPG_1")
    assert {"eval/filter_ll", "train/filter_nll", "train/critic_loss", "rollout/team_reward"} <= set(steps)
    assert steps == {tag: [60] for tag in steps}


# -- the schema ---------------------------------------------------------------------------
def check(block_updates: dict) -> dict:
    return validate_hyperparams({**TINY, **block_updates}, "test.yml [X]")


@pytest.mark.parametrize(
    ("update", "pattern"),
    [
        ({"lerning_rate": 1e-3}, r"unknown key 'lerning_rate' \(did you mean 'learning_rate'\?\)"),
        ({"policy_kwargs": {"net_arc": [8]}}, r"'policy_kwargs\.net_arc' \(did you mean 'net_arch'\?\)"),
        ({"batch_size": "big"}, r"'batch_size': expected an integer, got str"),
        ({"batch_size": True}, r"'batch_size': expected an integer, got bool"),
        ({"gamma": "1e-3x"}, r"'gamma': expected a number, got str '1e-3x'"),
        ({"gamma": "nan"}, r"'gamma': expected a number, got str 'nan'"),
        ({"gamma": float("nan")}, r"'gamma': expected a finite number"),
        ({"batch_size": "2.5"}, r"'batch_size': expected an integer, got str '2.5'"),
        ({"learning_rate": "lin_1_000"}, r"'learning_rate': expected a number or lin_"),
        ({"gamma": 1.5}, r"'gamma': must be in"),
        ({"learning_rate": "lin_fast"}, r"'learning_rate': expected a number or lin_"),
        ({"policy_kwargs": {"activation_fn": "os.system"}}, r"'policy_kwargs\.activation_fn'.*allow-list"),
        ({"policy_kwargs": {"activation_fn": "torch.nn.Relu"}}, r"did you mean 'torch\.nn\.ReLU'"),
        ({"policy_kwargs": "dict(net_arch=[8])"}, r"'policy_kwargs': must be a YAML mapping"),
        ({"noise_type": "gaussian"}, r"'noise_type': unknown noise type 'gaussian'"),
        ({"noise_type": None}, r"'noise_std': noise_type and noise_std go together"),
        ({"env_kwargs": {"max_timestep": 30}}, r"'env_kwargs': unknown argument\(s\) max_timestep"),
        ({"train_freq": [1, "epoch"]}, r"'train_freq'"),
        (
            {"policy_kwargs": {"features_extractor": {"variant": "filter"}}},
            r"'policy_kwargs\.features_extractor\.filter_checkpoint'",
        ),
        (
            {"policy_kwargs": {"features_extractor": {"variant": "base", "offset_unit": 50.0}}},
            r"'policy_kwargs\.features_extractor\.offset_unit': only variant filter takes it",
        ),
        (
            {
                "policy_kwargs": {
                    "features_extractor": {
                        "variant": "filter",
                        "filter_checkpoint": "f.pt",
                        "offset_unit": -5.0,
                    }
                }
            },
            r"'policy_kwargs\.features_extractor\.offset_unit': must be in",
        ),
        (
            {
                "policy_kwargs": {
                    "features_extractor": {
                        "variant": "filter",
                        "filter_checkpoint": "f.pt",
                        "append_last_detection": "yes",
                    }
                }
            },
            r"'policy_kwargs\.features_extractor\.append_last_detection': expected true or false",
        ),
    ],
)
def test_bad_keys_and_values_name_the_key(update, pattern):
    with pytest.raises(ValueError, match=r"^test\.yml \[X\]: .*" + pattern):
        check(update)


def test_config_errors_stop_the_cli_before_any_run(work, tmp_path):
    marker = tmp_path / "pwned"
    evil = {**TINY, "policy_kwargs": f"__import__('pathlib').Path({str(marker)!r}).touch()"}
    for blocks, pattern in [
        ({NAME: {**TINY, "lerning_rate": 1e-3}}, "did you mean 'learning_rate'"),
        ({NAME: evil}, "not a string"),
        ({NAME.replace("Detections", "Detection"): TINY}, rf"no block '{NAME}' \(did you mean"),
    ]:
        conf = write_conf(tmp_path / "bad.yml", blocks)
        with pytest.raises(ConfigError, match=pattern):
            train_main(train_args(work, conf=conf, logs="logs_bad"))
    with pytest.raises(ConfigError, match="'batch_size': expected an integer"):
        train_main(train_args(work, "-params", "batch_size:many", logs="logs_bad"))
    with pytest.raises(ConfigError, match=r"overlap sb3_pmc\.evaluate's test episodes"):
        train_main([*train_args(work, logs="logs_bad"), "--seed", "100000"])
    assert not marker.exists()  # never eval()ed
    assert not (work / "logs_bad").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["-n", "-5"], "--n-timesteps -5: must be > 0 env steps (leave -n out for the config's)"),
        (["-n", "0"], "--n-timesteps 0: must be > 0 env steps (leave -n out for the config's)"),
        (["--eval-freq", "0"], "--eval-freq 0: must be >= 1 env steps, or -1 (never)"),
        (["--eval-freq", "-5"], "--eval-freq -5: must be >= 1 env steps, or -1 (never)"),
        (["--save-freq", "0"], "--save-freq 0: must be >= 1 env steps, or -1 (never)"),
        (["--eval-episodes", "0"], "--eval-episodes 0: must be >= 1"),
        (["--n-envs", "0"], "--n-envs 0: must be >= 1"),
        (["--log-interval", "0"], "--log-interval 0: must be >= 1 episodes, or -1 (n_envs)"),
        (["--num-threads", "0"], "--num-threads 0: must be >= 1, or -1 (torch's default)"),
        (["--seed", "-5"], "--seed -5: must be >= 0, or -1 (random)"),
    ],
)
def test_numeric_flags_out_of_range_are_refused(work, flags, message):
    with pytest.raises(ConfigError) as err:
        train_main(train_args(work, *flags, logs="logs_bad"))
    assert str(err.value) == message
    assert not (work / "logs_bad").exists()


def test_the_cli_refuses_a_negative_n_with_exit_status_2(work, capsys):
    with pytest.raises(SystemExit) as exit_info:
        train_cli(train_args(work, "-n", "-5", logs="logs_bad"))
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == (
        "error: --n-timesteps -5: must be > 0 env steps (leave -n out for the config's)\n"
    )
    assert not (work / "logs_bad").exists()


def test_an_unwritable_log_folder_or_a_bad_device_is_one_line_before_anything_is_built(
    work, tmp_path, capsys
):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for flags, message in (
        (
            ["-f", "/proc/x"],
            "-f/--log-folder /proc/x: cannot write /proc/x/maddpg (No such file or directory)",
        ),
        (
            ["-f", str(blocker / "logs")],
            f"-f/--log-folder {blocker}/logs: cannot write {blocker}/logs/maddpg ({blocker} is a file, not a folder)",
        ),
        (
            ["--device", "bogus"],
            "--device 'bogus': not a torch device (auto, cpu, cuda, cuda:<index>, mps, ...)",
        ),
    ):
        args = [*train_args(work, logs="logs_bad"), *flags]
        with pytest.raises(SystemExit) as exit_info:
            train_cli(args)
        assert exit_info.value.code == 2
        assert capsys.readouterr().err == f"error: {message}\n"
    assert not (work / "logs_bad").exists() and blocker.read_text() == ""
    # a config or seed refused creates no folder; a good one creates the log folder at once
    new = tmp_path / "new" / "logs"
    with pytest.raises(ConfigError, match="overlap"):
        train_main([*train_args(work), "-f", str(new), "--seed", "100000"])
    assert not (tmp_path / "new").exists()
    from sb3_pmc.zoo.experiment import ExperimentManager

    ExperimentManager([*train_args(work), "-f", str(new)])
    assert [p.name for p in new.iterdir()] == ["maddpg"] and not any((new / "maddpg").iterdir())


def test_lin_schedule_values_and_pickling():
    schedule = parse_schedule("lin_5e-4")
    assert isinstance(schedule, LinearSchedule)
    assert schedule(1.0) == pytest.approx(5e-4)  # start of training (progress_remaining 1)
    assert schedule(0.5) == pytest.approx(2.5e-4)
    assert schedule(0.0) == 0.0  # end of training
    assert pickle.loads(pickle.dumps(schedule)) == schedule
    assert parse_schedule(3e-4) == 3e-4
    assert parse_schedule("3e-4") == 3e-4  # a number string is a constant (sb3_pmc.zoo.schema)
    with pytest.raises(ValueError, match="'noise_std'"):
        parse_schedule("lin_-1", "noise_std")


def test_numbers_written_as_strings_are_numbers(tmp_path):
    # PyYAML reads 1e-3 and 3e5 as strings; the schema takes them as the numbers they are
    path = tmp_path / "c.yml"
    path.write_text(
        "X: {n_timesteps: 3e5, gamma: 9.9e-1, tau: 5e-3, learning_rate: 1e-3, batch_size: 1.28e2,\n"
        "    noise_type: normal, noise_std: 1e-1, train_freq: [1e0, episode]}\n"
    )
    raw = load_config_file(path)["X"]
    assert isinstance(raw["learning_rate"], str)  # what PyYAML gives
    hp = validate_hyperparams(raw, "c.yml [X]")
    assert hp == {
        "n_timesteps": 300_000,
        "gamma": 0.99,
        "tau": 0.005,
        "learning_rate": 0.001,
        "batch_size": 128,
        "noise_type": "normal",
        "noise_std": 0.1,
        "train_freq": [1, "episode"],
    }
    assert type(hp["n_timesteps"]) is int and type(hp["learning_rate"]) is float
    assert yaml.safe_load(yaml.safe_dump(hp)) == hp  # config.yml saves the numbers


def test_optimizer_kwargs_follow_the_optimizers_arguments(tmp_path):
    path = tmp_path / "c.yml"
    path.write_text(
        "X: {n_timesteps: 100, policy_kwargs: {net_arch: [8], optimizer_kwargs: {eps: 1e-5, weight_decay: 1e-4,\n"
        "    betas: [9e-1, 0.999], amsgrad: true}}}\n"
    )
    raw = load_config_file(path)["X"]
    assert raw["policy_kwargs"]["optimizer_kwargs"]["eps"] == "1e-5"  # what PyYAML gives
    hp = validate_hyperparams(raw, "c.yml [X]")
    assert hp["policy_kwargs"]["optimizer_kwargs"] == {
        "eps": 1e-05, "weight_decay": 0.0001, "betas": [0.9, 0.999], "amsgrad": True
    }  # fmt: skip
    venv = make_parallel_vec_env(1, ENV_KWARGS, seed=0)
    model = MADDPG(env=venv, **resolve(hp, venv.n_agents, venv.layout, 2).model_kwargs)
    group = model.policy.actor.optimizer.param_groups[0]
    assert (group["eps"], group["weight_decay"], tuple(group["betas"]), group["amsgrad"]) == (
        1e-05, 0.0001, (0.9, 0.999), True
    )  # fmt: skip
    venv.close()
    sgd = validate_hyperparams(
        {"n_timesteps": 1, "policy_kwargs": {"optimizer_class": "torch.optim.SGD",
                                             "optimizer_kwargs": {"momentum": "9e-1", "nesterov": True}}}
    )  # fmt: skip
    assert sgd["policy_kwargs"]["optimizer_kwargs"] == {"momentum": 0.9, "nesterov": True}
    for kwargs, message in (
        ({"epss": 1}, r"unknown key 'policy_kwargs\.optimizer_kwargs\.epss' \(did you mean 'eps'\?\)"),
        ({"eps": "tiny"}, r"'policy_kwargs\.optimizer_kwargs\.eps': expected a number, got str 'tiny'"),
        ({"betas": [0.9]}, r"'policy_kwargs\.optimizer_kwargs\.betas': expected a list of 2 numbers"),
        ({"amsgrad": "yes"}, r"'policy_kwargs\.optimizer_kwargs\.amsgrad': expected true or false"),
        (
            {"lr": 1e-3},
            r"'policy_kwargs\.optimizer_kwargs\.lr': the learning rate is the block's learning_rate",
        ),
        ({"nesterov": True}, r"unknown key 'policy_kwargs\.optimizer_kwargs\.nesterov'"),  # Adam's, not SGD's
    ):
        with pytest.raises(ValueError, match=message):
            validate_hyperparams({"n_timesteps": 1, "policy_kwargs": {"optimizer_kwargs": kwargs}})


def test_the_default_configs_are_found_through_the_package():
    from sb3_pmc import fit_filter
    from sb3_pmc.zoo import train as zoo_train
    from sb3_pmc.zoo.config import default_config_path

    # an editable install or a source checkout: the repository's top-level zoo_configs/
    assert default_config_path("maddpg").resolve() == (ROOT / "zoo_configs" / "maddpg.yml").resolve()
    assert default_config_path("matd3") == default_config_path("maddpg")
    assert default_config_path("filters").resolve() == (ROOT / "zoo_configs" / "filters.yml").resolve()
    assert default_config_path("maddpg") == zoo_train.DEFAULT_CONF
    assert default_config_path("filters") == fit_filter.DEFAULT_CONF
    with pytest.raises(ValueError, match=r"no default config for 'ppo'; known: maddpg, matd3, filters"):
        default_config_path("ppo")


def test_env_steps_are_converted_to_sb3_units():
    hp = {"n_timesteps": 1000, "n_envs": 4, "learning_starts": 100, "buffer_size": 5000, "train_freq": 64}
    assert env_steps_to_sb3(hp, 6) == {
        "total_timesteps": 6000,
        "learning_starts": 600,
        "actor_learning_starts": 0,
        "buffer_size": 30000,
        "train_freq": 16,  # VecEnv steps of 4 copies
    }
    assert env_steps_to_sb3({**hp, "actor_learning_starts": 50}, 6)["actor_learning_starts"] == 300
    assert env_steps_to_sb3({**hp, "n_envs": 8, "train_freq": 3}, 6)["train_freq"] == 1  # at least one
    assert env_steps_to_sb3({**hp, "train_freq": 100}, 6)["train_freq"] == 25
    assert env_steps_to_sb3({**hp, "train_freq": [2, "episode"]}, 6)["train_freq"] == (12, "episode")


def test_resolve_builds_maddpg_arguments_and_matd3_preset():
    venv = make_parallel_vec_env(1, ENV_KWARGS, seed=0)
    block = apply_overrides(TINY, ALGO_PRESETS["matd3"])
    block = apply_overrides(block, {"policy_kwargs.activation_fn": "torch.nn.Tanh", "policy_delay": 3})
    resolved = resolve(validate_hyperparams(block), venv.n_agents, venv.layout, 2)
    kw = resolved.model_kwargs
    assert kw["policy_kwargs"]["n_critics"] == 2 and kw["target_policy_noise"] == 0.2
    assert kw["policy_delay"] == 3  # -params come after the preset
    assert kw["policy_kwargs"]["features_extractor_class"] is DetectionsFeaturesExtractor
    assert kw["policy_kwargs"]["features_extractor_kwargs"] == {
        "variant": "detections",
        "layout": venv.layout.to_dict(),
    }
    import torch

    assert kw["policy_kwargs"]["activation_fn"] is torch.nn.Tanh
    assert kw["learning_rate"] == LinearSchedule(1e-3)
    np.testing.assert_allclose(kw["action_noise"]._sigma, [0.3, 0.3])
    assert resolved.noise_schedule == LinearSchedule(0.3)
    assert (kw["learning_starts"], kw["buffer_size"], kw["train_freq"]) == (180, 6000, 4)
    MADDPG(env=venv, **kw)  # accepted as they are
    venv.close()


def test_describe_mirrors_every_model_argument_once_in_the_same_order():
    """``describe()`` has each MADDPG argument of ``model_kwargs`` (YAML values, in the same
    order) after the two counts; a later change of ``model_kwargs`` does not reach it."""
    venv = make_parallel_vec_env(1, ENV_KWARGS, seed=0)
    block = {
        **TINY, "train_freq": [2, "episode"], "actor_learning_starts": 60, "bc_steps": 5, "bc_alpha": 2.0,
        "warmup": "policy", "normalize_rewards": True, "privileged_critic": True, "gamma": 0.9,
    }  # fmt: skip
    resolved = resolve(validate_hyperparams(block), venv.n_agents, venv.layout, 2)
    venv.close()
    kw, plain = resolved.model_kwargs, resolved.describe()
    assert list(plain) == ["total_timesteps", "n_agents", *kw]
    assert (plain["total_timesteps"], plain["n_agents"]) == (240 * N_AGENTS, N_AGENTS)
    assert (kw["train_freq"], plain["train_freq"]) == ((2 * N_AGENTS, "episode"), [2 * N_AGENTS, "episode"])
    assert (kw["learning_rate"], plain["learning_rate"]) == (LinearSchedule(1e-3), "lin_1e-3")
    assert plain["action_noise"] == "NormalActionNoise(sigma=0.3), sigma -> 0 linearly over 1 of training"
    as_is = ("policy", "learning_starts", "buffer_size", "actor_learning_starts", "warmup", "bc_steps",
             "bc_alpha", "batch_size", "gradient_steps", "gamma", "replay_buffer_kwargs", "privileged_critic")  # fmt: skip
    assert {k: plain[k] for k in as_is} == {k: kw[k] for k in as_is}
    kw["replay_buffer_kwargs"]["normalize_rewards"] = False
    assert resolved.describe()["replay_buffer_kwargs"] == {"normalize_rewards": True}


def test_the_shipped_config_has_every_paper_row():
    from sb3_pmc.zoo.config import default_config_path

    path = default_config_path("maddpg")
    blocks = load_config_file(path)
    rows = ["BaseObs", "Detections", "FC-Random", "FC-Heu", "PMC-Random", "PMC-Heu", "PMC-Heu-Lead"]
    rows += ["PMC-Heu-Lead-SpeedNoise", "PMC-Heu-Lead-RewardNorm", "PMC-Heu-Residual", "PMC-Heu-Cloned"]
    rows += [
        "PMC-Heu-Bounded",
        "PMC-Heu-Bounded-Maps",
        "PMC-Heu-Bounded-2Evaders",
        "PMC-Heu-Bounded-3Evaders",
    ]
    assert set(blocks) == {"FugitiveEscape-v0", *(f"FugitiveEscape-v0-{r}" for r in rows)}
    checked = {name: validate_hyperparams(select_block(blocks, name, path), name) for name in blocks}
    assert checked["FugitiveEscape-v0"] == checked["FugitiveEscape-v0-PMC-Heu"]
    extractors = {n: hp["policy_kwargs"]["features_extractor"] for n, hp in checked.items()}
    assert extractors["FugitiveEscape-v0-BaseObs"] == {"variant": "base"}
    assert extractors["FugitiveEscape-v0-FC-Random"]["filter_checkpoint"] == "data/filters/fc_random.pt"
    assert extractors["FugitiveEscape-v0-PMC-Heu"]["filter_checkpoint"] == "data/filters/pmc_heuristic.pt"
    lead = extractors["FugitiveEscape-v0-PMC-Heu-Lead"]
    assert (lead["append_last_detection"], lead["offset_unit"]) == (True, 50.0)
    assert lead["filter_checkpoint"] == "data/filters/pmc_heuristic.pt"
    speed = checked["FugitiveEscape-v0-PMC-Heu-Lead-SpeedNoise"]
    assert speed["policy_kwargs"]["features_extractor"] == lead and speed["noise_per_agent"] == "speed"
    assert checked["FugitiveEscape-v0-PMC-Heu-Lead"].get("noise_per_agent", "equal") == "equal"
    norm = checked["FugitiveEscape-v0-PMC-Heu-Lead-RewardNorm"]
    assert norm["policy_kwargs"]["features_extractor"] == lead and norm["normalize_rewards"] is True
    assert not checked["FugitiveEscape-v0-PMC-Heu-Lead"].get("normalize_rewards", False)
    residual = extractors["FugitiveEscape-v0-PMC-Heu-Residual"]
    assert residual == {**lead, "prior_action": "top_gaussian"}
    res_block = checked["FugitiveEscape-v0-PMC-Heu-Residual"]
    assert (res_block["actor_learning_starts"], res_block["residual_alpha"]) == (500_000, 2.5)
    cloned = checked["FugitiveEscape-v0-PMC-Heu-Cloned"]
    assert cloned["policy_kwargs"]["features_extractor"] == lead and cloned["warmup"] == "highest-prob"
    assert (cloned["bc_steps"], cloned["bc_alpha"], cloned["normalize_rewards"]) == (10000, 2.5, True)
    base = checked["FugitiveEscape-v0-BaseObs"]
    assert env_steps_to_sb3(base, 6)["train_freq"] == round(base["train_freq"] / base["n_envs"])


def test_the_shipped_configs_header_names_every_block_and_key():
    import re

    from sb3_pmc.maddpg.online_filter import DEFAULTS as ONLINE_FILTER_OPTIONS
    from sb3_pmc.zoo.config import FILTER_OPTIONS, HYPERPARAMS, POLICY_KWARGS, default_config_path

    path = default_config_path("maddpg")
    text = path.read_text()
    header = text[: text.index("\n_common:")]
    assert all(line.startswith("#") or not line.strip() for line in header.splitlines())
    words = set(re.findall(r"[A-Za-z0-9_.-]+", header))
    blocks = set(load_config_file(path))
    fe_keys = {"variant", "filter_checkpoint", "class", *FILTER_OPTIONS}
    keys = {*HYPERPARAMS, *POLICY_KWARGS, *fe_keys, *ONLINE_FILTER_OPTIONS}
    assert not blocks - words, f"blocks missing from the header: {sorted(blocks - words)}"
    assert not keys - words, f"keys missing from the header: {sorted(keys - words)}"


def test_lead_options_reach_the_extractor_and_the_row_label(tmp_path):
    from sb3_pmc.common.evaluation import model_label
    from sb3_pmc.filters import PMCFilter

    venv = make_parallel_vec_env(1, ENV_KWARGS, seed=0)
    checkpoint = tmp_path / "pmc_heuristic.pt"
    PMCFilter(venv.layout, hidden=4).save(checkpoint)
    fe = {"variant": "filter", "filter_checkpoint": str(checkpoint), "append_last_detection": True,
          "offset_unit": 50}  # fmt: skip
    resolved = resolve(validate_hyperparams({**TINY, "policy_kwargs": {"features_extractor": fe}}),
                       venv.n_agents, venv.layout, 2)  # fmt: skip
    fe_kwargs = resolved.model_kwargs["policy_kwargs"]["features_extractor_kwargs"]
    assert (fe_kwargs["append_last_detection"], fe_kwargs["offset_unit"]) == (True, 50.0)
    assert resolved.describe()["policy_kwargs"]["features_extractor_kwargs"] == {
        "variant": "filter", "filter_checkpoint": str(checkpoint), "append_last_detection": True, "offset_unit": 50.0
    }  # fmt: skip
    model = MADDPG(env=venv, **resolved.model_kwargs)
    extractor = model.policy.actor.features_extractor
    assert (extractor.append_last_detection, extractor.offset_unit) == (True, 50.0)
    assert model_label(model) == "PMC(Heu)+LastDet@50c+MADDPG"
    venv.close()


def test_a_prior_action_gets_the_envs_speeds_and_a_residual_label(tmp_path):
    from sb3_pmc.common.evaluation import model_label
    from sb3_pmc.filters import PMCFilter
    from sb3_pmc.zoo.experiment import agent_max_speeds

    venv = make_parallel_vec_env(1, ENV_KWARGS, seed=0)
    checkpoint = tmp_path / "pmc_heuristic.pt"
    PMCFilter(venv.layout, hidden=4).save(checkpoint)
    fe = {"variant": "filter", "filter_checkpoint": str(checkpoint), "prior_action": "top_gaussian"}
    hp = validate_hyperparams({**TINY, "policy_kwargs": {"features_extractor": fe}})
    with pytest.raises(ValueError, match=r"prior_action needs the agents' max speeds"):
        resolve(hp, venv.n_agents, venv.layout, 2)
    speeds = agent_max_speeds(ENV_KWARGS, venv.possible_agents)
    resolved = resolve(hp, venv.n_agents, venv.layout, 2, agent_speeds=speeds)
    fe_kwargs = resolved.model_kwargs["policy_kwargs"]["features_extractor_kwargs"]
    assert (fe_kwargs["prior_action"], fe_kwargs["agent_speeds"]) == ("top_gaussian", speeds)
    model = MADDPG(env=venv, **resolved.model_kwargs)
    assert model.policy.actor.residual and model_label(model) == "PMC(Heu)+Residual(Highest-Prob)+MADDPG"
    with pytest.raises(ValueError, match=r"prior_action.*expected one of 'top_gaussian'"):
        validate_hyperparams({**TINY, "policy_kwargs": {"features_extractor": {**fe, "prior_action": "x"}}})
    venv.close()


def test_a_missing_filter_checkpoint_is_named_with_the_command_that_makes_it(tmp_path):
    venv = make_parallel_vec_env(1, ENV_KWARGS, seed=0)
    fe = {"variant": "filter", "filter_checkpoint": str(tmp_path / "pmc_heuristic.pt")}
    hp = validate_hyperparams({**TINY, "policy_kwargs": {"features_extractor": fe}})
    with pytest.raises(ValueError, match=r"'policy_kwargs\.features_extractor\.filter_checkpoint'.*"
                       r"fit_filter --model pmc --data data/heuristic_train"):  # fmt: skip
        resolve(hp, venv.n_agents, venv.layout, 2)
    venv.close()


def test_table3s_bounded_row_at_budget_0_2_is_the_ablations_lead_residual_bounded_anchor():
    """The Table 3 row trains what the learning ablation chose on validation episodes."""
    from sb3_pmc.paper import learning_ablation, table3
    from sb3_pmc.zoo.config import default_config_path

    conf = default_config_path("maddpg")
    filt = Path(learning_ablation.FILTER)
    steps, starts, actor_starts = (round(v * 0.2) for v in table3._block_steps(conf, "PMC-Heu-Bounded"))
    row = table3.run_block(conf, "PMC-Heu-Bounded", steps, starts, filt, actor_starts)
    chosen = learning_ablation.run_block(
        learning_ablation.Run("lead_residual_bounded_anchor", 11, steps, 6, 20), conf
    )
    assert row == chosen
    assert (row["policy_kwargs"]["residual_scale"], row["policy_kwargs"]["residual_squash"]) == (
        0.2,
        "disc_st",
    )


def test_table3s_cloned_row_at_budget_0_2_is_the_ablations_lead_bc_anchor_long():
    """The Table 3 row trains what the learning ablation chose on validation episodes (its
    warm-up with the row's own filter, wherever Table 3 puts it)."""
    from sb3_pmc.paper import learning_ablation, table3
    from sb3_pmc.zoo.config import default_config_path, warmup_with_block_filter

    conf = default_config_path("maddpg")
    filt = Path(learning_ablation.FILTER)
    steps, starts, actor_starts = (round(v * 0.2) for v in table3._block_steps(conf, "PMC-Heu-Cloned"))
    row = table3.run_block(conf, "PMC-Heu-Cloned", steps, starts, filt, actor_starts)
    chosen = learning_ablation.run_block(learning_ablation.Run("lead_bc_anchor_long", 11, steps, 6, 20), conf)
    assert warmup_with_block_filter(row) == warmup_with_block_filter(chosen)
    assert warmup_with_block_filter(row)["warmup"] == f"highest-prob:{filt}"
    with pytest.raises(
        ValueError, match=r"'warmup': 'highest-prob' drives the warm-up with the block's own filter"
    ):
        warmup_with_block_filter(validate_hyperparams({"n_timesteps": 10, "warmup": "highest-prob"}))
