"""The training loop of ``python -m sb3_pmc.train`` (rl-baselines3-zoo's flags and layout).

::

    python -m sb3_pmc.train --algo maddpg --env FugitiveEscape-v0 --variant BaseObs \\
        -tb runs/ --eval-freq 50000 --save-freq 50000 --seed 0

Reads block ``<env>[-<variant>]`` of the config (default ``zoo_configs/maddpg.yml``),
applies the ``--algo`` preset (``matd3``: twin critics, policy delay 2, target noise 0.2),
then ``-params`` overrides, builds the VecEnv, checks every key at start-up and trains.
All step counts (YAML and flags) are env steps; see :mod:`sb3_pmc.zoo.config` for the
conversion into SB3's agent rows and VecEnv steps.

Run folder, as the zoo's (``<name>`` is the block name, e.g. ``FugitiveEscape-v0-BaseObs``)::

    <log folder>/<algo>/<name>_<n>/
        <name>.zip                       final model (also written on Ctrl-C)
        best_model.zip                   best mean evaluation team reward
        rl_model_<env steps>_steps.zip   checkpoints (--save-freq)
        evaluations.npz                  every evaluation (timesteps in env steps)
        progress_episodes.csv            one line per finished training episode
        replay_buffer.pkl                with --save-replay-buffer
        <name>/config.yml                the hyperparameters used (env steps; reloadable)
        <name>/sb3_kwargs.yml            the same in SB3's units, for reading
        <name>/args.yml                  the command-line arguments (seed included)
        <name>/command.txt               the command (resumes appended)
    <tensorboard log>/<name>/MADDPG_<n>/ TensorBoard events (MATD3_<n> for matd3)

Ctrl-C saves ``<name>.zip`` atomically and returns normally; ``--resume`` continues the
newest run of ``<name>`` from its most advanced saved model.
"""

from __future__ import annotations

import argparse
import csv
import glob
import io
import json
import os
import shlex
import sys
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback

from sb3_pmc.cli import parse_kwargs
from sb3_pmc.evaluate import EVAL_SEED
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.provenance import write_text
from sb3_pmc.vec_env import make_vec_env
from sb3_pmc.zoo.callbacks import (
    VALIDATION_SEED,
    CheckpointCallback,
    EpisodeLogCallback,
    EvalCallback,
    NoiseDecayCallback,
    ProgressBarCallback,
    atomic_save_model,
    atomic_save_replay_buffer,
)
from sb3_pmc.zoo.config import (
    ALGO_PRESETS,
    apply_overrides,
    load_config_file,
    resolve,
    run_name,
    select_block,
    validate_hyperparams,
)

#: the repository's config, next to the package (an editable install or a source checkout)
DEFAULT_CONF = Path(__file__).resolve().parents[2] / "zoo_configs" / "maddpg.yml"
#: TensorBoard run names (``<tb>/<name>/<TB_NAME>_<n>``)
TB_NAMES = {"maddpg": "MADDPG", "matd3": "MATD3"}
#: sb3_pmc.evaluate's test episodes: a training seed range must not overlap them
TEST_SEEDS = range(EVAL_SEED, EVAL_SEED + 10_000)
EPISODE_CSV = "progress_episodes.csv"


class ConfigError(ValueError):
    """A bad config, flag or seed, found at start-up (before any training)."""


