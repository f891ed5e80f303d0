""":func:`sb3_pmc.zoo.storage.make_storage`: workers sharing one database each take a
different waiting trial (SQLite and a real PostgreSQL server)."""

from __future__ import annotations

import threading
from collections import Counter

import optuna
import pytest

from sb3_pmc.zoo.storage import make_storage, quiet_heartbeats

N_TRIALS = 40


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
def test_workers_never_take_the_same_waiting_trial(storage_url, tmp_path):
    """Regression: on SQLite, two workers' ``study.ask()`` both took one waiting trial (pysqlite
    begins a transaction only at the first write, and SQLite has no ``SELECT ... FOR UPDATE``),
    so Table 3's queue trained a run twice and a worker died telling a finished trial."""
    name = f"ask-{tmp_path.name}"
    study = optuna.create_study(storage=make_storage(storage_url), study_name=name)
    for i in range(N_TRIALS):
        study.enqueue_trial({"x": float(i)})
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    taken: Counter[int] = Counter()
    lock = threading.Lock()
    start = threading.Barrier(4)

    def worker() -> None:
        mine = optuna.load_study(study_name=name, storage=make_storage(storage_url))
        start.wait()
        while True:
            with quiet_heartbeats():
                trial = mine.ask()
            if trial.number >= N_TRIALS:  # the queue is empty: a sampler's trial
                return
            with lock:
                taken[trial.number] += 1

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert sorted(taken.items()) == [(i, 1) for i in range(N_TRIALS)]
