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
        evaluations.npz                  every evaluation (timesteps in env steps; NaN-padded
                                         rows if --eval-episodes changed on resume)
        progress_episodes.csv            one line per finished training episode
        replay_buffer.pkl                with --save-replay-buffer
        <name>/config.yml                the hyperparameters used (env steps; reloadable)
        <name>/sb3_kwargs.yml            the same in SB3's units, for reading
        <name>/args.yml                  the original run's flags (seed included; --resume
                                         restores them)
        <name>/command.txt               the command (resumes appended)
    <tensorboard log>/<name>/MADDPG_<n>/ TensorBoard events (MATD3_<n> for matd3)

Evaluations: every ``--eval-freq`` env steps, and once more when training ends unless one
fell at or past the target ``n_timesteps`` (SB3 stops up to one rollout past it), so every
finished run has ``evaluations.npz`` and ``best_model.zip`` (``--eval-freq -1``: none at all).

Ctrl-C saves ``<name>.zip`` atomically and returns normally, without the final evaluation
(``best_model.zip`` is the best of the evaluations done so far).

``--resume`` continues the newest run of ``<name>`` (under ``-f``/``--algo``, named by
``--env``/``--variant``: give those as for the original run) from its most advanced saved
model, with the run's own flags:

- restored from ``<name>/args.yml`` (:data:`RESTORED_ON_RESUME`): ``--eval-freq``,
  ``--eval-episodes``, ``--diagnostics-episodes``, ``--save-freq``, ``--save-replay-buffer``, ``-tb``, ``--vec-env``,
  ``--device``, ``--num-threads``, ``--log-interval``, ``--verbose``, ``--progress``. Given
  again, a flag overrides the saved value for this session (one log line each, e.g.
  ``--eval-episodes: 2 (saved) -> 4 (given)``); ``args.yml`` keeps the original values, so
  the next ``--resume`` goes back to them.
- defining the run (:data:`FIXED_ON_RESUME`): ``--seed``, ``-conf``, ``-params``,
  ``--env-kwargs``, ``--n-envs`` come from the run (``args.yml``, ``config.yml``). Given again
  with a value that differs from the run's (for ``-params`` and ``--env-kwargs``: from the
  values in its ``config.yml``) they are refused (exit status 2); the same values are
  accepted and change nothing.
- ``-n`` sets a new target (env steps in all) for this session: a longer run goes on past
  the original one (``config.yml`` keeps the original target); not given, the target of
  ``config.yml``.
- a run killed after its last checkpoint but before its final save (or in its final
  evaluation) has no step left to train: ``--resume`` finishes it (the final evaluation
  if one is due, ``<name>.zip``, the replay buffer with ``--save-replay-buffer``); only a
  finished run gets "nothing to do".
- TensorBoard: the same ``MADDPG_<n>`` folder, every scalar on env steps; the points a
  killed session wrote past the resumed model are removed first, so each tag goes on from
  there with no step twice (:class:`sb3_pmc.zoo.callbacks.TensorBoardStepsCallback`).
  ``best_model.zip`` stays the best like for like across a change of ``--eval-episodes``
  (:func:`sb3_pmc.zoo.callbacks.beats_best`).

Numeric flags given with values outside their range (``-n 0``, ``--eval-freq 0``,
``--n-envs 0``, ...) stop the run at start-up with the rule named; ``-1`` means "never" for
``--eval-freq`` and ``--save-freq``, as ``--help`` says. So do, before any env is built, a
``--device`` torch cannot parse, a log folder that cannot be created or written (``-f
/proc/x``) and a missing filter checkpoint (with the
``collect`` and ``fit_filter`` commands that make it).

A fresh clone trains as it is: a missing ``data/filters/pmc_heuristic.pt`` (what every filter
block names) is replaced by the repository's shipped ``pretrained/pmc_heuristic.pt``
(:func:`sb3_pmc.zoo.config.locate_filter_checkpoint`), with a log line, and the run's
``config.yml`` names the file used. A new run that ends at or before ``learning_starts`` (no
gradient step) or ``actor_learning_starts`` (no actor step) prints a ``warning:`` line to
stderr before it starts (:func:`sb3_pmc.zoo.config.update_warnings`).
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

from sb3_pmc.common.cli import DEFAULT_NUM_THREADS, make_writable_folder, parse_kwargs
from sb3_pmc.common.env_match import ALLOW_FLAG, check_env_kwargs, plain_env_kwargs, trained_env_kwargs
from sb3_pmc.common.provenance import write_text
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.evaluation.evaluation import EVAL_SEED
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.maddpg.safe_load import load_maddpg, read_data, refuse_other_algorithms, verify_shipped
from sb3_pmc.zoo.callbacks import (
    VALIDATION_SEED,
    AtomicCheckpointCallback,
    DetectionEvalCallback,
    EnvStepProgressBarCallback,
    EpisodeLogCallback,
    NoiseDecayCallback,
    TensorBoardStepsCallback,
    atomic_save_model,
    atomic_save_replay_buffer,
)
from sb3_pmc.zoo.config import (
    ALGO_PRESETS,
    ResolvedConfig,
    apply_overrides,
    build_warmup_team,
    check_warmup_checkpoint,
    default_config_path,
    load_config_file,
    locate_filter_checkpoint,
    resolve,
    run_name,
    select_block,
    update_warnings,
    validate_hyperparams,
    warmup_with_block_filter,
)