def build_parser(prog: str = "python -m sb3_pmc.train") -> argparse.ArgumentParser:
    """The zoo's flags (step counts in env steps)."""
    p = argparse.ArgumentParser(prog=prog, description="Train MADDPG / MATD3 from a zoo-style YAML config.")
    p.add_argument(
        "--algo", default="maddpg", choices=sorted(ALGO_PRESETS), help="matd3 = MADDPG + TD3 tricks"
    )
    p.add_argument("--env", default="FugitiveEscape-v0", help="env id, or env id + '-<variant>'")
    p.add_argument("--variant", default=None, help="config block <env>-<variant>, e.g. BaseObs, PMC-Heu")
    p.add_argument("-conf", "--conf-file", default=None, help=f"YAML config (default {DEFAULT_CONF})")
    p.add_argument("-n", "--n-timesteps", type=int, default=-1, help="env steps (overrides the config)")
    p.add_argument("--seed", type=int, default=-1, help="seed (-1: random)")
    p.add_argument("-f", "--log-folder", default="logs", help="log folder")
    p.add_argument("-tb", "--tensorboard-log", default="", help="TensorBoard folder ('' for none)")
    p.add_argument("--eval-freq", type=int, default=50_000, help="evaluate every N env steps (-1: never)")
    p.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    p.add_argument("--save-freq", type=int, default=50_000, help="checkpoint every N env steps (-1: never)")
    p.add_argument("--save-replay-buffer", action="store_true", help="save the replay buffer with the model")
    p.add_argument("--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE", help="env arguments")
    p.add_argument(
        "-params", "--hyperparams", nargs="+", default=[], metavar="KEY:VALUE", help="config overrides"
    )
    p.add_argument("-i", "--trained-agent", default="", help="start from this model .zip (a new run)")
    p.add_argument("--resume", action="store_true", help="continue the newest run from its last save")
    p.add_argument("--n-envs", type=int, default=None, help="env copies (overrides the config)")
    p.add_argument(
        "--vec-env", default="dummy", choices=["dummy", "subproc"], help="copies in this process or not"
    )
    p.add_argument("--device", default="auto", help="torch device")
    p.add_argument("--num-threads", type=int, default=-1, help="torch threads (-1: torch's default)")
    p.add_argument(
        "--log-interval", type=int, default=-1, help="print every N training episodes (-1: n_envs)"
    )
    p.add_argument("--verbose", type=int, default=1, help="0: quiet, 1: info")
    p.add_argument(
        "-P",
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: on a TTY)",
    )
    return p


def get_latest_run_id(log_path: str | os.PathLike, name: str) -> int:
    """The largest ``n`` of the ``<name>_<n>`` folders in ``log_path`` (0 if none)."""
    best = 0
    for path in glob.glob(os.path.join(glob.escape(str(log_path)), f"{glob.escape(name)}_[0-9]*")):
        head, _, run_id = os.path.basename(path).rpartition("_")
        if head == name and run_id.isdigit():
            best = max(best, int(run_id))
    return best


def saved_num_timesteps(path: str | os.PathLike) -> int:
    """SB3's ``num_timesteps`` stored in a model zip (read without loading the model)."""
    with zipfile.ZipFile(path) as archive:
        return int(json.loads(archive.read("data"))["num_timesteps"])


def last_saved_model(run_dir: Path, name: str) -> tuple[Path, Path | None]:
    """The most advanced of ``<name>.zip`` and the checkpoints, and its replay buffer if saved.

    :raises ValueError: the run has no saved model.
    """
    candidates = [run_dir / f"{name}.zip", *run_dir.glob("rl_model_*_steps.zip")]
    candidates = [c for c in candidates if c.is_file()]
    if not candidates:
        raise ValueError(
            f"{run_dir} has no saved model to resume from (no {name}.zip, no rl_model_*_steps.zip)"
        )
    model = max(candidates, key=lambda p: (saved_num_timesteps(p), p.name == f"{name}.zip"))
    if model.name == f"{name}.zip":
        buffer = run_dir / "replay_buffer.pkl"
    else:
        steps = model.name.removeprefix("rl_model_").removesuffix("_steps.zip")
        buffer = run_dir / f"rl_model_replay_buffer_{steps}_steps.pkl"
    return model, buffer if buffer.is_file() else None


def _kwargs(items: list[str], flag: str) -> dict[str, Any]:
    try:
        return parse_kwargs(items)
    except argparse.ArgumentTypeError as err:
        raise ValueError(f"{flag}: {err}") from None


def _check_seed(seed: int, n_envs: int, n_eval: int) -> None:
    train = range(seed, seed + n_envs)
    for other, what in (
        (TEST_SEEDS, "sb3_pmc.evaluate's test episodes"),
        (range(VALIDATION_SEED, VALIDATION_SEED + n_eval), "the evaluation episodes"),
    ):
        if train.start < other.stop and other.start < train.stop:
            raise ValueError(
                f"--seed {seed}: training episodes seeded {train.start}..{train.stop - 1} overlap "
                f"{what} (seeds {other.start}..{other.stop - 1}); pick another seed"
            )


def _truncate_episode_csv(path: Path, env_steps: int) -> int:
    """Drop the lines of training past ``env_steps`` (lost with a resumed checkpoint); return
    the number of episodes kept."""
    if not path.exists():
        return 0
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    kept = [r for r in rows if int(r["env_steps"]) <= env_steps]
    if len(kept) != len(rows):
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(kept)
        write_text(path, buf.getvalue())
    return int(kept[-1]["episode"]) if kept else 0


def _dump_yaml(path: Path, data: Any) -> None:
    write_text(path, yaml.safe_dump(data, sort_keys=True, default_flow_style=None))


