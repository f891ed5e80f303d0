"""The fits behind the filter tables: what is fitted, one small record per finished fit,
reuse of finished fits, and running them in parallel (``python -m sb3_pmc.bench filters``).

A *fit job* is one filter of one configuration fitted with one seed on one dataset. The
benchmark's plan (:func:`plan_jobs`):

- every dataset: ``pmc`` (the authors' layout), ``fc`` with sigmoid means and with
  clipped-linear means (the table's FC is the better of the two on validation NLL), each
  with every seed of ``seeds``; the four sequence models with the first ``seq_seeds``
  seeds;
- every dataset: PMC's departures of :data:`PMC_DEPARTURES` (for long gaps since the last
  detection), each its own row beside the authors', with every seed;
- the ablation datasets: the authors' PMC with each single change back toward this
  package's first PMC (sigmoid means, one scalar gate, an MLP motion branch, no prior NLL
  term) and that first PMC itself (``pmc_v1``), and each long-gap departure alone
  (:data:`GAP_ABLATIONS`), with every seed; a table row among them is fitted once.

A finished fit writes a JSON record (test-split metrics, metrics by time since the last
detection, how the fit went, provenance) under ``records_dir/<dataset>/<row>_s<seed>.json``.
Records are small and committed, so a benchmark longer than one working session goes on
where it stopped, on any machine: a job whose :func:`job_key` (architecture, resolved fit
config, seed, the training and test data's sha256) is its record's, and whose behaviour
(what the filters' code does on a probe of the training data,
:func:`sb3_pmc.filters.probe.behaviour_summary`) matches the record's up to rounding
(:func:`sb3_pmc.filters.probe.behaviour_match`), is not fitted again: a refactor of
``sb3_pmc/filters/`` that leaves the fits' outputs unchanged keeps every record, and so does
another CPU kind that rounds them differently in the last bits. A record of another key or
behaviour is refitted over (:mod:`sb3_pmc.paper.filter_fit_keys` moves the records of the
older keys, the code's text and the exact hash of its behaviour, format ``behaviour-1``).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_pmc.common.provenance import provenance
from sb3_pmc.common.records import payload_key, read_record, write_record

SEQUENCE_MODELS = ("lstm", "gnn", "vrnn", "vrnn_gnn")
#: bins of time since the last detection, in env steps (inclusive bounds; None: no bound)
DT_BINS: tuple[tuple[str, int, int | None], ...] = (
    ("0", 0, 0),
    ("1-5", 1, 5),
    ("6-20", 6, 20),
    ("21+", 21, None),
)
#: the ablation rows: name -> (architecture, hparams overrides), each one change back
ABLATIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "pmc": ("pmc", {}),
    "pmc_means_sigmoid": ("pmc", {"means": "sigmoid"}),
    "pmc_gate_scalar": ("pmc", {"gate": "scalar"}),
    "pmc_motion_mlp": ("pmc", {"motion": "mlp"}),
    "pmc_no_prior_nll": ("pmc", {"prior_nll": False}),
    "pmc_v1": ("pmc_v1", {}),
}
ABLATION_LABELS = {
    "pmc": "authors' layout",
    "pmc_means_sigmoid": "sigmoid means",
    "pmc_gate_scalar": "one scalar gate",
    "pmc_motion_mlp": "MLP motion branch",
    "pmc_no_prior_nll": "no prior NLL term",
    "pmc_v1": "all of them (our first PMC)",
}
#: the long-gap departures (``sb3_pmc.filters.pmc``: what the prior and the motion branch
#: read, sigmas that grow with dt), each alone on the ablation datasets: name -> (architecture,
#: hparams overrides)
GAP_ABLATIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "pmc_prior_dt": ("pmc", {"prior_input": "start_dt"}),
    "pmc_prior_last": ("pmc", {"prior_input": "start_last"}),
    "pmc_motion_last": ("pmc", {"motion_input": "estimate_last"}),  # also a table row (PMC_DEPARTURES)
    "pmc_sigma_growth": ("pmc", {"sigma_growth": True}),
}
ABLATION_LABELS.update({
    "pmc_prior_dt": "departure: the prior reads dt",
    "pmc_prior_last": "departure: the prior reads the last detection and dt",
    "pmc_motion_last": "departure: the motion branch reads the last detection",
    "pmc_sigma_growth": "departure: sigmas grow with dt",
})  # fmt: skip
#: PMC's departures in Tables 1 and 2, beside the authors' layout (the paper's row), with every
#: seed on every dataset: the ``--models`` name -> the hparams overrides of ``pmc``
PMC_DEPARTURES: dict[str, dict[str, Any]] = {
    "pmc_motion_last": GAP_ABLATIONS["pmc_motion_last"][1],
}
PMC_DEPARTURES["pmc_motion_prior_last"] = {**PMC_DEPARTURES["pmc_motion_last"], "prior_input": "start_last"}
# the anchored branch alone is overconfident after long gaps on the random data (median
# sigma 0.0088 against an error of 0.13 at 21+ steps, results/filter_gaps.md)
PMC_DEPARTURES["pmc_motion_prior_last_sigma"] = {
    **PMC_DEPARTURES["pmc_motion_prior_last"],
    "sigma_growth": True,
}
# on some seeds of the heuristic data the row above's prior collapses to one Gaussian at the
# sigma cap and its detached embedding stops learning (21+ steps: 1.30 and 0.89 of 3.08):
# here the combined NLL trains the prior, which also reads the last velocity
PMC_DEPARTURES["pmc_motion_prior_track_sigma_joint"] = {
    **PMC_DEPARTURES["pmc_motion_prior_last_sigma"],
    "prior_input": "start_track",
    "prior_nll": False,
}
#: the FC variants; the tables' FC is the one with the better mean validation NLL
FC_ROWS: dict[str, dict[str, Any]] = {"fc_sigmoid": {"means": "sigmoid"}, "fc_clip": {"means": "clip"}}
#: the records' key format: ``behaviour-2`` keys the job and its data; what the code does is
#: the record's ``behaviour`` summary, matched up to rounding (``behaviour-1`` hashed it exactly)
KEY_FORMAT = "behaviour-2"


@dataclass(frozen=True)
class FitJob:
    """One filter configuration fitted with one seed on one dataset.

    :param dataset: ``"random"`` or ``"heuristic"``.
    :param row: the row name (e.g. ``"pmc"``, ``"fc_clip"``, ``"pmc_gate_scalar"``).
    :param arch: the registered architecture.
    :param seed: fitting seed (weights, validation split, shuffling).
    :param config: the resolved fit config (``hparams``, ``epochs``, ``batch_size``, ``lr``,
        ``weight_decay``, ``patience``, ``val_fraction``).
    """

    dataset: str
    row: str
    arch: str
    seed: int
    config: dict[str, Any] = field(hash=False)

    @property
    def name(self) -> str:
        """``<row>_s<seed>``: the record's and the checkpoint's file name."""
        return f"{self.row}_s{self.seed}"


def job_key(job: FitJob, train_sha256: str, test_sha256: str) -> str:
    """The exact part of what a fit's result depends on, hashed; the code's part is the
    record's ``behaviour`` (:func:`job_behaviours`), matched up to rounding.

    :param job: the fit.
    :param train_sha256: its training data's ``data_sha256``.
    :param test_sha256: its test data's.
    """
    payload = {
        "format": KEY_FORMAT,
        "arch": job.arch,
        "config": job.config,
        "seed": job.seed,
        "train_sha256": train_sha256,
        "test_sha256": test_sha256,
    }
    return payload_key(payload)


def _datasets(jobs: Sequence[FitJob], data_dirs: dict[str, tuple[str | Path, str | Path]]) -> dict[str, list]:
    """dataset -> its (training, test) datasets, loaded once, for the datasets of ``jobs``."""
    from sb3_pmc.data.dataset import load_dataset

    return {d: [load_dataset(p) for p in data_dirs[d]] for d in {j.dataset for j in jobs}}


def job_keys(
    jobs: Sequence[FitJob], data_dirs: dict[str, tuple[str | Path, str | Path]], pairs: dict | None = None
) -> list[str]:
    """:func:`job_key` of every job, in order (each dataset loaded once).

    :param jobs: the plan.
    :param data_dirs: dataset -> (training folder, test folder).
    :param pairs: those datasets already loaded (:func:`keys_and_behaviours`), or ``None``.
    """
    pairs = _datasets(jobs, data_dirs) if pairs is None else pairs
    return [job_key(j, *(x.metadata["data_sha256"] for x in pairs[j.dataset])) for j in jobs]


def job_behaviours(
    jobs: Sequence[FitJob], data_dirs: dict[str, tuple[str | Path, str | Path]], pairs: dict | None = None
) -> list[dict[str, Any]]:
    """What the code does for every job, in order: its
    :func:`~sb3_pmc.filters.probe.behaviour_summary` on its training data's probe (about
    0.1-0.3 s a job on one thread).

    :param jobs: the plan.
    :param data_dirs: dataset -> (training folder, test folder).
    :param pairs: those datasets already loaded, or ``None``.
    """
    from sb3_pmc.filters.probe import behaviour_summary, probe_dataset, probe_outputs

    pairs = _datasets(jobs, data_dirs) if pairs is None else pairs
    probes = {d: probe_dataset(pair[0]) for d, pair in pairs.items()}
    return [behaviour_summary(probe_outputs(j.arch, j.config, j.seed, probes[j.dataset])) for j in jobs]


def keys_and_behaviours(
    jobs: Sequence[FitJob], data_dirs: dict[str, tuple[str | Path, str | Path]]
) -> tuple[list[str], list[dict[str, Any]]]:
    """:func:`job_keys` and :func:`job_behaviours`, the datasets loaded once for both."""
    pairs = _datasets(jobs, data_dirs)
    return job_keys(jobs, data_dirs, pairs), job_behaviours(jobs, data_dirs, pairs)


def reusable(record: dict[str, Any] | None, behaviour: dict[str, Any]) -> bool:
    """Whether a record read under its job's key was fitted by code that behaves as today's
    (:func:`~sb3_pmc.filters.probe.behaviour_match`).

    :param record: the record (``None``: there is none under the key).
    :param behaviour: today's summary for its job.
    """
    from sb3_pmc.filters.probe import behaviour_match

    return record is not None and behaviour_match(record.get("behaviour"), behaviour)


def plan_jobs(
    conf: str | Path,
    datasets: Sequence[str],
    seeds: Sequence[int],
    seq_seeds: int,
    ablation_datasets: Sequence[str],
    budget: float = 1.0,
    models: Sequence[str] | None = None,
) -> list[FitJob]:
    """Every fit of the benchmark, the detection filters first (fast, and the tables'
    main question), then the ablations, then the sequence models.

    :param conf: the filters YAML.
    :param datasets: datasets of Tables 1 and 2.
    :param seeds: fitting seeds of PMC, FC and the ablations.
    :param seq_seeds: how many of ``seeds`` the sequence models are fitted with.
    :param ablation_datasets: datasets that get the ablation rows.
    :param budget: scales every config's epochs (at least 1).
    :param models: architectures of the tables (``fc`` stands for both FC rows; a name of
        :data:`PMC_DEPARTURES` is PMC with its overrides); default all of them.
    """
    from sb3_pmc.filters.fit import load_filter_config

    models = ("pmc", *PMC_DEPARTURES, "fc", *SEQUENCE_MODELS) if models is None else models
    if not seeds:
        raise ValueError("at least one fitting seed is needed")
    if not 0 <= seq_seeds <= len(seeds):
        raise ValueError(f"seq_seeds must be between 0 and {len(seeds)}, got {seq_seeds}")

    def job(dataset: str, row: str, arch: str, overrides: dict[str, Any], seed: int) -> FitJob:
        cfg = load_filter_config(conf, arch, {f"hparams.{k}": v for k, v in overrides.items()})
        cfg = {**cfg, "epochs": max(1, round(cfg["epochs"] * budget))}
        return FitJob(dataset, row, arch, int(seed), cfg)

    jobs: list[FitJob] = []
    # seeds outermost: a run stopped by its time limit has as many seeds of every dataset
    for seed in seeds:
        for dataset in datasets:
            if "pmc" in models:
                jobs.append(job(dataset, "pmc", "pmc", {}, seed))
            jobs += [job(dataset, row, "pmc", o, seed) for row, o in PMC_DEPARTURES.items() if row in models]
            if "fc" in models:
                jobs += [job(dataset, row, "fc", o, seed) for row, o in FC_ROWS.items()]
    # a table row that is also an ablation row is fitted once (the ablation reads its records)
    table_rows = {r for r in ("pmc", *PMC_DEPARTURES) if r in models}
    for dataset in ablation_datasets:
        for seed in seeds:
            jobs += [
                job(dataset, row, arch, o, seed)
                for row, (arch, o) in {**ABLATIONS, **GAP_ABLATIONS}.items()
                if row not in table_rows or dataset not in datasets
            ]
    for dataset in datasets:
        for seed in seeds[:seq_seeds]:
            jobs += [job(dataset, arch, arch, {}, seed) for arch in SEQUENCE_MODELS if arch in models]
    return jobs


def time_since_detection_steps(dataset) -> np.ndarray:
    """``(rows,)`` env steps since the team's last detection, read through the layout."""
    from sb3_pmc.filters.base import DetectionFields

    fields = DetectionFields(dataset.layout)
    dt = fields.decode(torch.from_numpy(np.asarray(dataset["detection_fields"], dtype=np.float32)))["dt"]
    return np.rint(dt[..., 0].numpy() * dataset.layout.max_timesteps).astype(np.int64)