#: the shipped MADDPG config (package data: :func:`sb3_pmc.zoo.config.default_config_path`)
DEFAULT_CONF = default_config_path("maddpg")
#: TensorBoard run names (``<tb>/<name>/<TB_NAME>_<n>``)
TB_NAMES = {"maddpg": "MADDPG", "matd3": "MATD3"}
#: sb3_pmc.evaluate's test episodes: a training seed range must not overlap them
TEST_SEEDS = range(EVAL_SEED, EVAL_SEED + 10_000)
EPISODE_CSV = "progress_episodes.csv"
#: --resume: flags restored from the run's args.yml unless given again (then they override it)
RESTORED_ON_RESUME = (
    "eval_freq",
    "eval_episodes",
    "diagnostics_episodes",
    "save_freq",
    "save_replay_buffer",
    "tensorboard_log",
    "vec_env",
    "device",
    "num_threads",
    "log_interval",
    "verbose",
    "progress",
)
#: --resume: flags that define the run; refused when given with another value than the run's
FIXED_ON_RESUME = ("seed", "conf_file", "hyperparams", "env_kwargs", "n_envs")
#: --resume: flags that find the run (or extend it, -n), or exclude --resume (-i)
OWN_ON_RESUME = (
    "algo",
    "env",
    "variant",
    "log_folder",
    "n_timesteps",
    "resume",
    "trained_agent",
    "allow_env_mismatch",
)
RESUME_HELP = """\
--resume continues the newest run of the block (give -f, --algo, --env and --variant
as for the original run) with the flags it was started with (its args.yml):
  --eval-freq, --eval-episodes, --diagnostics-episodes, --save-freq,
  --save-replay-buffer, -tb, --vec-env, --device, --num-threads, --log-interval,
  --verbose, --progress: restored; given
  again, they override the saved values for this session (one log line each);
  --seed, -conf, -params, --env-kwargs, --n-envs: they define the run; refused with
  a value that differs from the run's;
  -n: a new target in env steps (default: the run's).
"""


class ConfigError(ValueError):
    """A bad config, flag or seed, found at start-up (before any training)."""


#: the hyperparameter search (:mod:`sb3_pmc.zoo.optimize`): its samplers, pruners and flags,
#: here since the training's parser has them and the search builds on this module
SAMPLERS = ("random", "tpe")
PRUNERS = ("median", "halving", "none")
#: the flags that start a search (the zoo's spellings)
OPTIMIZE_FLAGS = ("--optimize", "-optimize", "--optimize-hyperparameters")


#: the destinations of the flags :func:`add_optimize_arguments` adds (a search trains new
#: runs: none of them goes with ``--resume``)
OPTIMIZE_DESTS = (
    "optimize",
    "n_trials",
    "max_total_trials",
    "n_jobs",
    "sampler",
    "pruner",
    "n_startup_trials",
    "n_evaluations",
    "storage",
    "study_name",
    "optimization_log_path",
    "no_optim_plots",
    "heartbeat_interval",
    "grace_period",
    "max_retry",
    "sampler_seed",
    "allow_no_updates",
)


def add_optimize_arguments(p: argparse.ArgumentParser) -> None:
    """Add the zoo's optimisation flags (and ours: heartbeat, retries, sampler seed) to ``p``."""
    g = p.add_argument_group("hyperparameter search (Optuna; see sb3_pmc.zoo.optimize)")
    g.add_argument(*OPTIMIZE_FLAGS, dest="optimize", action="store_true", help="run an Optuna study")
    g.add_argument("--n-trials", type=int, default=500, help="trials of this worker, >= 1")
    g.add_argument(
        "--max-total-trials",
        type=int,
        default=None,
        help="trials of the study over every worker (finished, pruned or running); replaces --n-trials",
    )
    g.add_argument("--n-jobs", type=int, default=1, help="Optuna threads in this process, >= 1")
    g.add_argument("--sampler", default="tpe", choices=SAMPLERS, help="Optuna sampler")
    g.add_argument("--pruner", default="median", choices=PRUNERS, help="Optuna pruner")
    g.add_argument(
        "--n-startup-trials", type=int, default=10, help="random trials before TPE and the median pruner"
    )
    g.add_argument(
        "--n-evaluations",
        type=int,
        default=None,
        help="evaluations per trial, reported for pruning (default: one per 100k env steps)",
    )
    g.add_argument("--storage", default=None, help="database URL (default sqlite:///<log folder>/optuna.db)")
    g.add_argument("--study-name", default=None, help="study to create or join (default <block>-<algo>)")
    g.add_argument(
        "--optimization-log-path",
        default=None,
        help="keep each trial's run folder here (trial_<n>); default: temporary",
    )
    g.add_argument("--no-optim-plots", action="store_true", help="no PNGs of the study")
    g.add_argument(
        "--heartbeat-interval", type=int, default=60, help="seconds between a running trial's heartbeats"
    )
    g.add_argument(
        "--grace-period",
        type=int,
        default=None,
        help="seconds without a heartbeat before a trial counts as dead (default 2 heartbeats)",
    )
    g.add_argument("--max-retry", type=int, default=3, help="retries of a trial whose worker died")
    g.add_argument("--sampler-seed", type=int, default=None, help="sampler seed (default: unseeded)")
    g.add_argument(
        "--allow-no-updates",
        action="store_true",
        help="run trials whose -n is at or below learning_starts (or actor_learning_starts): "
        "refused by default, such a trial trains nothing",
    )


