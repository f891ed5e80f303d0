"""Fitting a filter on a dataset, scoring it, and reading its zoo-style configuration.

:func:`fit_filter` trains any registered architecture (``"detections"`` or ``"sequence"``
input) with Adam on the mixture NLL (:meth:`BaseFilter.training_loss`):

- reproducible: ``torch.manual_seed(seed)`` before the weights are made, a numpy
  ``Generator(seed)`` for subsampling and shuffling, the validation split by whole episodes
  (:meth:`FilterData.split_by_episode` with the same seed);
- after each epoch the validation NLL, LL, ADE and CTP (eval mode, no grad, in chunks),
  optionally as TensorBoard scalars in ``<tensorboard_log>/<arch>_<n>`` like SB3's runs;
- the best model by validation NLL is saved atomically (:meth:`BaseFilter.save`) each time
  it improves, and training stops after ``patience`` epochs without improvement;
- a NaN / inf loss (or validation NLL) stops training with
  :attr:`FitResult.stopped_reason` set; the checkpoint on disk is then the last good one,
  never a model with non-finite weights;
- the checkpoints kept while training runs say ``training["fit_complete"] = False``; when
  the fit ends the best one is written once more with ``fit_complete = True``,
  ``stop_reason`` (:data:`STOP_REASONS`) and ``epochs_run``. A fit killed
  midway (SIGKILL, a crash, Ctrl-C) thus leaves a file that
  :func:`sb3_pmc.filters.load_filter` refuses unless ``allow_unfinished=True``.

:func:`evaluate_filter` gives the Table 1 / 2 metrics (LL, ADE, CTP) on a whole dataset.

:func:`load_filter_config` reads one block of ``zoo_configs/filters.yml`` with
``yaml.safe_load`` (never ``eval()``), applies ``key:value`` overrides (dotted for nested
keys, ``hparams.hidden:24``) and checks every key, type and range with the value rules of
:mod:`sb3_pmc.common.schema`, the training config's too (so ``lr: 1e-3``, which PyYAML reads as
a string, is 0.001 in both).
"""

from __future__ import annotations

import difflib
import inspect
import logging
import math
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tqdm import tqdm

from sb3_pmc.common import schema
from sb3_pmc.common.provenance import provenance
from sb3_pmc.common.schema import Param
from sb3_pmc.data.dataset import Dataset, load_dataset
from sb3_pmc.filters.base import FILTERS, BaseFilter
from sb3_pmc.filters.metrics import evaluate_mixture
from sb3_pmc.filters.training_data import FilterData

logger = logging.getLogger(__name__)

EVAL_BATCH = 2048  # rows per validation chunk: sequence windows are (B, 16, A, D)

#: ``training["stop_reason"]`` of a finished fit: every epoch ran, patience ran out, or a
#: NaN / inf stopped it (the checkpoint is then the last good epoch's)
STOP_REASONS = ("all_epochs", "early_stopped", "nan_stopped")


@dataclass
class FitResult:
    """What :func:`fit_filter` did.

    :param best_epoch: the epoch (1-based) of the saved checkpoint; 0 if none was saved.
    :param best_val_nll: its validation NLL (``inf`` if none was saved).
    :param epochs_run: epochs started (an epoch cut by a NaN loss counts).
    :param stopped_early: training ended before ``epochs`` (patience or a NaN).
    :param history: one dict per completed epoch: ``epoch, train_loss, train_nll, val_nll,
        val_ll, val_ade, val_ctp, seconds``.
    :param path: the checkpoint written, or ``None`` if no epoch ever completed cleanly.
    :param stopped_reason: why training ended early (``None`` if it ran every epoch).
    :param tensorboard_dir: the TensorBoard run folder, if one was written.
    :param n_train_rows: training rows used per epoch.
    :param n_val_rows: validation rows.
    :param seconds: wall time of the whole fit.
    :param model: the fitted filter with the best weights (those of the checkpoint), in eval
        mode; ``None`` if no checkpoint was written.
    :param stop_reason: how the fit ended, one of :data:`STOP_REASONS` (also in the
        checkpoint's ``training`` metadata, with ``fit_complete = True``).
    """

    best_epoch: int
    best_val_nll: float
    epochs_run: int
    stopped_early: bool
    history: list[dict[str, float]]
    path: Path | None
    stopped_reason: str | None = None
    tensorboard_dir: Path | None = None
    n_train_rows: int = 0
    n_val_rows: int = 0
    seconds: float = 0.0
    model: BaseFilter | None = field(default=None, repr=False)
    stop_reason: str = "all_epochs"

    @property
    def seconds_per_epoch(self) -> float:
        """Mean wall time of a completed epoch (training and validation)."""
        return float(np.mean([h["seconds"] for h in self.history])) if self.history else math.nan