@torch.no_grad()
def score_rows(model, dataset, batch: int = 4096) -> dict[str, np.ndarray]:
    """Per-row LL and ADE of ``model`` on every row of ``dataset`` (model left in eval mode)."""
    from sb3_pmc.filters.metrics import ade
    from sb3_pmc.filters.mixture import log_likelihood
    from sb3_pmc.filters.training_data import FilterData

    data = FilterData(dataset, model.input_kind, getattr(model, "window", 1))
    model.eval()
    ll, dist = [], []
    for start in range(0, len(data), batch):
        x, y = data.batch(np.arange(start, min(start + batch, len(data))))
        mixture = model(x)
        ll.append(log_likelihood(mixture, y).numpy())
        dist.append(ade(mixture, y).numpy())
    return {"ll": np.concatenate(ll), "ade": np.concatenate(dist)}


def split_by_time_since_detection(scores: dict[str, np.ndarray], dt_steps: np.ndarray) -> dict[str, dict]:
    """Mean LL and ADE per bin of :data:`DT_BINS`, with the bin's share of the rows."""
    out = {}
    for label, lo, hi in DT_BINS:
        mask = (dt_steps >= lo) & (dt_steps <= (hi if hi is not None else np.iinfo(np.int64).max))
        n = int(mask.sum())
        out[label] = {
            "n_rows": n,
            "share": n / len(dt_steps),
            "ll": float(scores["ll"][mask].mean()) if n else float("nan"),
            "ade": float(scores["ade"][mask].mean()) if n else float("nan"),
        }
    return out


