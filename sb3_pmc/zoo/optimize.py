"""Hyperparameter search with Optuna: ``python -m sb3_pmc.train --optimize`` (rl-baselines3-zoo's
``-optimize``, same flag names and meanings).

::

    # one machine, two workers sharing a SQLite file (the default storage)
    python -m sb3_pmc.train --algo maddpg --env FugitiveEscape-v0 --optimize \\
        -n 100000 --max-total-trials 20 --study-name pmc-heu &
    python -m sb3_pmc.train --algo maddpg --env FugitiveEscape-v0 --optimize \\
        -n 100000 --max-total-trials 20 --study-name pmc-heu
    # several machines: the same command, one PostgreSQL database
    python -m sb3_pmc.train ... --optimize --storage postgresql://user:pw@host/db --study-name pmc-heu

Each trial trains the block (``--env`` / ``--variant``, ``-conf``, ``-params``) with the values
the sampler draws from the algorithm's space (:mod:`sb3_pmc.zoo.hyperparams_opt`; sampled
values override ``-params``, as in the zoo) for ``-n`` env steps (default the block's),
evaluating ``--n-evaluations`` times on the *validation* episodes (never
:mod:`sb3_pmc.evaluate`'s test seeds). Each evaluation's detection rate is reported to the
trial, so the pruner can stop a bad trial early; the last one is the trial's value
(maximised). TensorBoard and checkpoints are off in trials, as in the zoo.

Flags (the zoo's): ``--n-trials`` (per worker; ignored with ``--max-total-trials``, which
counts the study's finished, pruned and running trials across every worker),
``--n-jobs`` (Optuna's threads in this process: the env steps in Python, so start one
process per core instead), ``--sampler {random,tpe}``, ``--pruner {median,halving,none}``,
``--n-startup-trials`` (random trials before TPE / before the median pruner prunes),
``--n-evaluations`` (default one per 100 k env steps, at least 1), ``--storage URL``
(default ``sqlite:///<log folder>/optuna.db``; any SQLAlchemy URL, PostgreSQL for several
machines), ``--study-name`` (default ``<block>-<algo>``; an existing study is joined),
``--optimization-log-path DIR`` (each trial's run folder ``DIR/trial_<n>``: evaluations,
best model, config; default: a temporary folder removed after the trial),
``--no-optim-plots``. Ours: ``--heartbeat-interval`` / ``--grace-period`` (seconds; a
trial whose worker stopped beating for the grace period, e.g. killed with SIGKILL, is
marked failed by the next worker that looks and retried once more as a new trial, up to
``--max-retry`` times; a finished trial is never run again) and ``--sampler-seed`` (default
unseeded, so that workers never draw the same sequence; the zoo seeds with ``--seed``).
``--seed`` is each trial's training seed (``-1``: a new one per trial, in its user attributes).
A trial length (``-n``) at or below the block's ``learning_starts`` or ``actor_learning_starts``
(after ``-params`` and the sampled values) is refused before any study exists, since such a
trial trains nothing (:func:`sb3_pmc.zoo.config.update_warnings`); ``--allow-no-updates``
runs it anyway.

A worker with ``--max-total-trials`` also drains: while the study is full but a trial of
another worker still runs, it waits (one heartbeat at a time) and retries that trial if its
worker has died, so that the study completes when any one worker survives.

When the worker ends it writes (:mod:`sb3_pmc.zoo.study_report`), under
``<log folder>/<algo>/`` (or the optimisation log path), ``report_<study>.csv`` (every trial:
number, state, value, params, user attributes, intermediate values), ``study_<study>.md`` (its
provenance, the ten best trials, the pictures), ``best_<study>.yml`` (the best trial's block: the base block with its
values, ``n_timesteps`` the block's own, not the sweep's; ``python -m sb3_pmc.train --env
<block> -conf best_<study>.yml`` takes it as it is) and, unless ``--no-optim-plots``, the
study's optimisation history, parameter importances and intermediate values as PNGs
(``optuna.visualization.matplotlib``). ``optuna-dashboard <storage URL>`` watches a running
study in a browser. Storages (URL checks, heartbeats, retries, passwords kept out of files)
are :mod:`sb3_pmc.zoo.storage`.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sb3_pmc.zoo.callbacks import DetectionEvalCallback
from sb3_pmc.zoo.experiment import (  # noqa: F401  (the flags: importable from here, as before)
    OPTIMIZE_DESTS,
    OPTIMIZE_FLAGS,
    PRUNERS,
    SAMPLERS,
    ConfigError,
    ExperimentManager,
    add_optimize_arguments,
    build_parser,
    check_writable_dir,
)
from sb3_pmc.zoo.storage import (
    heartbeat_seconds,
    make_storage,
    quiet_heartbeats,
    redact_argv,
    redacted_url,
)
from sb3_pmc.zoo.study_report import write_study_outputs

#: env steps per intermediate evaluation when ``--n-evaluations`` is not given (the zoo's)
STEPS_PER_EVALUATION = 100_000


def check_optimize_flags(args: argparse.Namespace) -> None:
    """Refuse optimisation flags outside their range (one line each).

    :raises ValueError: the first bad flag, with its rule.
    """
    rules = (
        ("--n-trials", args.n_trials, args.n_trials >= 1, ">= 1"),
        (
            "--max-total-trials",
            args.max_total_trials,
            args.max_total_trials is None or args.max_total_trials >= 1,
            ">= 1",
        ),
        ("--n-jobs", args.n_jobs, args.n_jobs >= 1, ">= 1"),
        ("--n-startup-trials", args.n_startup_trials, args.n_startup_trials >= 0, ">= 0"),
        (
            "--n-evaluations",
            args.n_evaluations,
            args.n_evaluations is None or args.n_evaluations >= 1,
            ">= 1",
        ),
        ("--heartbeat-interval", args.heartbeat_interval, args.heartbeat_interval >= 1, ">= 1 s"),
        (
            "--grace-period",
            args.grace_period,
            args.grace_period is None or args.grace_period > args.heartbeat_interval,
            "> --heartbeat-interval",
        ),
        ("--max-retry", args.max_retry, args.max_retry >= 0, ">= 0"),
    )
    for flag, value, ok, rule in rules:
        if not ok:
            raise ValueError(f"{flag} {value}: must be {rule}")
    if args.resume or args.trained_agent:
        raise ValueError("--optimize trains new runs: no --resume, no --trained-agent")


def make_sampler(name: str, n_startup_trials: int, seed: int | None = None):
    """The zoo's samplers: ``random``, or ``tpe`` (multivariate, ``n_startup_trials`` random first)."""
    import optuna

    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if name == "tpe":
        with warnings.catch_warnings():  # multivariate TPE is "experimental" in Optuna
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.TPESampler(n_startup_trials=n_startup_trials, seed=seed, multivariate=True)
    raise ValueError(f"--sampler {name!r}: choose from {', '.join(SAMPLERS)}")


