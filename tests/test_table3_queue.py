"""``python -m sb3_pmc.reproduce --storage``: Table 3's runs as a queue of Optuna trials, on
SQLite and on a real PostgreSQL server: two workers drain it with every run once, a dead
worker's run is run again, the records are gathered, and a bad storage is refused."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from sb3_pmc.paper import table3, table3_records, table3_runs
from sb3_pmc.paper.table3 import TrainingJob
from sb3_pmc.paper.table3_queue import KEY_ATTR, QueueObjective, enqueue_runs, run_queue
from sb3_pmc.zoo.storage import make_storage

ROOT = Path(__file__).resolve().parent.parent


def jobs(tmp_path: Path) -> list[TrainingJob]:
    return [
        TrainingJob(v, s, ["true"], tmp_path, tmp_path / f"{v}_{s}.log", 400, f"key-{v}-{s}")
        for v in ("BaseObs", "PMC-Heu")
        for s in (1, 2)
    ]


@pytest.fixture
def fake_runs(monkeypatch):
    """``table3_runs.run_one`` replaced by a fast fake that writes a record (and counts its calls)."""
    calls: list[tuple[str, int, str]] = []
    lock = threading.Lock()

    def run_one(job, records, n_episodes):
        with lock:
            calls.append((job.variant, job.seed, threading.current_thread().name))
        time.sleep(0.2)
        record = {
            "key": job.key, "variant": job.variant, "seed": job.seed, "env_steps": job.n_steps,
            "run": f"runs/{job.variant}_{job.seed}", "evaluated_model": "absent.zip",
            "episodes": [{"detection_rate": 0.25 * job.seed, "closest_distance": 0.1, "reward": 1.0}],
            "training_curve": {}, "validation_curve": {}, "wall_s": 0.2, "provenance": {"git_revision": "x"},
            "evaluated_env_steps": job.n_steps,
        }  # fmt: skip
        table3_records.write_record(records, record)
        return {**record, "from_record": None}

    monkeypatch.setattr(table3_runs, "run_one", run_one)
    return calls


def test_two_workers_drain_the_queue_with_every_run_once(tmp_path, storage_url, fake_runs):
    planned = jobs(tmp_path)
    study_name = f"queue-{tmp_path.name}"
    workers = [
        threading.Thread(
            target=run_queue,
            args=(planned, tmp_path / f"records_{i}", 50, storage_url, study_name, 1),
            kwargs={"verbose": False},
            name=f"worker{i}",
        )
        for i in range(2)
    ]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=120)
    assert sorted(c[:2] for c in fake_runs) == sorted((j.variant, j.seed) for j in planned)  # each once
    study = optuna.load_study(study_name=study_name, storage=storage_url)
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    assert sorted(t.user_attrs[KEY_ATTR] for t in complete) == sorted(j.key for j in planned)
    for t in complete:
        assert t.params == {"variant": t.user_attrs["variant"], "seed": t.user_attrs["seed"]}
        assert t.value == pytest.approx(0.25 * t.params["seed"])
    # both workers end with every record, the ones they ran and the gathered ones
    for i in range(2):
        got = sorted(p.name for p in (tmp_path / f"records_{i}").glob("*.json"))
        assert got == sorted(f"{j.variant}_s{j.seed}.json" for j in planned)
    # a later worker finds the queue done: it enqueues and runs nothing
    assert run_queue(planned, tmp_path / "records_late", 50, storage_url, study_name, 1, verbose=False) == {
        "study": study_name,
        "enqueued": 0,
        "gathered": 4,
    }
    assert len(fake_runs) == 4


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used")
def test_a_dead_workers_run_is_run_again_by_the_next(tmp_path, storage_url, fake_runs):
    planned = jobs(tmp_path)[:2]
    study_name = f"dead-{tmp_path.name}"
    storage = make_storage(storage_url, heartbeat_interval=1, grace_period=2)
    study = optuna.create_study(storage=storage, study_name=study_name, direction="maximize")
    enqueue_runs(study, planned)
    dead = study.ask()  # a worker takes the first run, beats once, and dies
    storage.record_heartbeat(dead._trial_id)
    time.sleep(2.5)
    run_queue(planned, tmp_path / "records", 50, storage_url, study_name, 1, 2, verbose=False)
    trials = study.get_trials(deepcopy=False)
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE, TrialState.COMPLETE]
    assert trials[2].user_attrs[KEY_ATTR] == trials[0].user_attrs[KEY_ATTR] == planned[0].key
    assert sorted(c[:2] for c in fake_runs) == [(j.variant, j.seed) for j in planned]


def test_two_running_duplicates_leave_the_run_to_the_first(tmp_path, fake_runs):
    """Regression: both duplicates used to step aside for each other, and nobody ran it."""
    planned = jobs(tmp_path)[:1]
    storage = f"sqlite:///{tmp_path / 'q.db'}"
    study = optuna.create_study(storage=storage, study_name="race", direction="maximize")
    for _ in range(2):
        study.enqueue_trial({"variant": "BaseObs", "seed": 1}, user_attrs={KEY_ATTR: planned[0].key})
    first, second = study.ask(), study.ask()  # two workers took one each, at the same time
    objective = QueueObjective(planned, tmp_path / "records", 50)
    with pytest.raises(optuna.TrialPruned):
        objective(second)
    assert objective(first) == pytest.approx(0.25) and len(fake_runs) == 1


def test_a_duplicate_queue_entry_is_not_run_twice(tmp_path, fake_runs):
    planned = jobs(tmp_path)[:1]
    storage = f"sqlite:///{tmp_path / 'q.db'}"
    study = optuna.create_study(storage=storage, study_name="dup", direction="maximize")
    for _ in range(2):  # two workers that enqueued at the same instant
        study.enqueue_trial({"variant": "BaseObs", "seed": 1}, user_attrs={KEY_ATTR: planned[0].key})
    run_queue(planned, tmp_path / "records", 50, storage, "dup", 1, verbose=False)
    trials = study.get_trials(deepcopy=False)
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.PRUNED]
    assert trials[1].user_attrs["duplicate"] == 0 and len(fake_runs) == 1


def test_a_study_of_other_settings_is_refused(tmp_path, fake_runs):
    storage = f"sqlite:///{tmp_path / 'q.db'}"
    study = optuna.create_study(storage=storage, study_name="other", direction="maximize")
    study.enqueue_trial({"variant": "BaseObs", "seed": 1}, user_attrs={KEY_ATTR: "another-budget"})
    objective = QueueObjective(jobs(tmp_path), tmp_path / "records", 50)
    with pytest.raises(ValueError, match="holds a Table 3 run of other settings"):
        objective(study.ask())


def test_reproduce_refuses_a_bad_storage_in_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_pmc.reproduce", "--budget", "0.002", "--work", str(tmp_path / "w"),
         "--out", str(tmp_path / "o"), "--variants", "BaseObs", "--storage", "postgresql://u@127.0.0.1:1/db"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "--storage postgresql://u@127.0.0.1:1/db: cannot open the database" in proc.stderr


@pytest.mark.slow
def test_two_reproduce_workers_on_two_folders_write_the_same_table(tmp_path):
    """Two "machines" (two --work folders with the same filter files) drain one SQLite queue
    of real tiny runs; each run is trained once, on one of them, and both write the table."""
    import json
    import shutil

    a, b = tmp_path / "a", tmp_path / "b"
    table3.stage_filters(a, 0.002, False, False, ["BaseObs"])
    shutil.copytree(a / "filters", b / "filters")
    storage = f"sqlite:///{tmp_path / 'queue.db'}"

    def cmd(work: Path) -> list[str]:
        return [
            sys.executable, "-m", "sb3_pmc.reproduce", "--budget", "0.002", "--variants", "BaseObs",
            "Detections", "--seeds", "1000", "2000", "--work", str(work), "--out", str(work / "out"),
            "--reuse-filters", "--episodes", "2", "--no-progress", "--storage", storage,
            "--study-name", "t3", "--heartbeat-interval", "2",
        ]  # fmt: skip

    procs = [
        subprocess.Popen(cmd(w), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for w in (a, b)
    ]
    for p in procs:
        out, _ = p.communicate(timeout=1800)
        assert p.returncode == 0, out[-3000:]
    trained = [p for w in (a, b) for p in (w / "logs").glob("seed_*/maddpg/*_*") if p.is_dir()]
    assert len(trained) == 4  # 2 rows x 2 seeds, each on one machine only
    tables = [json.loads((w / "out" / "table3.json").read_text()) for w in (a, b)]
    assert [r["summary"] for r in tables[0]["rows"]] == [r["summary"] for r in tables[1]["rows"]]
    study = optuna.load_study(study_name="t3", storage=storage)
    assert [t.state for t in study.get_trials()] == [TrialState.COMPLETE] * 4