def _as_dataset(dataset: Dataset | str | Path) -> Dataset:
    return dataset if isinstance(dataset, Dataset) else load_dataset(dataset)


def dataset_summary(dataset: Dataset) -> dict[str, Any]:
    """The part of a dataset's metadata a filter checkpoint records (what it was fit on)."""
    meta = dataset.metadata
    return {
        "format": meta.get("format"),
        "policy": meta.get("policy"),
        "seeds": [int(s) for s in meta.get("seeds", [])],
        "n_episodes": meta.get("n_episodes"),
        "n_rows": meta.get("n_rows"),
        "data_sha256": meta.get("data_sha256"),
        "env_kwargs": meta.get("env_kwargs", {}),
        "layout_version": meta.get("layout", {}).get("version"),
    }


@torch.no_grad()
def _evaluate_rows(
    model: BaseFilter, data: FilterData, rows: np.ndarray, batch: int = EVAL_BATCH
) -> dict[str, float]:
    """Mean LL, ADE and CTP over ``rows``, in eval mode and chunks (restores the mode)."""
    if len(rows) == 0:
        raise ValueError("no rows to evaluate")
    was_training = model.training
    model.eval()
    sums = {"ll": 0.0, "ade": 0.0, "ctp": 0.0}
    try:
        for start in range(0, len(rows), batch):
            chunk = rows[start : start + batch]
            x, y = data.batch(chunk)
            for key, value in evaluate_mixture(model(x), y).items():
                sums[key] += value * len(chunk)  # chunk means -> exact overall mean
    finally:
        model.train(was_training)
    return {key: value / len(rows) for key, value in sums.items()}


def evaluate_filter(
    model: BaseFilter, dataset: Dataset | str | Path, batch: int = EVAL_BATCH, by_evader: bool = False
) -> dict:
    """LL, ADE and CTP of ``model`` on every row of ``dataset`` (the paper's Tables 1 and 2).

    A dataset of several evaders holds one-evader rows per evader, so a one-evader filter is
    scored on each evader's rows alike (the one-evader filter applied per evader).

    :param model: a filter (its mode is restored afterwards).
    :param dataset: a loaded dataset or its folder.
    :param batch: rows per forward pass.
    :param by_evader: also the metrics of each evader's rows alone.
    :return: ``{"ll", "ade", "ctp", "n_rows"}``, and with ``by_evader``
        ``"per_evader"``: one ``{"evader", "ll", "ade", "ctp", "n_rows"}`` per evader of
        the game (one for a one-evader dataset), in evader order.
    :raises ValueError: the dataset was recorded with another observation layout.
    """
    dataset = _as_dataset(dataset)
    if dataset.layout != model.layout:
        raise ValueError(
            f"the dataset's observation layout {dataset.layout!r} differs from the filter's {model.layout!r}"
        )
    data = FilterData(dataset, model.input_kind, getattr(model, "window", 1))
    metrics: dict[str, Any] = _evaluate_rows(model, data, np.arange(len(data)), batch)
    metrics["n_rows"] = len(data)
    if by_evader:
        evader = dataset.evader
        metrics["per_evader"] = []
        for e in range(dataset.n_evaders):
            rows = np.flatnonzero(evader == e)
            part = (
                _evaluate_rows(model, data, rows, batch)
                if len(rows)
                else dict.fromkeys(("ll", "ade", "ctp"), math.nan)
            )
            metrics["per_evader"].append({"evader": e, **part, "n_rows": len(rows)})
    return metrics


def next_run_dir(log_dir: str | Path, name: str) -> Path:
    """``<log_dir>/<name>_<n>`` with ``n`` one more than the largest existing (SB3's rule)."""
    log_dir = Path(log_dir)
    pattern = re.compile(rf"{re.escape(name)}_(\d+)")
    ids = [int(m.group(1)) for p in log_dir.glob(f"{name}_*") if (m := pattern.fullmatch(p.name))]
    return log_dir / f"{name}_{max(ids, default=0) + 1}"