def main(argv: Sequence[str] | None = None, callbacks: Sequence[BaseCallback] | None = None) -> Path:
    """Train as the command line says; return the run folder.

    :param argv: the arguments (default ``sys.argv[1:]``).
    :param callbacks: extra SB3 callbacks, run after the built-in ones.
    :raises ValueError: a bad config (key, type, class path, block), flag or seed, at start-up.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        setup = _setup(args)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    name, run_dir, hp, seed, resume_from, resume_buffer = setup
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)
    n_envs = hp.get("n_envs", 1)
    num_cpus = min(n_envs, os.cpu_count() or 1) if args.vec_env == "subproc" else 0
    venv = make_vec_env(n_copies=n_envs, env_kwargs=hp.get("env_kwargs"), seed=seed, num_cpus=num_cpus)
    try:
        try:
            resolved = resolve(hp, venv.n_agents, venv.layout, int(np.prod(venv.action_space.shape)))
        except ValueError as err:
            raise ConfigError(f"{run_dir.name}: {err}") from None
        return _train(
            args, argv, name, run_dir, hp, resolved, venv, seed, resume_from, resume_buffer, callbacks
        )
    finally:
        venv.close()


def _setup(args: argparse.Namespace) -> tuple[str, Path, dict[str, Any], int, Path | None, Path | None]:
    """Check the flags, read and check the config; no env, no model yet.

    :return: block name, run folder, validated hyperparameters, seed, and for ``--resume``
        the model and replay buffer to continue from.
    """
    if args.resume and args.trained_agent:
        raise ValueError("--resume and --trained-agent exclude each other")
    if args.eval_episodes < 1:
        raise ValueError(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
    if args.trained_agent and not os.path.isfile(args.trained_agent):
        raise ValueError(f"--trained-agent {args.trained_agent!r}: no such file")
    name = run_name(args.env, args.variant)[2]
    env_kwargs = _kwargs(args.env_kwargs, "--env-kwargs")
    overrides = _kwargs(args.hyperparams, "--hyperparams")

    log_path = Path(args.log_folder) / args.algo
    resume_from, resume_buffer = None, None
    if args.resume:
        run_id = get_latest_run_id(log_path, name)
        if run_id == 0:
            raise ValueError(f"--resume: no run of {name} under {log_path}")
        run_dir = log_path / f"{name}_{run_id}"
        if not (run_dir / name / "config.yml").is_file() or not (run_dir / name / "args.yml").is_file():
            raise ValueError(f"--resume: {run_dir / name} has no config.yml and args.yml")
        saved = yaml.safe_load((run_dir / name / "config.yml").read_text())
        saved_args = yaml.safe_load((run_dir / name / "args.yml").read_text())
        if args.n_timesteps > 0:
            saved["n_timesteps"] = args.n_timesteps
        hp = validate_hyperparams(saved, f"{run_dir / name / 'config.yml'}")
        seed = int(saved_args["seed"])
        resume_from, resume_buffer = last_saved_model(run_dir, name)
    else:
        conf = args.conf_file or str(DEFAULT_CONF)
        block = select_block(load_config_file(conf), name, conf)
        block = apply_overrides(block, ALGO_PRESETS[args.algo])
        block = apply_overrides(block, overrides)
        if env_kwargs:  # merged into the config's (the zoo replaces them whole)
            block["env_kwargs"] = {**(block.get("env_kwargs") or {}), **env_kwargs}
        if args.n_envs is not None:
            block["n_envs"] = args.n_envs
        if args.n_timesteps > 0:
            block["n_timesteps"] = args.n_timesteps
        hp = validate_hyperparams(block, f"{conf} [{name}]")
        seed = args.seed if args.seed >= 0 else int(np.random.default_rng().integers(1_000, 90_000))
        run_dir = log_path / f"{name}_{get_latest_run_id(log_path, name) + 1}"
    _check_seed(seed, hp.get("n_envs", 1), args.eval_episodes)
    return name, run_dir, hp, seed, resume_from, resume_buffer


def _train(args, argv, name, run_dir, hp, resolved, venv, seed, resume_from, resume_buffer, extra) -> Path:
    params_dir = run_dir / name
    tb = os.path.join(args.tensorboard_log, name) if args.tensorboard_log else None
    model_kwargs = dict(resolved.model_kwargs)
    if resume_from is not None:
        load_kwargs = {"device": args.device, **({"tensorboard_log": tb} if tb else {})}
        model = MADDPG.load(resume_from, env=venv, **load_kwargs)
        print(f"Resuming {run_dir} from {resume_from} ({model.env_steps} env steps)")
        if resume_buffer is not None:
            model.load_replay_buffer(resume_buffer)
        else:
            # an empty buffer: collect learning_starts env steps again before updating
            warnings.warn(f"no replay buffer saved with {resume_from.name}: it starts empty", stacklevel=2)
            model.learning_starts = model.num_timesteps + model_kwargs["learning_starts"]
        venv.seed(seed + model.env_steps)  # new episodes, not a replay of the first ones
        with (params_dir / "command.txt").open("a") as f:
            f.write("\n" + shlex.join(["python", "-m", "sb3_pmc.train", *argv]))
        reset = False
    else:
        if args.trained_agent:
            # the config's hyperparameters, the agent's networks (as the zoo's -i)
            overrides = {k: v for k, v in model_kwargs.items() if k not in ("policy", "policy_kwargs")}
            model = MADDPG.load(
                args.trained_agent,
                env=venv,
                device=args.device,
                tensorboard_log=tb,
                verbose=args.verbose,
                **overrides,
            )
            model.set_random_seed(seed)
            buffer = Path(args.trained_agent).parent / "replay_buffer.pkl"
            if buffer.is_file():
                model.load_replay_buffer(buffer)
        else:
            model = MADDPG(
                env=venv,
                seed=seed,
                device=args.device,
                tensorboard_log=tb,
                verbose=args.verbose,
                **model_kwargs,
            )
        params_dir.mkdir(parents=True, exist_ok=True)
        _dump_yaml(params_dir / "config.yml", hp)
        _dump_yaml(params_dir / "sb3_kwargs.yml", resolved.describe())
        _dump_yaml(
            params_dir / "args.yml",
            {
                **vars(args),
                "seed": seed,
                "env_kwargs": parse_kwargs(args.env_kwargs),
                "hyperparams": parse_kwargs(args.hyperparams),
            },
        )
        write_text(params_dir / "command.txt", shlex.join(["python", "-m", "sb3_pmc.train", *argv]))
        reset = True
    if args.verbose:
        print(f"Log path: {run_dir}")

    n_agents = resolved.n_agents
    start_episode = _truncate_episode_csv(run_dir / EPISODE_CSV, model.env_steps) if not reset else 0
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    own: list[BaseCallback] = []
    if progress:
        own.append(ProgressBarCallback(resolved.n_timesteps))
    if resolved.noise_schedule is not None:
        own.append(NoiseDecayCallback(resolved.noise_schedule, resolved.noise_decay_fraction))
    own.append(EpisodeLogCallback(run_dir / EPISODE_CSV, n_agents, start_episode))
    if args.eval_freq > 0:
        own.append(
            EvalCallback(
                args.eval_freq, args.eval_episodes, resolved.env_kwargs, run_dir, verbose=args.verbose
            )
        )
    if args.save_freq > 0:
        own.append(
            CheckpointCallback(args.save_freq, run_dir, "rl_model", args.save_replay_buffer, args.verbose)
        )
    callbacks = own + list(extra or [])

    total = resolved.total_timesteps
    remaining = total - model.num_timesteps if not reset else total
    if remaining <= 0:
        print(f"{run_dir} already has {model.env_steps} env steps of {resolved.n_timesteps}; nothing to do")
        return run_dir
    log_interval = args.log_interval if args.log_interval > 0 else resolved.n_envs
    try:
        model.learn(
            remaining,
            callback=callbacks,
            # SB3 counts a finished episode per agent row
            log_interval=log_interval * n_agents,
            tb_log_name=TB_NAMES[args.algo],
            reset_num_timesteps=reset,
        )
    except KeyboardInterrupt:
        print(f"\nInterrupted at {model.env_steps} env steps: saving the model")
        for cb in own:  # SB3 skips on_training_end when learn() raises
            cb.on_training_end()
    path = atomic_save_model(model, run_dir / f"{name}.zip")
    if args.save_replay_buffer:
        atomic_save_replay_buffer(model, run_dir / "replay_buffer.pkl")
    if args.verbose:
        print(f"Saved {path} ({model.env_steps} env steps)")
    return run_dir


def cli(argv: Sequence[str] | None = None) -> None:
    """``main`` for the command line: a config error is one line and exit status 2."""
    try:
        main(argv)
    except ConfigError as err:
        build_parser().exit(2, f"error: {err}\n")


if __name__ == "__main__":
    cli()
