"""Table 3's runs as a queue of Optuna trials that any number of workers drain
(``python -m sb3_pmc.reproduce --storage URL --study-name S``).

Every worker runs the same command. It plans the runs (rows x seeds at the budget, each with
its record key: :mod:`sb3_pmc.paper.table3_records`), enqueues those the study does not hold
yet as trials with fixed parameters ``variant`` and ``seed`` and the user attribute
``table3_key``, then takes waiting trials one at a time until every key has a complete
trial: it trains and evaluates the run as the one-machine command does (a record in its own
``--records`` folder is reused), and stores the run's record in the trial (user attribute
``record``; tens of kB), with the run folder and the evaluated model's path
(``run``, ``evaluated_model``, relative to that worker's folder) and the worker (host:pid).
The trial's value is the run's detection rate on Table 3's episodes (what the table reports;
nothing is chosen by it). A worker killed mid-run stops beating; the next worker that looks
fails its trial and runs it again (Optuna's heartbeat and retry callback, as in
:mod:`sb3_pmc.zoo.optimize`); a worker whose queue is empty while another's run is going
waits for it, so the study completes as long as one worker lives. When the study is
complete, the worker gathers every record from it into its ``--records`` folder and writes
the tables as the one-machine command does: any worker, or a later run of the same command,
writes the same tables.

What the machines must share: the database; the filter checkpoints of ``<work>/filters``
(the same files: a record's key holds their sha256, so fit them once and copy them, e.g.
``reproduce --reuse-filters`` on each machine after the copy); the YAML and the code. The
model files stay where they were trained: the tables and training curves need only the
records, while the side-by-side replay and ``--ship`` need the PMC(Heu) (or shipped row's)
models on the machine that writes the tables (a shared ``--work`` folder, or copy the run
folders named by the trials' ``run`` attributes to the same paths).

Two workers that enqueue at the same instant may both add a key; a trial whose key already
has a complete or running trial of a lower number is then told pruned (user attribute
``duplicate``) without training, so no run is trained twice, and a run that no live trial
holds any more is queued again.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

KEY_ATTR = "table3_key"
#: the ``seed`` parameter's range (any training seed)
SEED_HIGH = 2**31 - 1


class QueueEmpty(RuntimeError):
    """A trial that is not one of the queue's (it arrived after the last one was taken)."""


def enqueue_runs(study: Any, jobs: Sequence[Any]) -> int:
    """Enqueue the runs whose keys the study holds in no waiting, running or complete trial.

    :return: how many were enqueued.
    """
    from optuna.trial import TrialState

    live = (TrialState.WAITING, TrialState.RUNNING, TrialState.COMPLETE)
    held = {t.user_attrs.get(KEY_ATTR) for t in study.get_trials(deepcopy=False, states=live)}
    added = 0
    for job in jobs:
        if job.key not in held:
            study.enqueue_trial(
                {"variant": job.variant, "seed": job.seed},
                user_attrs={KEY_ATTR: job.key, "variant": job.variant, "seed": job.seed},
            )
            added += 1
    return added


class QueueObjective:
    """Run the queued trial's Table 3 run (:func:`sb3_pmc.paper.table3_runs.run_one`) and store its record in the trial.

    :param jobs: the planned runs (:func:`sb3_pmc.paper.table3.plan_training`).
    :param records: this worker's records folder.
    :param n_episodes: Table 3's evaluation episodes.
    """

    def __init__(self, jobs: Sequence[Any], records: Path, n_episodes: int) -> None:
        self.jobs = {job.key: job for job in jobs}
        self.records = Path(records)
        self.n_episodes = n_episodes

    def __call__(self, trial: Any) -> float:
        import optuna
        from optuna.trial import TrialState

        from sb3_pmc.paper import table3_runs

        key = trial.user_attrs.get(KEY_ATTR)
        if key is None:
            raise QueueEmpty(f"trial {trial.number} is not a queued Table 3 run")
        job = self.jobs.get(key)
        if job is None:
            raise ValueError(
                f"study {trial.study.study_name!r} holds a Table 3 run of other settings "
                f"({trial.user_attrs.get('variant')} seed {trial.user_attrs.get('seed')}); "
                "use another --study-name for these"
            )
        # one value space for every trial of a study (Optuna refuses a changing one)
        trial.suggest_categorical("variant", [v for v, _, _ in table3_runs.LEARNING_ROWS])
        trial.suggest_int("seed", 0, SEED_HIGH)
        # the lowest-numbered live trial of a key runs it; a later duplicate steps aside (two
        # duplicates that both stepped aside for each other would leave the run undone)
        others = [
            t
            for t in trial.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.RUNNING))
            if t.user_attrs.get(KEY_ATTR) == key and t.number < trial.number
        ]
        if others:
            trial.set_user_attr("duplicate", others[0].number)
            raise optuna.TrialPruned(f"trial {others[0].number} holds this run")
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        record = table3_runs.run_one(job, self.records, self.n_episodes)
        record = {k: v for k, v in record.items() if k != "from_record"}
        trial.set_user_attr("record", json.loads(json.dumps(record, default=str)))
        trial.set_user_attr("run", str(record.get("run")))
        trial.set_user_attr("evaluated_model", str(record.get("evaluated_model")))
        rates = [e["detection_rate"] for e in record["episodes"]]
        return float(sum(rates) / len(rates))