def _weights_finite(model: torch.nn.Module) -> bool:
    return all(torch.isfinite(v).all() for v in model.state_dict().values() if v.is_floating_point())


def fit_filter(
    arch: str,
    train_dataset: Dataset | str | Path,
    out_path: str | Path,
    hparams: dict[str, Any] | None = None,
    *,
    epochs: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    patience: int | None,
    val_fraction: float,
    seed: int = 0,
    tensorboard_log: str | Path | None = None,
    progress: bool = True,
    max_rows: int | None = None,
    eval_batch: int = EVAL_BATCH,
    num_threads: int | None = None,
    command: str | None = None,
) -> FitResult:
    """Train a filter, keeping the best checkpoint by validation NLL.

    :param arch: a registered architecture (``sb3_pmc.filters.FILTERS``).
    :param train_dataset: the training dataset (or its folder); the validation episodes are
        taken from it.
    :param out_path: where the best checkpoint is written (atomically, at each improvement,
        marked ``fit_complete = False``; once more at the end, marked ``True``). An existing
        file is replaced at the first validated epoch (the command line refuses to without
        ``--overwrite``).
    :param hparams: constructor arguments of the architecture (``hidden``...).
    :param epochs: maximum number of epochs.
    :param batch_size: rows per Adam step.
    :param lr: Adam learning rate.
    :param weight_decay: Adam weight decay.
    :param patience: stop after this many epochs without a better validation NLL
        (``None``: never stop early).
    :param val_fraction: fraction of the episodes held out for validation.
    :param seed: seeds the weights, the split, the subsampling and the shuffling.
    :param tensorboard_log: write TensorBoard scalars under ``<tensorboard_log>/<arch>_<n>``.
    :param progress: show tqdm progress bars.
    :param max_rows: use at most this many (randomly chosen) training rows, for quick runs.
    :param eval_batch: rows per validation forward pass.
    :param num_threads: torch intra-op threads while fitting (restored afterwards); ``None``
        leaves torch's setting. One thread is fastest for the small detection filters:
        their ops are too small to split, and a busy machine stalls the thread barriers.
    :param command: provenance command recorded in the checkpoint (default: this process's).
    :raises ValueError: bad arguments, or a dataset with fewer than two episodes.
    """
    if num_threads is not None and num_threads < 1:
        raise ValueError(f"num_threads must be >= 1, got {num_threads}")
    previous_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    # Weight decay drives unused weights into the denormal range, where CPU arithmetic is
    # 10-50x slower: flush them to zero while fitting.
    previous_flush = torch.set_flush_denormal(True)
    try:
        return _fit(
            arch,
            train_dataset,
            out_path,
            hparams,
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            weight_decay=weight_decay,
            patience=patience,
            val_fraction=val_fraction,
            seed=seed,
            tensorboard_log=tensorboard_log,
            progress=progress,
            max_rows=max_rows,
            eval_batch=eval_batch,
            command=command,
        )
    finally:
        torch.set_num_threads(previous_threads)
        if not previous_flush:
            torch.set_flush_denormal(False)


@dataclass
class _FitState:
    """What the epoch loop carries from one epoch to the next (the best one so far)."""

    history: list[dict[str, float]] = field(default_factory=list)
    best_epoch: int = 0
    best_val_nll: float = math.inf
    since_best: int = 0
    saved: Path | None = None
    best_state: dict[str, torch.Tensor] | None = None
    stopped_reason: str | None = None
    epochs_run: int = 0


@dataclass
class _FitRun:
    """The set-up of one fit: the model, its rows, its optimiser and what its checkpoints say."""

    arch: str
    model: BaseFilter
    data: FilterData
    train_rows: np.ndarray
    val_rows: np.ndarray
    rng: np.random.Generator
    optimizer: torch.optim.Optimizer
    out_path: Path
    dataset_meta: dict[str, Any]
    training_meta: dict[str, Any]