def build_parser(prog: str = "python -m sb3_pmc.train") -> argparse.ArgumentParser:
    """The zoo's flags (step counts in env steps)."""
    p = argparse.ArgumentParser(
        prog=prog,
        description="Train MADDPG / MATD3 from a zoo-style YAML config.",
        epilog=RESUME_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_config_arguments(p)
    _add_evaluation_arguments(p)
    _add_start_and_runtime_arguments(p)
    add_optimize_arguments(p)
    return p


def _add_config_arguments(p: argparse.ArgumentParser) -> None:
    """What to train: the algorithm, the config block, its length, the seed, the log folders."""
    p.add_argument(
        "--algo", default="maddpg", choices=sorted(ALGO_PRESETS), help="matd3 = MADDPG + TD3 tricks"
    )
    p.add_argument("--env", default="FugitiveEscape-v0", help="env id, or env id + '-<variant>'")
    p.add_argument("--variant", default=None, help="config block <env>-<variant>, e.g. BaseObs, PMC-Heu")
    p.add_argument("-conf", "--conf-file", default=None, help=f"YAML config (default {DEFAULT_CONF})")
    p.add_argument(
        "-n", "--n-timesteps", type=int, default=None, help="env steps, > 0 (default: the config's)"
    )
    p.add_argument("--seed", type=int, default=-1, help="seed, >= 0 (-1: random)")
    p.add_argument("-f", "--log-folder", default="logs", help="log folder")
    p.add_argument("-tb", "--tensorboard-log", default="", help="TensorBoard folder ('' for none)")


def _add_evaluation_arguments(p: argparse.ArgumentParser) -> None:
    """How often to evaluate, diagnose and save."""
    p.add_argument(
        "--eval-freq",
        type=int,
        default=50_000,
        help="evaluate every N >= 1 env steps and at the end (-1: never)",
    )
    p.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation, >= 1")
    p.add_argument(
        "--diagnostics-episodes",
        type=int,
        default=0,
        help="at each evaluation, log diag/* scalars (swap gap, distance / r100, contact losses, "
        "critic alignment) on N validation episodes (0: off)",
    )
    p.add_argument(
        "--save-freq", type=int, default=50_000, help="checkpoint every N >= 1 env steps (-1: never)"
    )
    p.add_argument(
        "--save-replay-buffer",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="save the replay buffer with the model",
    )


def _add_start_and_runtime_arguments(p: argparse.ArgumentParser) -> None:
    """Env and config overrides, where to start from, and how the run uses the machine."""
    p.add_argument("--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE", help="env arguments")
    p.add_argument(
        "-params", "--hyperparams", nargs="+", default=[], metavar="KEY:VALUE", help="config overrides"
    )
    p.add_argument("-i", "--trained-agent", default="", help="start from this model .zip (a new run)")
    p.add_argument(
        ALLOW_FLAG,
        action="store_true",
        help="-i: start from a model trained under env kwargs that give its observations another "
        "meaning (max_timesteps, team size, map size, known hideouts, evader top speed)",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue the newest run from its last save, with its flags"
    )
    p.add_argument("--n-envs", type=int, default=None, help="env copies, >= 1 (overrides the config)")
    p.add_argument(
        "--vec-env", default="dummy", choices=["dummy", "subproc"], help="copies in this process or not"
    )
    p.add_argument("--device", default="auto", help="torch device")
    p.add_argument(
        "--num-threads",
        type=int,
        default=DEFAULT_NUM_THREADS,
        help=f"torch threads, >= 1 (default {DEFAULT_NUM_THREADS}: fastest for these small networks; "
        "-1: torch's default)",
    )
    p.add_argument(
        "--log-interval", type=int, default=-1, help="print every N >= 1 training episodes (-1: n_envs)"
    )
    p.add_argument("--verbose", type=int, default=1, choices=[0, 1, 2], help="0: quiet, 1: info, 2: debug")
    p.add_argument(
        "-P",
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: on a TTY)",
    )


def given_flags(argv: Sequence[str], parser: argparse.ArgumentParser | None = None) -> set[str]:
    """The destinations of the flags ``argv`` names, whatever their value (a flag given with
    its default value counts as given).

    :param argv: the arguments.
    :param parser: the parser (default :func:`build_parser`'s); its defaults are changed.
    """
    parser = parser or build_parser()
    for action in parser._actions:  # no public API lists them; SUPPRESS: absent unless given
        action.default = argparse.SUPPRESS
    return set(vars(parser.parse_args(argv)))