def run_job(
    job: FitJob, train_dir: str, test_dir: str, ckpt_path: str, key: str, behaviour: dict[str, Any]
) -> dict[str, Any]:
    """Fit, score on the test split, and return the record (one torch thread).

    :param job: the fit.
    :param train_dir: the training dataset folder.
    :param test_dir: the test dataset folder.
    :param ckpt_path: where the fit keeps its best checkpoint.
    :param key: the job's :func:`job_key`, stored in the record.
    :param behaviour: the code's behaviour for the job (:func:`job_behaviours`), stored in it.
    """
    from sb3_pmc.data.dataset import load_dataset
    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.fit import evaluate_filter, fit_filter

    t0 = time.perf_counter()
    train, test = load_dataset(train_dir), load_dataset(test_dir)
    cfg = job.config
    fit = fit_filter(
        job.arch, train, ckpt_path, cfg["hparams"],
        epochs=cfg["epochs"], batch_size=cfg["batch_size"], lr=cfg["lr"],
        weight_decay=cfg["weight_decay"], patience=cfg["patience"], val_fraction=cfg["val_fraction"],
        seed=job.seed, progress=False, num_threads=1,
    )  # fmt: skip
    torch.set_num_threads(1)
    model = load_filter(ckpt_path)
    metrics = evaluate_filter(model, test)
    by_dt = split_by_time_since_detection(score_rows(model, test), time_since_detection_steps(test))
    return {
        "key": key,
        "behaviour": behaviour,
        "job": asdict(job),
        "test": {k: metrics[k] for k in ("ll", "ade", "ctp", "n_rows")},
        "test_by_time_since_detection": by_dt,
        "fit": {
            "epochs_run": fit.epochs_run,
            "best_epoch": fit.best_epoch,
            "best_val_nll": fit.best_val_nll,
            "stop_reason": getattr(fit, "stop_reason", None),
            "seconds": time.perf_counter() - t0,
        },
        "provenance": provenance(),
    }