def _fit(
    arch,
    train_dataset,
    out_path,
    hparams,
    *,
    epochs,
    batch_size,
    lr,
    weight_decay,
    patience,
    val_fraction,
    seed,
    tensorboard_log,
    progress,
    max_rows,
    eval_batch,
    command,
) -> FitResult:
    """The body of :func:`fit_filter`, same arguments (run with the thread count set)."""
    _check_fit_args(epochs, batch_size, lr, weight_decay, patience, val_fraction, max_rows, eval_batch)
    run = _set_up_fit(
        arch,
        _as_dataset(train_dataset),
        Path(out_path),
        dict(hparams or {}),
        batch_size=batch_size,
        lr=lr,
        weight_decay=weight_decay,
        val_fraction=val_fraction,
        seed=seed,
        max_rows=max_rows,
        epochs=epochs,
        patience=patience,
        command=command,
    )
    writer, run_dir = _open_writer(tensorboard_log, arch)
    state = _FitState()
    t_start = time.perf_counter()
    epoch_bar = tqdm(range(1, epochs + 1), desc=f"fit {arch}", unit="epoch", disable=not progress)
    try:
        for epoch in epoch_bar:
            state.epochs_run = epoch
            if not _run_epoch(run, state, epoch, batch_size, eval_batch, writer, progress):
                break
            epoch_bar.set_postfix(
                train_nll=f"{state.history[-1]['train_nll']:.3f}",
                val_nll=f"{state.history[-1]['val_nll']:.3f}",
                best=state.best_epoch,
            )
            if patience is not None and state.since_best >= patience and epoch < epochs:
                state.stopped_reason = (
                    f"no validation NLL improvement for {patience} epochs (best epoch {state.best_epoch})"
                )
                break
    finally:
        epoch_bar.close()
        if writer is not None:
            writer.close()
    stop_reason = _finish_fit(run, state)
    return FitResult(
        best_epoch=state.best_epoch,
        best_val_nll=state.best_val_nll,
        epochs_run=state.epochs_run,
        stopped_early=state.stopped_reason is not None,
        history=state.history,
        path=state.saved,
        stopped_reason=state.stopped_reason,
        tensorboard_dir=run_dir,
        n_train_rows=len(run.train_rows),
        n_val_rows=len(run.val_rows),
        seconds=time.perf_counter() - t_start,
        model=run.model if state.best_state is not None else None,
        stop_reason=stop_reason,
    )


def _set_up_fit(
    arch: str,
    dataset: Dataset,
    out_path: Path,
    hparams: dict[str, Any],
    *,
    batch_size: int,
    lr: float,
    weight_decay: float,
    val_fraction: float,
    seed: int,
    max_rows: int | None,
    epochs: int,
    patience: int | None,
    command: str | None,
) -> _FitRun:
    """Seed, make the model, split the rows by episode, subsample, and write the metadata."""
    import sb3_pmc.filters as filters  # the package registers every architecture

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = filters.make_filter(arch, dataset.layout, **hparams)
    data = FilterData(dataset, model.input_kind, getattr(model, "window", 1))
    train_rows, val_rows = data.split_by_episode(val_fraction, seed)
    if len(val_rows) == 0 or len(train_rows) == 0:
        raise ValueError(
            f"the dataset has {len(dataset.episodes)} episode(s); a validation split by episode needs at least 2"
        )
    if max_rows is not None and max_rows < len(train_rows):
        train_rows = np.sort(rng.choice(train_rows, size=max_rows, replace=False))
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)

    if out_path.exists():
        logger.info("%s exists; it is replaced at the first validated epoch", out_path)
    dataset_meta = dataset_summary(dataset)
    training_meta: dict[str, Any] = {
        "arch": arch,
        "hparams": dict(model.hparams),
        "epochs": epochs,
        "batch_size": batch_size,
        "lr": float(lr),
        "weight_decay": float(weight_decay),
        "patience": patience,
        "val_fraction": float(val_fraction),
        "seed": seed,
        "max_rows": max_rows,
        "n_train_rows": len(train_rows),
        "n_val_rows": len(val_rows),
        "val_episodes": [int(e) for e in np.unique(data.episode[val_rows])],
        "provenance": provenance(command),
    }
    return _FitRun(
        arch, model, data, train_rows, val_rows, rng, optimizer, out_path, dataset_meta, training_meta
    )


def _open_writer(tensorboard_log: str | Path | None, arch: str) -> tuple[Any, Path | None]:
    """A TensorBoard writer on ``<tensorboard_log>/<arch>_<n>`` and its folder, or ``(None, None)``."""
    if tensorboard_log is None:
        return None, None
    from torch.utils.tensorboard import SummaryWriter  # imported lazily: it is slow to import

    run_dir = next_run_dir(tensorboard_log, arch)
    return SummaryWriter(log_dir=str(run_dir)), run_dir