def _option(dest: str) -> str:
    """The long option of a destination (``eval_episodes`` -> ``--eval-episodes``)."""
    for action in build_parser()._actions:
        if action.dest == dest:
            return next(o for o in action.option_strings if o.startswith("--"))
    raise KeyError(dest)


def _fmt(value: Any) -> str:
    if isinstance(value, str):
        return shlex.quote(value)
    if isinstance(value, dict | list):
        return yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return "unset" if value is None else str(value)


#: (destination, accepts the value, the rule); -1 keeps its meaning where --help gives one
_FLAG_RULES = (
    ("n_timesteps", lambda v: v is None or v > 0, "> 0 env steps (leave -n out for the config's)"),
    ("seed", lambda v: v >= -1, ">= 0, or -1 (random)"),
    ("eval_freq", lambda v: v == -1 or v >= 1, ">= 1 env steps, or -1 (never)"),
    ("eval_episodes", lambda v: v >= 1, ">= 1"),
    ("diagnostics_episodes", lambda v: v >= 0, ">= 0"),
    ("save_freq", lambda v: v == -1 or v >= 1, ">= 1 env steps, or -1 (never)"),
    ("n_envs", lambda v: v is None or v >= 1, ">= 1"),
    ("num_threads", lambda v: v == -1 or v >= 1, ">= 1, or -1 (torch's default)"),
    ("log_interval", lambda v: v == -1 or v >= 1, ">= 1 episodes, or -1 (n_envs)"),
)


def check_flags(args: argparse.Namespace) -> None:
    """Refuse numeric flags outside their range.

    :param args: the parsed flags.
    :raises ValueError: the first bad flag, with its rule.
    """
    for dest, ok, rule in _FLAG_RULES:
        value = getattr(args, dest)
        if not ok(value):
            raise ValueError(f"{_option(dest)} {value}: must be {rule}")
    check_device(args.device)


def check_device(device: str) -> None:
    """Refuse a ``--device`` torch cannot parse (``auto``, ``cpu``, ``cuda``, ``cuda:1``... pass;
    a CUDA device on a machine without one falls back to the CPU, as in SB3).

    :raises ValueError: ``--device bogus: not a torch device (...)``.
    """
    if device == "auto":
        return
    try:
        th.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(
            f"--device {device!r}: not a torch device (auto, cpu, cuda, cuda:<index>, mps, ...)"
        ) from None


def check_writable_dir(path: str | os.PathLike, what: str) -> None:
    """Check, before any work, that a folder can be created (if missing) and written to.

    The folder is created (as the run would create it): removing it again could pull it away
    from another worker that starts at the same moment (the README's two sweep workers).

    :param path: the folder.
    :param what: how the message names it (e.g. ``"-f/--log-folder /proc/x"``).
    :raises ValueError: one line naming ``what``, the folder and the reason.
    """
    path = Path(path)
    for folder in (path, *path.parents):
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"{what}: cannot write {path} ({folder} is a file, not a folder)")
    try:
        make_writable_folder(path, keep_made=True)
    except OSError as err:
        raise ValueError(f"{what}: cannot write {path} ({err.strerror or err})") from None


def _conf_path(conf: str | None) -> Path:
    return Path(conf or DEFAULT_CONF).resolve()


def _dotted(mapping: Any, key: str) -> Any:
    """``mapping["a"]["b"]`` for ``key`` ``"a.b"`` (``None`` where absent)."""
    for part in key.split("."):
        if not isinstance(mapping, dict) or part not in mapping:
            return None
        mapping = mapping[part]
    return mapping


def _restore_flags(
    args: argparse.Namespace, given: set[str], saved: dict[str, Any], hp: dict[str, Any], run_dir: Path
) -> list[str]:
    """``--resume``: put the run's flags (``args.yml``) into ``args`` where not given again.

    :param args: the parsed flags (changed in place).
    :param given: the destinations of the flags given on the command line.
    :param saved: the run's ``args.yml``.
    :param hp: the run's ``config.yml``.
    :param run_dir: the run folder (for the messages).
    :return: one line per given flag that overrides a saved value.
    :raises ValueError: a flag of :data:`FIXED_ON_RESUME` that would change the run.
    """
    # (flag, given, the run's): compared with what the run used, so repeating the original
    # flags (or -params / --env-kwargs that match its config.yml) is accepted
    changes = []
    if "seed" in given and args.seed != int(saved["seed"]):
        changes.append(("--seed", str(args.seed), str(saved["seed"])))
    if "conf_file" in given and _conf_path(args.conf_file) != _conf_path(saved.get("conf_file")):
        changes.append(("--conf-file", _fmt(args.conf_file), _fmt(str(_conf_path(saved.get("conf_file"))))))
    if "n_envs" in given and args.n_envs != hp.get("n_envs", 1):
        changes.append(("--n-envs", str(args.n_envs), f"n_envs: {hp.get('n_envs', 1)}"))
    for flag, items, base in (
        ("--hyperparams", args.hyperparams, hp),
        ("--env-kwargs", args.env_kwargs, hp.get("env_kwargs") or {}),
    ):
        for key, value in _kwargs(items, flag).items():
            if value != _dotted(base, key):
                changes.append((flag, f"{key}:{_fmt(value)}", f"{key}: {_fmt(_dotted(base, key))}"))
    if changes:
        flag, mine, theirs = changes[0]
        raise ValueError(
            f"--resume: {flag} {mine} given, but {run_dir} has {theirs}; {flag} defines the run "
            "and cannot change on resume (leave it out)"
        )
    args.seed = int(saved["seed"])
    overrides = []
    for dest in RESTORED_ON_RESUME:
        if dest not in saved:  # an args.yml of an older version: the parser's default
            continue
        if dest not in given:
            setattr(args, dest, saved[dest])
        elif getattr(args, dest) != saved[dest]:
            overrides.append(
                f"{_option(dest)}: {_fmt(saved[dest])} (saved) -> {_fmt(getattr(args, dest))} (given)"
            )
    return overrides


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


