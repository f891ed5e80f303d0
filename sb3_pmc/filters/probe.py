"""What a fit does, in a few hundred numbers: the behaviour that keys the filter-fit records.

A filter-fit record (:mod:`sb3_pmc.paper.filter_fits`) is reused while nothing its result
depends on changed: the data, the resolved config, the seed, and the code that fits and
scores. The code part is not the code's text (a refactor that leaves every output the same
would refit everything, hours) but what it does: :func:`behaviour_fingerprint` fits the
job's architecture with its hyperparameters, learning rate and weight decay at its seed for
two short epochs on a fixed probe of its own training data (:func:`probe_dataset`), saves
and reloads the checkpoint, and hashes, as float32 bytes:

- the fit's history (training loss and NLL, validation NLL / LL / ADE / CTP per epoch),
  best epoch, epochs run, why it stopped and the row counts;
- the reloaded filter's mixture (log-weights, means, sigmas) on every probe row, its LL and
  ADE per row and the mean LL / ADE / CTP;
- its training loss and NLL on the probe rows and their gradient for every parameter.

So the model's construction and initialisation, its forward pass, the loss, the optimiser
step, the epoch loop's order of batches and validation, the checkpoint's save and load and
the metrics all count; comments, names and the order of independent statements do not.
It takes a fraction of a second on one CPU thread and is deterministic there (another CPU
or torch build may round differently: then the fingerprint, and the key, differ).

:func:`behaviour_fingerprint` imports what it uses inside its body and uses only APIs that
older revisions have too (``make_filter``, ``fit_filter``, ``load_filter``,
``evaluate_mixture``), so it can run against another revision's code to check that the
code a record was fitted with behaves as today's (:mod:`sb3_pmc.paper.filter_fit_keys`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_pmc.data.dataset import Dataset

#: the probe: this many episodes of the training data (the first ones), their first steps
PROBE_EPISODES = 4
PROBE_STEPS = 32


def probe_dataset(dataset: Dataset, episodes: int = PROBE_EPISODES, steps: int = PROBE_STEPS) -> Dataset:
    """The first ``steps`` rows of each of the first ``episodes`` episodes of ``dataset``.

    :param dataset: the job's training dataset.
    :param episodes: episodes kept (all when it has fewer).
    :param steps: steps kept of each.
    :raises ValueError: fewer than two episodes (the probe fit validates on one of them).
    """
    kept = dataset.episodes[:episodes]
    if len(kept) < 2:
        raise ValueError(f"a probe needs at least 2 episodes; the dataset has {len(kept)}")
    mask = np.isin(dataset["episode"], kept) & (np.asarray(dataset["t"]) < steps)
    return Dataset({name: np.asarray(a)[mask] for name, a in dataset.arrays.items()}, dict(dataset.metadata))


def behaviour_fingerprint(arch: str, config: dict[str, Any], seed: int, probe: Dataset) -> str:
    """The hex sha256 of what fitting ``arch`` with ``config`` at ``seed`` does on ``probe``
    (the module docstring lists what it covers). Self-contained (imports inside), so that
    its source runs against another revision's code too.

    :param arch: the registered architecture.
    :param config: the resolved fit config (``hparams``, ``lr``, ``weight_decay``; its
        schedule is replaced by the probe's: 2 epochs, batches of 32, patience 1, a quarter
        of the episodes for validation).
    :param seed: the fitting seed.
    :param probe: the probe rows (:func:`probe_dataset`).
    """
    import hashlib
    import tempfile
    from pathlib import Path

    import numpy as np
    import torch

    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.fit import fit_filter
    from sb3_pmc.filters.metrics import ade, evaluate_mixture
    from sb3_pmc.filters.mixture import log_likelihood
    from sb3_pmc.filters.training_data import FilterData

    digest = hashlib.sha256()

    def add(name: str, values: Any) -> None:
        digest.update(name.encode() + b"\0")
        if isinstance(values, str):
            digest.update(values.encode() + b"\0")
        else:
            digest.update(np.asarray(values, dtype=np.float32).tobytes() + b"\0")

    threads = torch.get_num_threads()
    flush = torch.set_flush_denormal(True)  # as the fits run: a denormal weight computes as 0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            fit = fit_filter(
                arch, probe, Path(tmp) / "probe.pt", config["hparams"],
                epochs=2, batch_size=32, lr=config["lr"], weight_decay=config["weight_decay"],
                patience=1, val_fraction=0.25, seed=seed, progress=False, num_threads=1, command="probe",
            )  # fmt: skip
            keys = ("train_loss", "train_nll", "val_nll", "val_ll", "val_ade", "val_ctp")
            add("history", [[h[k] for k in keys] for h in fit.history])
            add("epochs", [fit.best_epoch, fit.epochs_run, fit.n_train_rows, fit.n_val_rows])
            add("stop", str(fit.stopped_reason))
            model = load_filter(Path(tmp) / "probe.pt")
        torch.set_num_threads(1)
        data = FilterData(probe, model.input_kind, getattr(model, "window", 1))
        x, y = data.batch(np.arange(len(data)))
        model.eval()
        with torch.no_grad():
            mixture = model(x)
            for name, value in zip(("log_weights", "means", "sigmas"), mixture, strict=True):
                add(name, value.numpy())
            add("ll", log_likelihood(mixture, y).numpy())
            add("ade", ade(mixture, y).numpy())
            add("metrics", [evaluate_mixture(mixture, y)[k] for k in ("ll", "ade", "ctp")])
        model.train()
        torch.manual_seed(seed)  # a VRNN samples in training mode
        loss, nll = model.training_loss(x, y)
        model.zero_grad()
        loss.backward()
        add("loss", [loss.item(), nll.item()])
        for name, param in model.named_parameters():
            add(f"grad {name}", np.zeros(0) if param.grad is None else param.grad.numpy())
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(flush)
    return digest.hexdigest()