def _run_epoch(
    run: _FitRun,
    state: _FitState,
    epoch: int,
    batch_size: int,
    eval_batch: int,
    writer: Any,
    progress: bool,
) -> bool:
    """Train one epoch, validate, log and keep the model if it is the best; ``False``: stop (NaN)."""
    t_epoch = time.perf_counter()
    sums = _train_epoch(run, state, epoch, batch_size, progress)
    if state.stopped_reason:
        return False
    record = _validate(run, epoch, sums, eval_batch, t_epoch)
    state.history.append(record)
    _log_epoch(writer, record, epoch)
    if not math.isfinite(record["val_nll"]) or not _weights_finite(run.model):
        state.stopped_reason = f"non-finite validation nll or weights at epoch {epoch}"
        return False
    _keep_if_best(run, state, record, epoch)
    return True


def _train_epoch(
    run: _FitRun, state: _FitState, epoch: int, batch_size: int, progress: bool
) -> tuple[float, float]:
    """One pass over the shuffled training rows; sets ``state.stopped_reason`` on a NaN loss."""
    model, data = run.model, run.data
    n_batches = math.ceil(len(run.train_rows) / batch_size)
    model.train()
    order = run.rng.permutation(run.train_rows)
    loss_sum = nll_sum = 0.0
    batch_bar = tqdm(
        total=n_batches,
        desc=f"epoch {epoch}",
        unit="batch",
        leave=False,
        mininterval=0.5,
        disable=not progress,
    )
    for b in range(n_batches):
        rows = order[b * batch_size : (b + 1) * batch_size]
        x, y = data.batch(rows)
        loss, nll = model.training_loss(x, y)
        loss_value, nll_value = loss.detach().item(), nll.detach().item()
        if not (math.isfinite(loss_value) and math.isfinite(nll_value)):
            # stop before the step: the weights in memory and on disk stay finite
            state.stopped_reason = f"nan loss at epoch {epoch} batch {b + 1}"
            break
        run.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        run.optimizer.step()
        loss_sum += loss_value * len(rows)
        nll_sum += nll_value * len(rows)
        batch_bar.update(1)
        if b % 20 == 0 or b == n_batches - 1:
            batch_bar.set_postfix(loss=f"{loss_value:.3f}")
    batch_bar.close()
    return loss_sum, nll_sum


def _validate(
    run: _FitRun, epoch: int, sums: tuple[float, float], eval_batch: int, t_epoch: float
) -> dict[str, float]:
    """The epoch's history record: mean training loss / NLL, the validation metrics, its time."""
    val = _evaluate_rows(run.model, run.data, run.val_rows, eval_batch)
    n_train = len(run.train_rows)
    return {
        "epoch": epoch,
        "train_loss": sums[0] / n_train,
        "train_nll": sums[1] / n_train,
        "val_nll": -val["ll"],
        "val_ll": val["ll"],
        "val_ade": val["ade"],
        "val_ctp": val["ctp"],
        "seconds": time.perf_counter() - t_epoch,
    }


def _log_epoch(writer: Any, record: dict[str, float], epoch: int) -> None:
    """The epoch's scalars in TensorBoard (nothing without a writer)."""
    if writer is None:
        return
    for tag, key in (
        ("train/loss", "train_loss"),
        ("train/nll", "train_nll"),
        ("val/nll", "val_nll"),
        ("val/ll", "val_ll"),
        ("val/ade", "val_ade"),
        ("val/ctp", "val_ctp"),
    ):
        writer.add_scalar(tag, record[key], epoch)
    writer.flush()


def _keep_if_best(run: _FitRun, state: _FitState, record: dict[str, float], epoch: int) -> None:
    """Save the checkpoint (``fit_complete=False``) and a copy of the weights if the NLL improved."""
    if record["val_nll"] >= state.best_val_nll:
        state.since_best += 1
        return
    state.best_epoch, state.best_val_nll, state.since_best = epoch, record["val_nll"], 0
    run.training_meta.update(
        best_epoch=state.best_epoch,
        best_val_nll=state.best_val_nll,
        best_val={k: record[k] for k in ("val_ll", "val_ade", "val_ctp")},
        history=[dict(h) for h in state.history],
        # rewritten True at the end: a file left by a killed fit says it
        fit_complete=False,
    )
    run.model.save(run.out_path, dataset=run.dataset_meta, training=run.training_meta)
    state.saved = run.out_path
    state.best_state = {k: v.detach().clone() for k, v in run.model.state_dict().items()}