def drain(study: Any, storage: Any, objective: QueueObjective, poll_s: float | None = None) -> None:
    """Take the study's waiting trials until every planned key has a complete trial, waiting
    for other workers' running trials (and retrying those whose worker died).

    :raises RuntimeError: a planned run failed (not by a dead worker: by an error), naming it.
    """
    import optuna
    from optuna.trial import TrialState

    from sb3_pmc.zoo.optimize import run_trial
    from sb3_pmc.zoo.storage import heartbeat_seconds, quiet_heartbeats

    keys = set(objective.jobs)
    interval = heartbeat_seconds(storage)
    poll_s = poll_s if poll_s is not None else float(interval or 1)
    while True:
        if interval is not None:
            with quiet_heartbeats():
                optuna.storages.fail_stale_trials(study)
        trials = [t for t in study.get_trials(deepcopy=False) if t.user_attrs.get(KEY_ATTR) in keys]
        by_state: dict[TrialState, set[str]] = {}
        for t in trials:
            by_state.setdefault(t.state, set()).add(t.user_attrs[KEY_ATTR])
        complete = by_state.get(TrialState.COMPLETE, set())
        if complete >= keys and not by_state.get(TrialState.WAITING):
            return  # (a duplicate still waiting is taken first: told pruned, it leaves the queue)
        if not by_state.get(TrialState.WAITING):
            running = by_state.get(TrialState.RUNNING, set()) - complete
            if running and interval is not None:
                time.sleep(poll_s)  # another worker's run: wait for it, or for it to go stale
                continue
            failed = sorted(
                (t for t in trials if t.state == TrialState.FAIL and t.user_attrs[KEY_ATTR] not in complete),
                key=lambda t: t.number,
            )
            lost = (
                keys
                - complete
                - by_state.get(TrialState.RUNNING, set())
                - {t.user_attrs[KEY_ATTR] for t in failed}
            )
            if lost:  # no live trial holds these runs (e.g. a duplicate pruned): queue them again
                enqueue_runs(study, [objective.jobs[k] for k in sorted(lost)])
                continue
            if failed:
                t = failed[-1]
                raise RuntimeError(
                    f"Table 3 run {t.user_attrs.get('variant')} seed {t.user_attrs.get('seed')} failed "
                    f"(trial {t.number}: {t.user_attrs.get('fail_reason', 'see its worker log')}); "
                    "fix it and run the command again (its trial is enqueued anew)"
                )
            return  # nothing waits, runs or failed: the other keys are not in this study's queue
        with quiet_heartbeats():
            trial = study.ask()
        run_trial(study, storage, trial, objective, (QueueEmpty,))


def gather(study: Any, jobs: Sequence[Any], records: Path) -> int:
    """Write the record of every complete queued trial into ``records`` (where a matching one
    is not there yet); return how many were written."""
    from optuna.trial import TrialState

    from sb3_pmc.paper import table3_records

    keys = {job.key for job in jobs}
    written = 0
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        record = t.user_attrs.get("record")
        if t.user_attrs.get(KEY_ATTR) not in keys or not isinstance(record, dict):
            continue
        path = table3_records.record_path(records, record["variant"], record["seed"])
        if table3_records.read_record(path, record["key"]) is None:
            table3_records.write_record(records, record)
            written += 1
    return written


def run_queue(
    jobs: Sequence[Any],
    records: Path,
    n_episodes: int,
    storage_url: str,
    study_name: str,
    heartbeat_interval: int = 60,
    grace_period: int | None = None,
    max_retry: int = 3,
    verbose: bool = True,
) -> dict[str, Any]:
    """Enqueue, drain and gather (see the module docstring).

    :raises ValueError: a bad or unreachable storage (one line).
    """
    import optuna

    from sb3_pmc.zoo.storage import make_storage

    storage = make_storage(storage_url, heartbeat_interval, grace_period, max_retry)
    study = optuna.create_study(
        storage=storage, study_name=study_name, direction="maximize", load_if_exists=True
    )
    added = enqueue_runs(study, jobs)
    if verbose:
        print(f"Study {study_name!r}: {len(jobs)} Table 3 runs, {added} enqueued by this worker")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    drain(study, storage, QueueObjective(jobs, records, n_episodes))
    gathered = gather(study, jobs, records)
    if verbose:
        print(f"Study {study_name!r} complete: {gathered} records gathered into {records}")
    return {"study": study_name, "enqueued": added, "gathered": gathered}