def _worker(args: tuple) -> dict[str, Any]:  # a module-level function: picklable by spawn
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    return run_job(*args)


def record_path(records_dir: str | Path, job: FitJob) -> Path:
    """Where the record of ``job`` lives."""
    return Path(records_dir) / job.dataset / f"{job.name}.json"


def checkpoint_path(ckpt_dir: str | Path, job: FitJob) -> Path:
    """Where the fit of ``job`` keeps its best checkpoint."""
    return Path(ckpt_dir) / job.dataset / f"{job.name}.pt"


def plan_fits(
    jobs: Sequence[FitJob],
    data_dirs: dict[str, tuple[str | Path, str | Path]],
    ckpt_dir: str | Path,
    records_dir: str | Path,
    keep_checkpoint: Callable[[FitJob], bool] | None = None,
) -> tuple[list[tuple[FitJob, str]], list[str]]:
    """Which jobs :func:`run_jobs` fits and which it reuses (fits nothing itself).

    :param jobs: the plan (:func:`plan_jobs`).
    :param data_dirs: dataset -> (training folder, test folder), already collected.
    :param ckpt_dir: the checkpoints' folder.
    :param records_dir: the records' folder.
    :param keep_checkpoint: jobs whose checkpoint must be there too for their record to count.
    :return: ``(todo, reused)``: the (job, key, behaviour) of each job to fit, and the reused
        jobs' names (``dataset/row_s<seed>``).
    """
    todo, reused = [], []
    keys, behaviours = keys_and_behaviours(jobs, data_dirs)
    for job, key, behaviour in zip(jobs, keys, behaviours, strict=True):
        needs_file = keep_checkpoint is not None and keep_checkpoint(job)
        if reusable(read_record(record_path(records_dir, job), key), behaviour) and (
            not needs_file or checkpoint_path(ckpt_dir, job).is_file()
        ):
            reused.append(f"{job.dataset}/{job.name}")
        else:
            todo.append((job, key, behaviour))
    return todo, reused