def _finish_fit(run: _FitRun, state: _FitState) -> str:
    """Warn on a NaN stop, restore the best weights and save them marked finished; the stop reason."""
    stopped_reason = state.stopped_reason
    nan_stopped = bool(stopped_reason and stopped_reason.startswith(("nan", "non-finite")))
    stop_reason = "nan_stopped" if nan_stopped else "early_stopped" if stopped_reason else "all_epochs"
    if nan_stopped:
        if state.saved:
            kept = f"kept the checkpoint of epoch {state.best_epoch} at {state.saved}"
        else:
            stale = f" ({run.out_path} is from an earlier run)" if run.out_path.exists() else ""
            kept = "no checkpoint written" + stale
        logger.warning("%s: training stopped: %s; %s", run.arch, stopped_reason, kept)
    if state.best_state is not None:
        run.model.load_state_dict(state.best_state)  # hand back the checkpoint's model, not the last one
        run.model.eval()
        # the fit ended (not killed): the same weights again, now marked finished
        run.training_meta.update(
            fit_complete=True,
            stop_reason=stop_reason,
            stopped_reason=stopped_reason,
            epochs_run=state.epochs_run,
        )
        run.model.save(run.out_path, dataset=run.dataset_meta, training=run.training_meta)
    return stop_reason


def _check_fit_args(epochs, batch_size, lr, weight_decay, patience, val_fraction, max_rows, eval_batch):
    checks = {
        "epochs": epochs >= 1,
        "batch_size": batch_size >= 1,
        "lr": lr >= 0,
        "weight_decay": weight_decay >= 0,
        "patience": patience is None or patience >= 1,
        "val_fraction": 0 < val_fraction < 1,
        "max_rows": max_rows is None or max_rows >= 1,
        "eval_batch": eval_batch >= 1,
    }
    bad = [name for name, ok in checks.items() if not ok]
    if bad:
        values = {"epochs": epochs, "batch_size": batch_size, "lr": lr, "weight_decay": weight_decay}
        values.update(patience=patience, val_fraction=val_fraction, max_rows=max_rows, eval_batch=eval_batch)
        raise ValueError("bad fit arguments: " + ", ".join(f"{n}={values[n]!r}" for n in bad))


# -- configuration -----------------------------------------------------------------------

#: every key of a model block: its check (:mod:`sb3_pmc.common.schema`, the rules of the training
#: config too) and its value when the block leaves it out
CONFIG_KEYS: dict[str, Param] = {
    "hparams": Param(schema.mapping, {}, "constructor arguments of the architecture"),
    "epochs": Param(schema.integer(1), 200, "maximum number of epochs"),
    "batch_size": Param(schema.integer(1), 128, "rows per Adam step"),
    "lr": Param(schema.real(0.0), 1e-3, "Adam learning rate"),
    "weight_decay": Param(schema.real(0.0), 1e-4, "Adam weight decay"),
    "patience": Param(schema.integer(1), 20, "epochs without a better validation NLL before stopping"),
    "val_fraction": Param(
        schema.real(0.0, 1.0, lo_open=True, hi_open=True), 0.1, "share of the episodes held out"
    ),
}


def _checked(where: str, key: str, value: Any, check: schema.Checker) -> Any:
    """``check(value, key)``, its error prefixed with ``where`` (the file and block, or the override)."""
    try:
        return check(value, key)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None


def _check_key(where: str, key: Any, allowed: Mapping[str, Any]) -> None:
    """Refuse ``key`` outside ``allowed``, naming the closest allowed one (the schema's rule)."""
    try:
        schema.check_keys({key: None}, allowed, "")
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None


def _hparam_spec(model: str) -> tuple[dict[str, inspect.Parameter], bool]:
    """The constructor arguments of ``model`` after ``layout``; and whether it takes ``**kwargs``."""
    params = list(inspect.signature(FILTERS[model].__init__).parameters.values())[2:]  # self, layout
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
    named = {
        p.name: p
        for p in params
        if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    }
    return named, var_kw