def make_pruner(name: str, n_startup_trials: int, n_evaluations: int):
    """The zoo's pruners: ``halving`` (successive halving), ``median`` (after
    ``n_startup_trials`` trials and a third of the evaluations), ``none``."""
    import optuna

    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(
            min_resource=1, reduction_factor=4, min_early_stopping_rate=0
        )
    if name == "median":
        return optuna.pruners.MedianPruner(
            n_startup_trials=n_startup_trials, n_warmup_steps=n_evaluations // 3
        )
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"--pruner {name!r}: choose from {', '.join(PRUNERS)}")


def trial_evaluator(trial: Any) -> type[DetectionEvalCallback]:
    """A :class:`DetectionEvalCallback` class that reports each scheduled evaluation's
    detection rate to ``trial`` (step: the evaluation's index, 1, 2, ...) and stops training
    when the pruner says so."""

    class TrialEvalCallback(DetectionEvalCallback):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.eval_idx = 0
            self.is_pruned = False
            self.last_detection_rate = math.nan

        def evaluate(self) -> dict[str, float]:
            means = super().evaluate()
            self.last_detection_rate = means["detection_rate"]
            return means

        def _trigger(self, env_steps: int) -> None:
            self.evaluate()
            self.eval_idx += 1
            trial.report(self.last_detection_rate, self.eval_idx)
            if trial.should_prune():
                self.is_pruned = True
                self.eval_at_end = False

        def _on_step(self) -> bool:
            super()._on_step()
            return not self.is_pruned

    return TrialEvalCallback