def agent_max_speeds(
    env_kwargs: dict[str, Any] | None, possible_agents: Sequence[str] | None = None
) -> list[float]:
    """Each agent's top speed in cells per step (an action of 1 moves it this far), in the
    VecEnv's row order: ``possible_agents`` (5 search parties at 20, then the helicopter at
    127 by default). Read from the env itself, so :class:`MADDPG` needs no knowledge of it.

    :param env_kwargs: the env's arguments.
    :param possible_agents: the VecEnv's agents, checked against the env's (``None``: not checked).
    :raises ValueError: ``possible_agents`` is not the env's list.
    """
    import fugitive_escape

    env = fugitive_escape.make("FugitiveEscape-v0", **(env_kwargs or {})).unwrapped
    try:
        agents = list(env.possible_agents)
        if possible_agents is not None and list(possible_agents) != agents:
            raise ValueError(f"the VecEnv's agents {list(possible_agents)} are not the env's {agents}")
        # the world's speed of searcher i is the speed of agent possible_agents[i]
        return [float(env.world.max_speed[env.agent_index[a]]) for a in agents]
    finally:
        env.close()


class ExperimentManager:
    """One training run as a command line describes it (rl-baselines3-zoo's ExperimentManager).

    Built from the flags, it checks them and the config and finds the run folder (for
    ``--resume``: the run and the model it goes on from), before any env or model exists;
    :meth:`run` then builds the VecEnv and the model (new, from ``--trained-agent``, or
    resumed), writes the run's files, trains and saves.

    :param argv: the arguments, as on the command line.
    :param callbacks: extra SB3 callbacks, run after the built-in ones.
    :param overrides: config overrides applied after ``-params`` (dotted keys, as ``-params``
        takes them): an Optuna trial's sampled values.
    :param flags: flag values set after parsing (destinations, e.g. ``{"seed": 3}``).
    :param run_dir: the run folder (default ``<log folder>/<algo>/<name>_<n+1>``).
    :param evaluator_class: the evaluation callback (a :class:`DetectionEvalCallback`;
        Optuna's trials use one that reports to the trial).
    :raises ConfigError: a bad config, flag or seed (one line, for the command line).
    """

    def __init__(
        self,
        argv: Sequence[str],
        callbacks: Sequence[BaseCallback] | None = None,
        *,
        overrides: dict[str, Any] | None = None,
        flags: dict[str, Any] | None = None,
        run_dir: str | os.PathLike | None = None,
        evaluator_class: type[DetectionEvalCallback] = DetectionEvalCallback,
    ) -> None:
        self.argv = list(argv)
        self.args = build_parser().parse_args(self.argv)
        for dest, value in (flags or {}).items():
            if not hasattr(self.args, dest):
                raise KeyError(f"no flag has the destination {dest!r}")
            setattr(self.args, dest, value)
        self.overrides = dict(overrides or {})
        self.forced_run_dir = Path(run_dir) if run_dir is not None else None
        self.evaluator_class = evaluator_class
        #: the evaluation callback of the last :meth:`run` (``None`` with ``--eval-freq -1``)
        self.evaluator: DetectionEvalCallback | None = None
        #: whether the last :meth:`run` was stopped by Ctrl-C (it saved and returned)
        self.interrupted = False
        self.extra_callbacks = list(callbacks or [])
        self.resume_from: Path | None = None  #: the model to continue (``--resume``)
        self.resume_buffer: Path | None = None  #: its replay buffer, if saved
        self.notes: list[str] = []  #: resume flags given anew, one line each
        #: the shipped filter standing in for a missing one (a log line), see
        #: :func:`sb3_pmc.zoo.config.locate_filter_checkpoint`
        self.filter_note: str | None = None
        try:
            self._setup(given_flags(self.argv))
        except ValueError as err:
            raise ConfigError(str(err)) from None

    @property
    def params_dir(self) -> Path:
        """``<run>/<name>/``: the run's config, flags and command."""
        return self.run_dir / self.name

    # -- before any env or model ---------------------------------------------------------
    def _setup(self, given: set[str]) -> None:
        """Check the flags, read and check the config: sets ``name``, ``run_dir``, ``hp``
        (the validated hyperparameters) and ``seed``. With ``--resume``, ``args`` gets the
        run's flags (see :func:`_restore_flags`).

        :param given: the destinations of the flags given on the command line.
        """
        args = self.args
        if args.resume and args.trained_agent:
            raise ValueError("--resume and --trained-agent exclude each other")
        if args.resume and (self.overrides or self.forced_run_dir is not None):
            raise ValueError("--resume continues a run as it was: no overrides, no other run folder")
        check_flags(args)
        if args.trained_agent and not os.path.isfile(args.trained_agent):
            raise ValueError(f"--trained-agent {args.trained_agent!r}: no such file")
        self.name = run_name(args.env, args.variant)[2]
        log_path = Path(args.log_folder) / args.algo
        if args.resume:
            self._setup_resume(log_path, given)
        else:
            self._setup_new(log_path)
            if args.trained_agent:
                self._check_trained_agent()
        _check_seed(self.seed, self.hp.get("n_envs", 1), args.eval_episodes)
        if not args.resume:  # last: a bad config or seed creates no folder
            if self.forced_run_dir is None:
                check_writable_dir(self.run_dir.parent, f"-f/--log-folder {args.log_folder}")
            else:
                check_writable_dir(self.run_dir.parent, f"the run folder {self.run_dir}")

    def _setup_resume(self, log_path: Path, given: set[str]) -> None:
        args, name = self.args, self.name
        run_id = get_latest_run_id(log_path, name)
        if run_id == 0:
            raise ValueError(f"--resume: no run of {name} under {log_path}")
        self.run_dir = run_dir = log_path / f"{name}_{run_id}"
        if not (run_dir / name / "config.yml").is_file() or not (run_dir / name / "args.yml").is_file():
            raise ValueError(f"--resume: {run_dir / name} has no config.yml and args.yml")
        saved = yaml.safe_load((run_dir / name / "config.yml").read_text())
        saved_args = yaml.safe_load((run_dir / name / "args.yml").read_text())
        self.notes = _restore_flags(args, given, saved_args, saved, run_dir)
        # a run started with -i --allow-env-mismatch goes on from models that record the -i model's env
        args.allow_env_mismatch = args.allow_env_mismatch or bool(saved_args.get("allow_env_mismatch"))
        if args.n_timesteps is not None and args.n_timesteps != saved.get("n_timesteps"):
            self.notes.append(
                f"--n-timesteps: {saved.get('n_timesteps')} (saved) -> {args.n_timesteps} (given)"
            )
            saved["n_timesteps"] = args.n_timesteps
        self.hp = validate_hyperparams(saved, f"{run_dir / name / 'config.yml'}")
        self.seed = args.seed
        self.resume_from, self.resume_buffer = last_saved_model(run_dir, name)

    def _setup_new(self, log_path: Path) -> None:
        args, name = self.args, self.name
        env_kwargs = _kwargs(args.env_kwargs, "--env-kwargs")
        overrides = _kwargs(args.hyperparams, "--hyperparams")
        conf = args.conf_file or str(DEFAULT_CONF)
        block = select_block(load_config_file(conf), name, conf)
        block = apply_overrides(block, ALGO_PRESETS[args.algo])
        block = apply_overrides(block, overrides)
        block = apply_overrides(block, self.overrides)
        if env_kwargs:  # merged into the config's (the zoo replaces them whole)
            block["env_kwargs"] = {**(block.get("env_kwargs") or {}), **env_kwargs}
        if args.n_envs is not None:
            block["n_envs"] = args.n_envs
        if args.n_timesteps is not None:
            block["n_timesteps"] = args.n_timesteps
        self.hp = validate_hyperparams(block, f"{conf} [{name}]")
        try:
            self.hp, self.filter_note = locate_filter_checkpoint(self.hp)
            self.hp = warmup_with_block_filter(self.hp)
            check_warmup_checkpoint(self.hp)
        except ValueError as err:
            raise ValueError(f"{conf} [{name}]: {err}") from None
        self.seed = args.seed if args.seed >= 0 else int(np.random.default_rng().integers(1_000, 90_000))
        self.run_dir = self.forced_run_dir or log_path / f"{name}_{get_latest_run_id(log_path, name) + 1}"

    def _check_trained_agent(self) -> None:
        """``-i``: the model zip is its model card's (when one lists it) and was trained under
        the values this run's env has of the kwargs that define what an observation means
        (the same refusal as ``evaluate``'s; ``--allow-env-mismatch`` lets it through)."""
        path = self.args.trained_agent
        verify_shipped(path)
        data = read_data(path)
        refuse_other_algorithms(data, path)
        from fugitive_escape.config import FugitiveConfig
        from fugitive_escape.observation import ObservationLayout

        config = FugitiveConfig.from_kwargs(**(self.hp.get("env_kwargs") or {}))
        check_env_kwargs(
            trained_env_kwargs(data),
            plain_env_kwargs(config),
            f"--trained-agent {path}",
            allow_env_mismatch=self.args.allow_env_mismatch,
        )
        # what --allow-env-mismatch cannot let through: observations of another size
        shape = (data.get("observation_space") or {}).get("_shape")
        size = ObservationLayout.for_config(config).size
        if isinstance(shape, list) and shape != [size]:
            observed = shape[0] if len(shape) == 1 else shape
            raise ValueError(
                f"--trained-agent {path} observes {observed} numbers per searcher, this run's env {size}: "
                "it cannot run on this env at all (another team size or number of known hideouts)"
            )

    # -- the run ---------------------------------------------------------------------------
    def run(self) -> Path:
        """Build the VecEnv and the model, train, save; return the run folder."""
        args, hp = self.args, self.hp
        if args.num_threads > 0:
            th.set_num_threads(args.num_threads)
        if self.resume_from is None:
            if self.filter_note and args.verbose:
                print(self.filter_note)
            for line in update_warnings(hp):  # shown at any --verbose
                print(f"warning: {line}", file=sys.stderr)
        n_envs = hp.get("n_envs", 1)
        num_cpus = min(n_envs, os.cpu_count() or 1) if args.vec_env == "subproc" else 0
        venv = make_parallel_vec_env(
            n_copies=n_envs, env_kwargs=hp.get("env_kwargs"), seed=self.seed, num_cpus=num_cpus
        )
        try:
            try:
                speeds = agent_max_speeds(hp.get("env_kwargs"), venv.possible_agents)
                resolved = resolve(
                    hp, venv.n_agents, venv.layout, int(np.prod(venv.action_space.shape)), agent_speeds=speeds
                )
                team = build_warmup_team(hp.get("warmup"), hp.get("env_kwargs"), self.seed)
            except ValueError as err:
                raise ConfigError(f"{self.run_dir.name}: {err}") from None
            model, reset = self._model(venv, resolved, team)
            return self._learn(model, resolved, reset)
        finally:
            venv.close()

    def _tensorboard_log(self) -> str | None:
        return os.path.join(self.args.tensorboard_log, self.name) if self.args.tensorboard_log else None

    def _model(self, venv, resolved: ResolvedConfig, warmup_team: Any = None) -> tuple[MADDPG, bool]:
        """The model (resumed, from ``--trained-agent`` or new) and whether its step count
        starts at 0; a new run's folder gets its config, flags and command.

        :param warmup_team: the team of a team ``warmup`` (:func:`build_warmup_team`).
        """
        if self.resume_from is not None:
            model = self._resumed_model(venv, resolved)
            if model.warmup not in (None, "policy"):  # not saved with the model
                model.warmup_team = warmup_team
            return model, False
        args, tb = self.args, self._tensorboard_log()
        model_kwargs = dict(resolved.model_kwargs)
        if warmup_team is not None:
            model_kwargs["warmup_team"] = warmup_team
        if args.trained_agent:
            # the config's hyperparameters, the agent's networks (as the zoo's -i)
            overrides = {k: v for k, v in model_kwargs.items() if k not in ("policy", "policy_kwargs")}
            model = load_maddpg(
                args.trained_agent,
                env=venv,
                device=args.device,
                allow_env_mismatch=args.allow_env_mismatch,
                tensorboard_log=tb,
                verbose=args.verbose,
                **overrides,
            )
            model.set_random_seed(self.seed)
            buffer = Path(args.trained_agent).parent / "replay_buffer.pkl"
            if buffer.is_file():
                model.load_replay_buffer(buffer)
        else:
            model = MADDPG(
                env=venv,
                seed=self.seed,
                device=args.device,
                tensorboard_log=tb,
                verbose=args.verbose,
                **model_kwargs,
            )
        self._write_run_files(resolved)
        return model, True

    def _resumed_model(self, venv, resolved: ResolvedConfig) -> MADDPG:
        args, tb = self.args, self._tensorboard_log()
        load_kwargs = {"device": args.device, **({"tensorboard_log": tb} if tb else {})}
        model = load_maddpg(
            self.resume_from, env=venv, allow_env_mismatch=args.allow_env_mismatch, **load_kwargs
        )
        print(f"Resuming {self.run_dir} from {self.resume_from} ({model.env_steps} env steps)")
        for line in self.notes:
            print(line)
        if self.resume_buffer is not None:
            model.load_replay_buffer(self.resume_buffer)
        else:
            # an empty buffer: collect learning_starts env steps again before updating
            warnings.warn(
                f"no replay buffer saved with {self.resume_from.name}: it starts empty", stacklevel=2
            )
            model.learning_starts = model.num_timesteps + resolved.model_kwargs["learning_starts"]
        venv.seed(self.seed + model.env_steps)  # new episodes, not a replay of the first ones
        with (self.params_dir / "command.txt").open("a") as f:
            f.write("\n" + shlex.join(["python", "-m", "sb3_pmc.train", *self.argv]))
        return model

    def _write_run_files(self, resolved: ResolvedConfig) -> None:
        args, params_dir = self.args, self.params_dir
        params_dir.mkdir(parents=True, exist_ok=True)
        _dump_yaml(params_dir / "config.yml", self.hp)
        _dump_yaml(params_dir / "sb3_kwargs.yml", resolved.describe())
        _dump_yaml(
            params_dir / "args.yml",
            {
                **vars(args),
                "seed": self.seed,
                "env_kwargs": parse_kwargs(args.env_kwargs),
                "hyperparams": parse_kwargs(args.hyperparams),
            },
        )
        write_text(params_dir / "command.txt", shlex.join(["python", "-m", "sb3_pmc.train", *self.argv]))

    def _callbacks(
        self, model: MADDPG, resolved: ResolvedConfig, reset: bool
    ) -> tuple[list[BaseCallback], DetectionEvalCallback | None]:
        """The built-in callbacks (progress bar, noise decay, episode log, evaluation,
        checkpoints) and the evaluator among them."""
        args, run_dir = self.args, self.run_dir
        start_episode = _truncate_episode_csv(run_dir / EPISODE_CSV, model.env_steps) if not reset else 0
        progress = sys.stderr.isatty() if args.progress is None else args.progress
        # one x-axis (env steps); a resumed run first drops what a killed session wrote past
        # it, in the event files written since the run started (its config.yml)
        started = (self.params_dir / "config.yml").stat().st_mtime if not reset else None
        own: list[BaseCallback] = [TensorBoardStepsCallback(None if reset else model.env_steps, started)]
        if progress:
            own.append(EnvStepProgressBarCallback(resolved.n_timesteps))
        if resolved.noise_schedule is not None:
            own.append(NoiseDecayCallback(resolved.noise_schedule, resolved.noise_decay_fraction))
        own.append(EpisodeLogCallback(run_dir / EPISODE_CSV, resolved.n_agents, start_episode))
        evaluator = None
        if args.eval_freq > 0:
            evaluator = self.evaluator_class(
                args.eval_freq,
                args.eval_episodes,
                resolved.env_kwargs,
                run_dir,
                verbose=args.verbose,
                diagnostics_episodes=args.diagnostics_episodes,
            )
            own.append(evaluator)
        if args.save_freq > 0:
            own.append(
                AtomicCheckpointCallback(
                    args.save_freq, run_dir, "rl_model", args.save_replay_buffer, args.verbose
                )
            )
        return own, evaluator

    def _learn(self, model: MADDPG, resolved: ResolvedConfig, reset: bool) -> Path:
        """Train to the target; save the model (also on Ctrl-C) and, if asked, the buffer."""
        args, run_dir = self.args, self.run_dir
        if args.verbose:
            print(f"Log path: {run_dir}")
        own, evaluator = self._callbacks(model, resolved, reset)
        self.evaluator = evaluator
        total = resolved.total_timesteps
        remaining = total - model.num_timesteps if not reset else total
        if remaining <= 0:
            if not self._unfinished(model, resolved):
                print(
                    f"{run_dir} already has {model.env_steps} env steps of {resolved.n_timesteps}; nothing to do"
                )
                return run_dir
            # killed after its last checkpoint (or in its final evaluation): no training left,
            # but the final evaluation and save a finished run has (learn(0) runs the callbacks' ends)
            print(
                f"{run_dir} has {model.env_steps} env steps of {resolved.n_timesteps} in "
                f"{self.resume_from.name} but was not finished: finishing it"
            )
            remaining = 0
        log_interval = args.log_interval if args.log_interval > 0 else resolved.n_envs
        try:
            model.learn(
                remaining,
                callback=own + self.extra_callbacks,
                # SB3 counts a finished episode per agent row
                log_interval=log_interval * resolved.n_agents,
                tb_log_name=TB_NAMES[args.algo],
                reset_num_timesteps=reset,
            )
        except KeyboardInterrupt:
            self.interrupted = True
            print(f"\nInterrupted at {model.env_steps} env steps: saving the model")
            if evaluator is not None:
                evaluator.eval_at_end = False  # Ctrl-C means stop now: no final evaluation
            for cb in own:  # SB3 skips on_training_end when learn() raises
                cb.on_training_end()
        path = atomic_save_model(model, run_dir / f"{self.name}.zip")
        if args.save_replay_buffer:
            atomic_save_replay_buffer(model, run_dir / "replay_buffer.pkl")
        if args.verbose:
            print(f"Saved {path} ({model.env_steps} env steps)")
        return run_dir

    def _unfinished(self, model: MADDPG, resolved: ResolvedConfig) -> bool:
        """``--resume`` with no training left: whether the run lacks its final save
        (resumed from a checkpoint, not ``<name>.zip``) or its final evaluation."""
        if self.resume_from is None:
            return False
        if self.resume_from.name != f"{self.name}.zip":
            return True
        if self.args.eval_freq <= 0:
            return False
        path = self.run_dir / "evaluations.npz"
        if not path.is_file():
            return True
        with np.load(path) as data:
            steps = data["timesteps"]
        return len(steps) == 0 or int(steps.max()) < min(resolved.n_timesteps, model.env_steps)