def _check_hparams(
    where: str, model: str, hparams: dict[str, Any], sources: dict[str, str] | None = None
) -> dict[str, Any]:
    """``hparams`` checked against ``model``'s constructor; ``sources`` says where a key came from."""
    named, var_kw = _hparam_spec(model)
    out = {}
    for key, value in hparams.items():
        name = f"hparams.{key}"
        at = (sources or {}).get(key, where)
        if key not in named:
            if var_kw:
                out[key] = value
                continue
            close = difflib.get_close_matches(key, sorted(named), n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"{at}: unknown key {name!r}{hint} for filter {model!r}; known: {sorted(named)}")
        # the default's type is the argument's type (int, float, bool, str); others pass as is
        check = schema.checker_for_default(named[key].default)
        out[key] = _checked(at, name, value, check) if check is not None else value
        choices = FILTERS[model].hparam_choices.get(key)
        if choices is not None and out[key] not in choices:
            raise ValueError(
                f"{at}: {name!r} of filter {model!r} must be one of {list(choices)}, got {out[key]!r}"
            )
    missing = [n for n, p in named.items() if p.default is inspect.Parameter.empty and n not in out]
    if missing:
        raise ValueError(f"{where}: filter {model!r} needs hparams {missing}")
    return out


def _apply_override(config: dict[str, Any], key: str, value: Any, where: str) -> None:
    head, dot, rest = key.partition(".")
    if head not in CONFIG_KEYS:
        _check_key(where, key, CONFIG_KEYS)
    if dot:
        if head != "hparams" or "." in rest or not rest:
            raise ValueError(f"{where}: {key!r} is not a valid dotted key (only hparams.<name> nests)")
        config[head] = {**config[head], rest: value}
    elif head == "hparams" and isinstance(value, dict):
        config[head] = {**config[head], **value}  # merge, as the dotted form does
    else:
        config[head] = value


def load_filter_config(
    path: str | Path, model: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One model's block of a zoo-style filter config, with overrides, checked.

    A file maps model names to blocks::

        pmc:
          hparams: {hidden: 16}
          epochs: 200
          batch_size: 128
          lr: !!float 1e-3
          weight_decay: !!float 1e-4
          patience: 20
          val_fraction: 0.1

    Keys a block leaves out take the defaults of :data:`CONFIG_KEYS`.

    :param path: the YAML file (read with ``yaml.safe_load``).
    :param model: the block, a registered architecture.
    :param overrides: ``{"lr": 5e-4, "hparams.hidden": 24}``, as from
        :func:`sb3_pmc.common.cli.parse_kwargs`; dotted keys reach into ``hparams``.
    :return: every key of :data:`CONFIG_KEYS`, typed (``hparams`` checked against the
        architecture's constructor).
    :raises FileNotFoundError: no such file.
    :raises ValueError: unreadable YAML, an unknown model, key or hparam, a wrong type or an
        out-of-range value; the message names the key and the file.
    """
    import sb3_pmc.filters  # noqa: F401  (registers every architecture)

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"filter config {path} not found")
    try:
        blocks = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not readable YAML: {err}") from None
    if not isinstance(blocks, dict):
        raise ValueError(f"{path}: expected a mapping of model name to settings, got {type(blocks).__name__}")
    if model not in blocks:
        raise ValueError(f"{path}: unknown model {model!r}; the file has {sorted(map(str, blocks))}")
    if model not in FILTERS:
        raise ValueError(f"{path}: model {model!r} is not a registered filter; registered: {sorted(FILTERS)}")
    block = blocks[model]
    where = f"{path} [{model}]"
    if not isinstance(block, dict):
        raise ValueError(f"{where}: expected a mapping of settings, got {type(block).__name__}")

    config = {
        key: (dict(param.default) if isinstance(param.default, dict) else param.default)
        for key, param in CONFIG_KEYS.items()
    }
    for key, value in block.items():
        _check_key(where, key, CONFIG_KEYS)
        if key == "hparams":  # checked here: overrides merge into it
            value = _checked(where, key, value, schema.mapping)
        config[key] = value
    source = dict.fromkeys(CONFIG_KEYS, where)  # where each value came from, for the errors
    hsource: dict[str, str] = {}
    for key, value in (overrides or {}).items():
        key = str(key)
        head, _, rest = key.partition(".")
        origin = f"override {key!r} (config {path}, model {model!r})"
        _apply_override(config, key, value, origin)
        if rest:
            hsource[rest] = origin
        elif head == "hparams" and isinstance(value, dict):
            hsource.update(dict.fromkeys(map(str, value), origin))
        else:
            source[head] = origin

    for key, param in CONFIG_KEYS.items():
        config[key] = _checked(source[key], key, config[key], param.check)
    config["hparams"] = _check_hparams(where, model, config["hparams"], hsource)
    return config