def run_jobs(
    jobs: Sequence[FitJob],
    data_dirs: dict[str, tuple[str, str]],
    ckpt_dir: str | Path,
    records_dir: str | Path,
    n_jobs: int = 2,
    time_limit_s: float | None = None,
    progress: bool = True,
    keep_checkpoint: Callable[[FitJob], bool] | None = None,
) -> dict[str, Any]:
    """Run the jobs that have no matching record, ``n_jobs`` at a time in subprocesses.

    :param jobs: the plan (:func:`plan_jobs`).
    :param data_dirs: dataset -> (training folder, test folder), already collected.
    :param ckpt_dir: checkpoints go to ``<ckpt_dir>/<dataset>/<row>_s<seed>.pt``.
    :param records_dir: records go to ``<records_dir>/<dataset>/<row>_s<seed>.json``.
    :param n_jobs: fits at a time (one torch thread each).
    :param time_limit_s: start no new fit after this many seconds (running ones finish; the
        first fit always starts); the next call goes on from there.
    :param progress: show a progress bar over the fits.
    :param keep_checkpoint: jobs whose checkpoint the caller needs: such a job is refitted
        when its record matches but its checkpoint is gone (records travel, checkpoints do not).
    :return: ``{"reused", "fitted", "left"}`` job names (``dataset/row_s<seed>``).
    """
    from tqdm import tqdm

    if n_jobs < 1:
        raise ValueError(f"n_jobs must be >= 1, got {n_jobs}")
    todo, reused = plan_fits(jobs, data_dirs, ckpt_dir, records_dir, keep_checkpoint)
    fitted: list[str] = []
    t0 = time.monotonic()
    bar = tqdm(total=len(todo), desc="filter fits", unit="fit", disable=not progress)
    ctx = multiprocessing.get_context("spawn")
    pending: dict = {}
    queue = list(todo)
    left: list[str] = []
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as pool:
        while queue or pending:
            while queue and len(pending) < n_jobs:
                started = len(todo) - len(queue)
                if started and time_limit_s is not None and time.monotonic() - t0 > time_limit_s:
                    left = [f"{j.dataset}/{j.name}" for j, _, _ in queue]
                    queue.clear()
                    break
                job, key, behaviour = queue.pop(0)
                ckpt = checkpoint_path(ckpt_dir, job)
                ckpt.parent.mkdir(parents=True, exist_ok=True)
                train_dir, test_dir = data_dirs[job.dataset]
                args = (job, str(train_dir), str(test_dir), str(ckpt), key, behaviour)
                pending[pool.submit(_worker, args)] = job
            if not pending:
                break
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                job = pending.pop(future)
                write_record(record_path(records_dir, job), future.result())
                fitted.append(f"{job.dataset}/{job.name}")
                bar.set_postfix_str(job.name)
                bar.update()
    bar.close()
    return {"reused": reused, "fitted": fitted, "left": left}
