"""Why a filter loses the evader after a long gap since the last detection:
``python -m sb3_pmc.filter_gaps``.

For each fitted filter (``--filter LABEL=PATH``) on a dataset's test split, per bin of
steps since the team's last detection (:data:`~sb3_pmc.paper.filter_fits.DT_BINS`):

- its LL and ADE (the tables' metrics, split as ``filter_dt_split.md`` splits them);
- where its means are: the truth's distance from the top Gaussian's mean and from the
  weighted mean, beside the distance from the two points PMC's branches start from, the
  last detection's position and the constant-velocity estimate ``x_last + dt v_last``;
- how wide it is: the median weight-averaged sigma, and the LL had every sigma been scaled
  by the best of a few factors (:data:`SIGMA_SCALES`; the factor, chosen on the same rows,
  says how over- or under-confident it is, not a better filter);
- for PMC (the authors' layout or a departure, :mod:`sb3_pmc.filters.pmc`): the LL of its
  prior network's own mixture (what the prior alone says) and each head's mean gate weight on
  the motion branch.

It writes ``<out>/filter_gaps.md`` and ``.json`` with the command, revision and machine.
The command line is :mod:`sb3_pmc.filter_gaps`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_pmc.common.provenance import provenance, write_json, write_text
from sb3_pmc.common.report import markdown_table, provenance_lines

#: the factors the sigmas are scaled by to find the best-calibrated LL of each bin
SIGMA_SCALES: tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0)
#: one table per group of columns, in this order: (title, [(column, key, digits)])
TABLES: tuple[tuple[str, tuple[tuple[str, str, int], ...]], ...] = (
    ("Fit", (("LL", "ll", 3), ("ADE", "ade", 4))),
    (
        "Where the means are: distance of the truth from each point (map units)",
        (
            ("top Gaussian", "err_top", 4),
            ("weighted mean", "err_mean", 4),
            ("last detection", "err_last", 4),
            ("constant velocity", "err_motion", 4),
        ),
    ),
    (
        "How wide: median sigma, and the LL with every sigma scaled by the bin's best factor",
        (("median sigma", "sigma", 4), ("best factor", "best_scale", 2), ("LL at it", "ll_best_scale", 3)),
    ),
    (
        "PMC's branches: the prior's own LL and the gates' weight on the motion branch",
        (
            ("prior LL", "prior_ll", 3),
            ("gate weights", "gate_weights", 2),
            ("gate means", "gate_means", 2),
            ("gate sigmas", "gate_sigmas", 2),
        ),
    ),
)


@torch.no_grad()
def diagnose(model: Any, dataset: Any) -> dict[str, dict[str, float]]:
    """The numbers of the module docstring for one filter on one dataset, per bin.

    :param model: a fitted detections filter (PMC, PMC v1 or FC).
    :param dataset: a loaded dataset (its test split).
    :return: bin label -> {column key: value}; PMC's columns only for PMC.
    :raises ValueError: a sequence filter (it reads windows, not one observation).
    """
    from sb3_pmc.filters.metrics import ade
    from sb3_pmc.filters.mixture import SIGMA_MAX, SIGMA_MIN, Mixture, log_likelihood
    from sb3_pmc.filters.pmc import PMCFilter
    from sb3_pmc.paper.filter_fits import DT_BINS, time_since_detection_steps

    if model.input_kind != "detections":
        raise ValueError(
            f"filter_gaps reads detection filters (PMC, FC), not the {model.arch} sequence filter"
        )
    model.eval()
    x = torch.from_numpy(np.asarray(dataset["detection_fields"], dtype=np.float32))
    y = torch.from_numpy(np.asarray(dataset["evader_position"], dtype=np.float32))
    fields = model.fields.decode(model.fields.of(x))
    mixture = model(x)
    rows = torch.arange(len(y))
    weights = mixture.weights
    top = mixture.means[rows, weights.argmax(dim=-1)]
    mean = (weights[..., None] * mixture.means).sum(dim=1)

    def dist(point: torch.Tensor) -> np.ndarray:
        return torch.linalg.vector_norm(point - y, dim=-1).numpy()

    per_row: dict[str, np.ndarray] = {
        "ll": log_likelihood(mixture, y).numpy(),
        "ade": ade(mixture, y).numpy(),
        "err_top": dist(top),
        "err_mean": dist(mean),
        "err_last": dist(fields["origin"]),
        "err_motion": dist(fields["motion"]),
        "sigma": (weights * mixture.sigmas.prod(dim=-1).sqrt()).sum(dim=-1).numpy(),
    }
    scaled = {
        s: log_likelihood(
            Mixture(mixture.log_weights, mixture.means, (mixture.sigmas * s).clamp(SIGMA_MIN, SIGMA_MAX)), y
        ).numpy()
        for s in SIGMA_SCALES
    }
    if isinstance(model, PMCFilter):
        inputs = model.inputs(x)
        per_row["prior_ll"] = log_likelihood(model.prior(inputs["prior"]), y).numpy()
        for head, w in model.gates(x).items():
            per_row[f"gate_{head}"] = w[:, 1].numpy()  # the motion branch's weight
    dt = time_since_detection_steps(dataset)
    out: dict[str, dict[str, float]] = {}
    for label, lo, hi in DT_BINS:
        mask = (dt >= lo) & (dt <= (hi if hi is not None else np.iinfo(np.int64).max))
        if not mask.any():
            continue
        cell = {"share": float(mask.mean()), "n_rows": int(mask.sum())}
        for key, values in per_row.items():
            cell[key] = float(np.median(values[mask]) if key == "sigma" else values[mask].mean())
        best = max(SIGMA_SCALES, key=lambda s: scaled[s][mask].mean())
        cell["best_scale"], cell["ll_best_scale"] = best, float(scaled[best][mask].mean())
        out[label] = cell
    return out


def run(filters: list[tuple[str, Path]], datasets: list[tuple[str, Path]], out: Path) -> list[Path]:
    """Diagnose every filter on every dataset and write ``filter_gaps.{md,json}`` under ``out``.

    :param filters: ``(label, checkpoint)`` pairs.
    :param datasets: ``(name, test split folder)`` pairs; a filter is diagnosed on the datasets
        whose name its label's ``@<name>`` suffix gives, or on all when it has none.
    :param out: the folder written.
    :return: the files written.
    """
    from sb3_pmc.data.dataset import load_dataset
    from sb3_pmc.filters import load_filter

    torch.set_num_threads(1)
    results: dict[str, dict[str, Any]] = {}
    for name, folder in datasets:
        data = load_dataset(folder)
        results[name] = {}
        for label, path in filters:
            base, _, only = label.partition("@")
            if only and only != name:
                continue
            results[name][base] = {"checkpoint": str(path), "bins": diagnose(load_filter(path), data)}
    prov = provenance()
    out.mkdir(parents=True, exist_ok=True)
    return [
        write_text(out / "filter_gaps.md", markdown(results, prov)),
        write_json(
            out / "filter_gaps.json", {"provenance": prov, "sigma_scales": SIGMA_SCALES, "results": results}
        ),
    ]


def _cell(bins: dict[str, dict[str, float]], label: str, key: str, digits: int) -> str:
    value = bins.get(label, {}).get(key)
    return "–" if value is None else f"{value:.{digits}f}"


def markdown(results: dict[str, dict[str, Any]], prov: dict[str, str]) -> str:
    """The report: per dataset, one table per group of :data:`TABLES`, a row per filter and
    bin."""
    lines = [
        "# Filters after long gaps since the last detection (test split)",
        "",
        *provenance_lines(prov),
        "",
        "Per bin of env steps since the team's last detection. Distances and sigmas in map units "
        "(the map is 1 x 1). `best factor`: the scale of every sigma, of "
        f"{', '.join(f'{s:g}' for s in SIGMA_SCALES)}, with the highest LL on the bin's rows (chosen on "
        "those rows: a calibration check, not a filter). Gate columns: the mean weight on the motion "
        "branch of each head's gate (1: the prior is ignored).",
        "",
    ]
    for name, filters in results.items():
        if not filters:
            continue
        bins = list(next(iter(filters.values()))["bins"])
        shares = ", ".join(f"{b}: {next(iter(filters.values()))['bins'][b]['share']:.0%}" for b in bins)
        lines += [f"## {name} dataset (share of rows per bin: {shares})", ""]
        for title, columns in TABLES:
            keys = [k for _, k, _ in columns]
            shown = {f: r for f, r in filters.items() if any(k in r["bins"][bins[0]] for k in keys)}
            if not shown:
                continue
            header = ["filter", "dt", *(c for c, _, _ in columns)]
            body = [
                [f, b, *(_cell(r["bins"], b, k, d) for _, k, d in columns)]
                for f, r in shown.items()
                for b in bins
            ]
            lines += [f"### {title}", "", *markdown_table(header, body), ""]
    return "\n".join(lines)