def n_evaluations_for(n_timesteps: int, n_evaluations: int | None) -> int:
    """``--n-evaluations``, or the zoo's default: one per 100 k env steps, at least 1."""
    return n_evaluations if n_evaluations is not None else max(1, n_timesteps // STEPS_PER_EVALUATION)


class Objective:
    """One trial: sample, train, evaluate on validation episodes, return the detection rate.

    :param argv: the command line (its optimisation flags are ignored by the training).
    :param sampler: the search space (:data:`sb3_pmc.zoo.hyperparams_opt.HYPERPARAMS_SAMPLER`).
    :param n_timesteps: env steps per trial.
    :param n_evaluations: evaluations per trial.
    :param log_path: keep each trial's run folder at ``log_path/trial_<n>`` (``None``: temporary).
    :param callbacks: extra SB3 callbacks for every trial.
    """

    def __init__(
        self,
        argv: Sequence[str],
        sampler: Callable[[Any], dict[str, Any]],
        n_timesteps: int,
        n_evaluations: int,
        log_path: str | os.PathLike | None = None,
        callbacks: Sequence[Any] | None = None,
    ) -> None:
        self.argv = list(argv)
        self.sampler = sampler
        self.n_timesteps = n_timesteps
        self.n_evaluations = n_evaluations
        self.log_path = Path(log_path) if log_path is not None else None
        self.callbacks = list(callbacks or [])

    def flags(self, seed: int) -> dict[str, Any]:
        """The flags a trial's training gets on top of the command line's."""
        return {
            "seed": seed,
            "n_timesteps": self.n_timesteps,
            "eval_freq": max(1, self.n_timesteps // self.n_evaluations),
            "save_freq": -1,
            "tensorboard_log": "",  # off in trials, as in the zoo
            "progress": False,
        }

    def __call__(self, trial: Any) -> float:
        import numpy as np
        import optuna

        overrides = self.sampler(trial)
        given_seed = build_parser().parse_args(self.argv).seed
        seed = given_seed if given_seed >= 0 else int(np.random.default_rng().integers(1_000, 90_000))
        trial.set_user_attr("seed", seed)
        trial.set_user_attr("n_timesteps", self.n_timesteps)
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        with tempfile.TemporaryDirectory(prefix="sb3_pmc_trial_") as tmp:
            root = self.log_path if self.log_path is not None else Path(tmp)
            run_dir = root / f"trial_{trial.number}"
            if self.log_path is not None:
                trial.set_user_attr("run_dir", str(run_dir))
            manager = ExperimentManager(
                self.argv,
                self.callbacks,
                overrides=overrides,
                flags=self.flags(seed),
                run_dir=run_dir,
                evaluator_class=trial_evaluator(trial),
            )
            manager.run()
            if manager.interrupted:  # Ctrl-C stops the search, not only this trial's training
                raise KeyboardInterrupt
            evaluator = manager.evaluator
        if evaluator is None or math.isnan(evaluator.last_detection_rate):
            raise RuntimeError(f"trial {trial.number} ended without an evaluation")
        if evaluator.is_pruned:
            raise optuna.TrialPruned(f"pruned after evaluation {evaluator.eval_idx}")
        return evaluator.last_detection_rate


def run_worker(
    study: Any,
    storage: Any,
    objective: Callable[[Any], float],
    n_trials: int,
    max_total_trials: int | None = None,
    n_jobs: int = 1,
    poll_s: float | None = None,
    catch: tuple[type[BaseException], ...] = (),
) -> None:
    """Run trials of ``study`` in this process: ``n_trials`` of them, or, with
    ``max_total_trials``, until the study holds that many finished (complete or pruned)
    trials, waiting for other workers' running trials and retrying those whose worker
    died (see the module docstring).

    :param storage: the study's storage (:func:`make_storage`).
    :param poll_s: seconds between looks at a full study (default the storage's heartbeat).
    :param catch: exceptions a trial may raise without stopping the worker (the trial fails).
    """
    import optuna
    from optuna.trial import TrialState

    if max_total_trials is None:
        study.optimize(objective, n_trials=n_trials, n_jobs=n_jobs, gc_after_trial=True, catch=catch)
        return
    heartbeat = heartbeat_seconds(storage) is not None
    poll_s = poll_s if poll_s is not None else float(heartbeat_seconds(storage) or 1)
    lock = threading.Lock()

    def one_thread() -> None:
        while True:
            with lock, quiet_heartbeats():  # look and start as one step within this process
                if heartbeat:
                    optuna.storages.fail_stale_trials(study)
                states = [t.state for t in study.get_trials(deepcopy=False)]
                done = sum(s in (TrialState.COMPLETE, TrialState.PRUNED) for s in states)
                running = states.count(TrialState.RUNNING)
                waiting = states.count(TrialState.WAITING)
                if done >= max_total_trials:
                    return
                full = done + running >= max_total_trials and not waiting
                if full and not (heartbeat and running):
                    return
                if not full:
                    trial = study.ask()
            if full:  # another worker's trial runs: wait for it, or for its heartbeat to stop
                time.sleep(poll_s)
                continue
            run_trial(study, storage, trial, objective, catch)

    if n_jobs == 1:
        one_thread()
        return
    threads = [threading.Thread(target=one_thread, daemon=True) for _ in range(n_jobs)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def run_trial(study: Any, storage: Any, trial: Any, objective: Callable[[Any], float], catch: tuple) -> None:
    """Run ``trial`` (asked of ``study``) with heartbeats, and tell the study its result."""
    import optuna
    from optuna.trial import TrialState

    stop = threading.Event()
    beat = None
    interval = heartbeat_seconds(storage)
    if interval is not None:

        def beats() -> None:
            while not stop.is_set():
                storage.record_heartbeat(trial._trial_id)
                stop.wait(interval)

        beat = threading.Thread(target=beats, daemon=True)
        beat.start()
    try:
        value = objective(trial)
    except optuna.TrialPruned:
        study.tell(trial, state=TrialState.PRUNED)
    except catch as err:
        trial.set_user_attr("fail_reason", f"{type(err).__name__}: {err}")
        study.tell(trial, state=TrialState.FAIL)
    except BaseException:
        study.tell(trial, state=TrialState.FAIL)
        raise
    else:
        study.tell(trial, value)
    finally:
        stop.set()
        if beat is not None:
            beat.join()


def optimize(argv: Sequence[str], callbacks: Sequence[Any] | None = None) -> Path:
    """Run a worker of the study the command line describes; return the report folder.

    :param argv: the command line (with ``--optimize``).
    :param callbacks: extra SB3 callbacks for every trial.
    :raises ConfigError: a bad flag, config or storage (one line).
    """
    import optuna

    argv = list(argv)
    try:
        check_optimize_flags(build_parser().parse_args(argv))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    base = ExperimentManager(argv)  # checks the flags and the block before any study exists
    args = base.args
    try:
        sampler, n_timesteps = _check_trials(argv, base)
        n_evals = n_evaluations_for(n_timesteps, args.n_evaluations)
        url = args.storage or f"sqlite:///{Path(args.log_folder) / 'optuna.db'}"
        storage, study, study_name = _open_study(args, base, url, n_evals)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if study.direction != optuna.study.StudyDirection.MAXIMIZE:
        raise ConfigError(
            f"study {study_name!r} in {redacted_url(url)} minimises: it is not a detection-rate study"
        )
    if args.verbose:
        print(
            f"Study {study_name!r} in {redacted_url(url)}: sampler {args.sampler}, pruner {args.pruner}, "
            f"{n_timesteps} env steps and {n_evals} evaluations per trial"
        )
    # the trials never read the storage: their run files get the command without its password
    objective = Objective(
        redact_argv(argv), sampler, n_timesteps, n_evals, args.optimization_log_path, callbacks
    )
    optuna.logging.set_verbosity(optuna.logging.INFO if args.verbose else optuna.logging.WARNING)
    _run_until_stopped(study, storage, objective, args)
    out_dir = Path(args.optimization_log_path or Path(args.log_folder) / args.algo)
    written = write_study_outputs(study, out_dir, argv, sampler, plots=not args.no_optim_plots)
    if args.verbose:
        _print_study_summary(study, study_name, written)
    return out_dir


def _check_trials(argv: list[str], base: ExperimentManager) -> tuple[Callable[[Any], dict[str, Any]], int]:
    """The sampler and the env steps of a trial, once a first trial's settings are known to
    train (and the log folder to be writable).

    :raises ValueError: no evaluations, a trial that would train nothing, an unwritable folder.
    """
    import optuna

    from sb3_pmc.zoo.config import update_warnings
    from sb3_pmc.zoo.hyperparams_opt import HYPERPARAMS_SAMPLER

    args = base.args
    if args.eval_freq == -1:
        raise ValueError("--optimize needs evaluations: --eval-freq -1 is refused (use --n-evaluations)")
    sampler = HYPERPARAMS_SAMPLER[args.algo]
    first = ExperimentManager(argv, overrides=sampler(optuna.trial.FixedTrial(_first_choices(sampler))))
    n_timesteps = int(args.n_timesteps or base.hp["n_timesteps"])
    if not args.allow_no_updates:
        for hp in (base.hp, first.hp):  # the block after -params, and with sampled values
            problems = update_warnings({**hp, "n_timesteps": n_timesteps})
            if problems:
                raise ValueError(f"--optimize: {problems[0]} (--allow-no-updates runs such trials)")
    if args.optimization_log_path:
        check_writable_dir(
            args.optimization_log_path, f"--optimization-log-path {args.optimization_log_path}"
        )
    return sampler, n_timesteps


def _open_study(args: Any, base: ExperimentManager, url: str, n_evals: int) -> tuple[Any, Any, str]:
    """The storage at ``url``, the study (made or loaded) and its name."""
    import optuna

    storage = make_storage(url, args.heartbeat_interval, args.grace_period, args.max_retry)
    study_name = args.study_name or f"{base.name}-{args.algo}"
    study = optuna.create_study(
        storage=storage,
        sampler=make_sampler(args.sampler, args.n_startup_trials, args.sampler_seed),
        pruner=make_pruner(args.pruner, args.n_startup_trials, n_evals),
        study_name=study_name,
        direction="maximize",
        load_if_exists=True,
    )
    return storage, study, study_name


def _run_until_stopped(study: Any, storage: Any, objective: Objective, args: Any) -> None:
    """This worker's trials, until they are done or Ctrl-C / SIGTERM stops it."""
    # SIGTERM (a scheduler's stop, `kill`) ends the worker as Ctrl-C does: its running trial
    # is told failed (and retried by another worker), the study's outputs are written
    previous = _sigterm_as_interrupt()
    try:
        run_worker(study, storage, objective, args.n_trials, args.max_total_trials, args.n_jobs)
    except KeyboardInterrupt:
        print("\nInterrupted: the running trial is marked failed; the study keeps the others")
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _print_study_summary(study: Any, study_name: str, written: Sequence[Path]) -> None:
    """The trials by state, the best one, and the files written."""
    import optuna

    states = [t.state.name for t in study.get_trials(deepcopy=False)]
    print(
        f"Study {study_name!r}: {len(states)} trials ({', '.join(f'{s} {states.count(s)}' for s in sorted(set(states)))})"
    )
    if study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        print(f"Best trial {study.best_trial.number}: {study.best_value:.4f} with {study.best_params}")
    for path in written:
        print(f"Wrote {path}")


def _sigterm_as_interrupt() -> Any:
    """Raise ``KeyboardInterrupt`` on SIGTERM (main thread only); return the old handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def _first_choices(sampler: Callable[[Any], dict[str, Any]]) -> dict[str, Any]:
    """A parameter set of ``sampler``'s space (each categorical's first value, each range's
    low end): checks the space's overrides against the block before any trial runs."""

    class First:
        def __init__(self) -> None:
            self.params: dict[str, Any] = {}

        def suggest_categorical(self, name: str, choices: Sequence[Any]) -> Any:
            self.params[name] = choices[0]
            return choices[0]

        def suggest_float(self, name: str, low: float, high: float, **_: Any) -> float:
            self.params[name] = low
            return low

        def suggest_int(self, name: str, low: int, high: int, **_: Any) -> int:
            self.params[name] = low
            return low

    first = First()
    sampler(first)
    return first.params
