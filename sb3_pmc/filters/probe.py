"""What a fit does, in a few hundred numbers: the behaviour that keys the filter-fit records.

A filter-fit record (:mod:`sb3_pmc.paper.filter_fits`) is reused while nothing its result
depends on changed: the data, the resolved config, the seed, and the code that fits and
scores. The code part is not the code's text (a refactor that leaves every output the same
would refit everything, hours) but what it does: :func:`probe_outputs` fits the job's
architecture with its hyperparameters, learning rate and weight decay at its seed for two
short epochs on a fixed probe of its own training data (:func:`probe_dataset`), saves and
reloads the checkpoint, and returns:

- the fit's history (training loss and NLL, validation NLL / LL / ADE / CTP per epoch),
  best epoch, epochs run, why it stopped and the row counts;
- the reloaded filter's mixture (log-weights, means, sigmas) on every probe row, its LL and
  ADE per row and the mean LL / ADE / CTP;
- its training loss and NLL on the probe rows and their gradient for every parameter.

So the model's construction and initialisation, its forward pass, the loss, the optimiser
step, the epoch loop's order of batches and validation, the checkpoint's save and load and
the metrics all count; comments, names and the order of independent statements do not.
It takes a fraction of a second on one CPU thread and is deterministic there.

**Rounding.** Another CPU kind rounds the same code differently in the last bits (this
workplace has machines with and without AVX-512, and torch's kernels differ between them).
So a record holds :func:`behaviour_summary`, a few numbers per output (its length and random
projections), and :func:`behaviour_match` accepts another machine's summary when no output
differs by more than :data:`BEHAVIOUR_RTOL` relative: rounding moves them by under 5e-6, a
change of what the code computes by 1e-3 and more. :func:`behaviour_fingerprint` is the
exact hash of the outputs that keyed the records of format ``behaviour-1`` (it is equal only
on a machine that rounds as the one that wrote them); it is kept to move those records on
(:func:`sb3_pmc.paper.filter_fit_keys.migrate_keys`).

:func:`probe_outputs` imports what it uses inside its body and uses only APIs that older
revisions have too (``make_filter``, ``fit_filter``, ``load_filter``, ``evaluate_mixture``),
so it can run against another revision's code to check that the code a record was fitted
with behaves as today's (:mod:`sb3_pmc.paper.filter_fit_keys`).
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


def probe_outputs(arch: str, config: dict[str, Any], seed: int, probe: Dataset) -> list[tuple[str, Any]]:
    """What fitting ``arch`` with ``config`` at ``seed`` does on ``probe``, in order: ``(name,
    values)`` pairs, values a string or numbers (the module docstring lists them).
    Self-contained (imports inside), so that its source runs against another revision's code.

    :param arch: the registered architecture.
    :param config: the resolved fit config (``hparams``, ``lr``, ``weight_decay``; its
        schedule is replaced by the probe's: 2 epochs, batches of 32, patience 1, a quarter
        of the episodes for validation).
    :param seed: the fitting seed.
    :param probe: the probe rows (:func:`probe_dataset`).
    """
    import tempfile
    from pathlib import Path

    import numpy as np
    import torch

    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.fit import fit_filter
    from sb3_pmc.filters.metrics import ade, evaluate_mixture
    from sb3_pmc.filters.mixture import log_likelihood
    from sb3_pmc.filters.training_data import FilterData

    out: list[tuple[str, Any]] = []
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
            out.append(("history", [[h[k] for k in keys] for h in fit.history]))
            out.append(("epochs", [fit.best_epoch, fit.epochs_run, fit.n_train_rows, fit.n_val_rows]))
            out.append(("stop", str(fit.stopped_reason)))
            model = load_filter(Path(tmp) / "probe.pt")
        torch.set_num_threads(1)
        data = FilterData(probe, model.input_kind, getattr(model, "window", 1))
        x, y = data.batch(np.arange(len(data)))
        model.eval()
        with torch.no_grad():
            mixture = model(x)
            for name, value in zip(("log_weights", "means", "sigmas"), mixture, strict=True):
                out.append((name, value.numpy()))
            out.append(("ll", log_likelihood(mixture, y).numpy()))
            out.append(("ade", ade(mixture, y).numpy()))
            out.append(("metrics", [evaluate_mixture(mixture, y)[k] for k in ("ll", "ade", "ctp")]))
        model.train()
        torch.manual_seed(seed)  # a VRNN samples in training mode
        loss, nll = model.training_loss(x, y)
        model.zero_grad()
        loss.backward()
        out.append(("loss", [loss.item(), nll.item()]))
        for name, param in model.named_parameters():
            out.append((f"grad {name}", np.zeros(0) if param.grad is None else param.grad.numpy().copy()))
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(flush)
    return out


def outputs_hash(outputs: list[tuple[str, Any]]) -> str:
    """The hex sha256 of :func:`probe_outputs`'s outputs as float32 bytes (the key format
    ``behaviour-1``'s code part). Self-contained, so that its source runs against another
    revision's code.

    :param outputs: :func:`probe_outputs`.
    """
    import hashlib

    import numpy as np

    digest = hashlib.sha256()
    for name, values in outputs:
        digest.update(name.encode() + b"\0")
        if isinstance(values, str):
            digest.update(values.encode() + b"\0")
        else:
            digest.update(np.asarray(values, dtype=np.float32).tobytes() + b"\0")
    return digest.hexdigest()


def behaviour_fingerprint(arch: str, config: dict[str, Any], seed: int, probe: Dataset) -> str:
    """:func:`outputs_hash` of :func:`probe_outputs`: the key format ``behaviour-1``'s code
    part, exact, so another CPU kind that rounds differently gives another one (kept to read
    records of that format: :mod:`sb3_pmc.paper.filter_fit_keys`). Its source runs with those
    two functions' against another revision's code.

    :param arch: the registered architecture.
    :param config: the resolved fit config.
    :param seed: the fitting seed.
    :param probe: the probe rows (:func:`probe_dataset`).
    """
    return outputs_hash(probe_outputs(arch, config, seed, probe))


#: what a behaviour summary holds (:func:`behaviour_summary`)
SUMMARY_FORMAT = "probe-summary-1"
#: outputs compared exactly (counts and words); every other one to :data:`BEHAVIOUR_RTOL`
EXACT_OUTPUTS = ("epochs", "stop")
#: random projections kept of each output
PROJECTIONS = 8
#: the largest relative difference of an output (``|a - b| / max(|a|, |b|)``, estimated from
#: its projections) that is still the same behaviour. Rounding differences measured here stay
#: below 5e-6 (the probe's inputs moved by one float32 ulp); a change of the filters' maths
#: by 0.1% (the Gaussians' density) moves some output by 1e-3 or more for every architecture
BEHAVIOUR_RTOL = 1e-4


def _projection(n: int) -> np.ndarray:
    """A fixed ``(PROJECTIONS, n)`` Gaussian matrix, scaled so that it keeps lengths on average."""
    return np.random.default_rng(n).standard_normal((PROJECTIONS, n)) / np.sqrt(PROJECTIONS)


def behaviour_summary(outputs: list[tuple[str, Any]]) -> dict[str, Any]:
    """What :func:`behaviour_match` needs of :func:`probe_outputs`, small enough for a
    record: the exact outputs as they are; of each other one its size, how many of its
    values are not finite, its length and :data:`PROJECTIONS` random projections (the
    non-finite values counted, then taken as 0).

    :param outputs: :func:`probe_outputs`.
    """
    exact: dict[str, Any] = {}
    numeric: dict[str, dict[str, Any]] = {}
    for name, values in outputs:
        if name in EXACT_OUTPUTS or isinstance(values, str):
            exact[name] = values if isinstance(values, str) else [int(v) for v in np.ravel(values)]
            continue
        v = np.asarray(values, dtype=np.float64).ravel()
        finite = np.isfinite(v)
        v = np.where(finite, v, 0.0)
        numeric[name] = {
            "n": int(v.size),
            "not_finite": int((~finite).sum()),
            "norm": float(f"{np.linalg.norm(v):.9g}"),
            "proj": [float(f"{p:.9g}") for p in (_projection(v.size) @ v if v.size else [])],
        }
    return {"format": SUMMARY_FORMAT, "exact": exact, "numeric": numeric}


def behaviour_difference(a: dict[str, Any], b: dict[str, Any]) -> float:
    """The largest relative difference between two summaries' outputs (``inf``: they differ
    in format, in an exact output, in an output's size or count of non-finite values, or in
    which outputs they hold).

    :param a: a :func:`behaviour_summary`.
    :param b: another.
    """
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return float("inf")
    if a.get("format") != SUMMARY_FORMAT or b.get("format") != SUMMARY_FORMAT or a["exact"] != b["exact"]:
        return float("inf")
    if a["numeric"].keys() != b["numeric"].keys():
        return float("inf")
    worst = 0.0
    for name, x in a["numeric"].items():
        y = b["numeric"][name]
        if (x["n"], x["not_finite"]) != (y["n"], y["not_finite"]):
            return float("inf")
        scale = max(x["norm"], y["norm"])
        if scale == 0.0:
            continue
        gap = np.linalg.norm(np.subtract(x["proj"], y["proj"]))
        worst = max(worst, float(gap) / scale, abs(x["norm"] - y["norm"]) / scale)
    return worst


def behaviour_match(a: dict[str, Any] | None, b: dict[str, Any] | None, rtol: float = BEHAVIOUR_RTOL) -> bool:
    """Whether two summaries are the same behaviour up to rounding (:data:`BEHAVIOUR_RTOL`);
    a missing summary matches nothing.

    :param a: a :func:`behaviour_summary` (or ``None``).
    :param b: another.
    :param rtol: the largest relative difference of an output allowed.
    """
    return a is not None and b is not None and behaviour_difference(a, b) <= rtol
