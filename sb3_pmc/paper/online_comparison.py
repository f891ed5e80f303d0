"""A filter that learns during MARL, against the frozen one and none:
``python -m sb3_pmc.online_comparison``.

Reads the learning ablation's runs of the configs in :data:`ROWS` (PMC(Heu) frozen, the
paper's setting; PMC(Heu) refined online, as the authors do and with rehearsal, smaller
learning rates and acceptance; a PMC learned online from random weights, with no
warm-start data; BaseObs, no filter), ``--seeds`` training seeds each, all at the
ablation's budget (train them with ``python -m sb3_pmc.learning_ablation --configs
default online_refine online_scratch baseobs``). For every run's model (``best_model.zip``,
chosen on validation episodes, as Table 3 does) it measures, on Table 3's evaluation
episodes (seeds ``EVAL_SEED + i``):

- Table 3's metrics (detection rate, closest distance, reward);
- the filter's mean log-likelihood of the true evader position over every searcher
  observation of the team's *own* episodes, for the run's own filter (the frozen one, or
  the one fitted online as the model saved it) and for the frozen pretrained PMC(Heu) on
  the same states (is the heuristic-data filter off-distribution on a learned team's
  episodes?), and for BaseObs the frozen filter alone;
- with ``--heuristic-test``, the run's own filter on the heuristic team's test dataset
  (what refining it forgets of the distribution it was fitted on).

The scripted heuristic team, whose episodes the frozen filter was fitted on, is measured on
the same episodes as a reference row (``<records>/heuristic.json``).

Each run's measurements are kept in ``<records>/<config>_s<seed>.json`` under a key over the
model file's sha256, the episodes and the reference filter, so a rerun measures only what
changed; a run whose folder this machine lacks keeps its committed record where that key,
recomputed from the model hash the record names, matches. Written: ``<out>/online_filter.{md,csv,json}`` (per row, mean +- std over seeds)
and ``<out>/figures/online_filter.png`` (validation detection rate and the filter's LL on
the team's own validation episodes against env steps, from the ablation's records), each
saying which command, git revision and machine produced it.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common.provenance import provenance, write_table_files
from sb3_pmc.common.records import file_sha256, payload_key, read_record, write_record
from sb3_pmc.common.report import markdown_table, mean_std, produced_by

#: ablation config -> row label, in table order
ROWS: dict[str, str] = {
    "default": "PMC(Heu), frozen (the paper)",
    "online_refine": "PMC(Heu), refined online",
    "online_refine_rehearsal": "PMC(Heu), refined online, half of each batch rehearsed from its warm-start data",
    "online_refine_slow": "PMC(Heu), refined online at lr 1e-4",
    "online_refine_rehearsal_slow": "PMC(Heu), refined online, rehearsed, at lr 1e-4",
    "online_refine_rehearsal_gated": "PMC(Heu), refined online, rehearsed, read once a held-out check accepts it",
    "online_refine_rehearsal_slow_gated": "PMC(Heu), refined online, rehearsed, at lr 1e-4, read once a check accepts it",
    "online_refine_rehearsal_gated_large_batch": (
        "PMC(Heu), refined online, rehearsed, lr 3e-5, batches of 1024, read once a check accepts it"
    ),
    "online_scratch": "PMC from scratch, online",
    "baseobs": "BaseObs (no filter)",
}
#: the reference row: the scripted team whose episodes the frozen filter was fitted on
HEURISTIC = "heuristic"
LABELS = {**ROWS, HEURISTIC: "Heuristic (scripted: the frozen filter's data came from it)"}
#: Table 3's metrics
METRICS = ("detection_rate", "closest_distance", "reward")
#: the LL columns of a run's record
LL_KEYS = ("own_filter_ll", "frozen_filter_ll", "own_filter_heuristic_test_ll")
RECORD_FORMAT = 1


def run_model(work: Path, config: str, seed: int) -> Path | None:
    """The model the comparison measures for one ablation run (``best_model.zip``, else the
    final one), or ``None`` when the run has not finished."""
    from sb3_pmc.paper import learning_ablation as la

    run_dir = la.run_dir_of(work, la.Run(config, seed, 1, 1, 1))
    if run_dir is None or not (run_dir / f"{la.ENV_ID}-{la.BLOCK}.zip").is_file():
        return None
    best = run_dir / "best_model.zip"
    return best if best.is_file() else run_dir / f"{la.ENV_ID}-{la.BLOCK}.zip"


def record_key(
    model_sha256: str | None, n_episodes: int, seed: int, reference: Path, heuristic_test: Path | None
) -> str:
    """sha256 over what defines a run's measurements (``model_sha256``: the model file's,
    ``None`` for the scripted heuristic)."""
    blob = {
        "format": RECORD_FORMAT,
        "model": model_sha256,
        "episodes": n_episodes,
        "seed": seed,
        "reference": file_sha256(reference),
        "heuristic_test": None if heuristic_test is None else _dataset_hash(heuristic_test),
    }
    return payload_key(blob)


def _dataset_hash(folder: Path) -> str:
    meta = json.loads((folder / "metadata.json").read_text())
    return str(meta["data_sha256"])


def mean_ll_scorer(filters: dict[str, Any]) -> tuple[Callable[[np.ndarray, list[dict]], None], dict]:
    """An ``on_step`` callback of :func:`sb3_pmc.evaluation.evaluation.evaluate_policy_episodes`
    that sums each filter's log-likelihood of the true evader position (map units) over the
    observations it is shown, and the totals it fills (``{name: [sum, count]}``)."""
    import torch as th

    from sb3_pmc.filters import log_likelihood

    totals = {name: [0.0, 0] for name in filters}

    def score(obs: np.ndarray, infos: list[dict]) -> None:
        x = th.as_tensor(obs, dtype=th.float32)
        for name, filt in filters.items():
            y = th.as_tensor(
                np.stack([i["evader_position"] for i in infos]) / float(filt.layout.map_size),
                dtype=th.float32,
            )
            with th.no_grad():
                ll = log_likelihood(filt(x), y)
            totals[name][0] += float(ll.sum())
            totals[name][1] += len(ll)

    return score, totals


def measure_run(
    spec: str | Path, reference: Path, n_episodes: int, seed: int, heuristic_test: Path | None
) -> dict[str, Any]:
    """Table 3's metrics of one team on its episodes, and the filters' LL there.

    :param spec: the saved MADDPG model, or any team spec of ``python -m sb3_pmc.evaluate``
        (``heuristic``: the scripted team the frozen filter's data came from).
    :param reference: the frozen pretrained filter's checkpoint.
    :param n_episodes: episodes (seeds ``seed .. seed + n - 1``).
    :param seed: the first episode seed.
    :param heuristic_test: a heuristic dataset folder for the own filter's LL there, or ``None``.
    """
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.evaluation.evaluation import evaluate_policy_episodes, resolve_team, summarise
    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.fit import evaluate_filter
    from sb3_pmc.maddpg.online_filter import filter_extractors

    _, model = resolve_team(str(spec), FugitiveConfig.from_kwargs(), 0)
    frozen = load_filter(str(reference)).eval()
    extractors = filter_extractors(model.policy) if hasattr(model, "policy") else []
    filters = {"frozen_filter_ll": frozen}
    if extractors:
        filters["own_filter_ll"] = extractors[0].filter.eval()
    score, totals = mean_ll_scorer(filters)
    episodes = evaluate_policy_episodes(model, n_episodes, seed, progress=False, on_step=score)
    out: dict[str, Any] = {
        "summary": summarise(episodes),
        "env_steps": int(model.num_timesteps // model.n_agents) if hasattr(model, "num_timesteps") else None,
        "n_observations": totals["frozen_filter_ll"][1],
    }
    for name, (total, count) in totals.items():
        out[name] = total / max(count, 1)
    out.setdefault("own_filter_ll", None)
    out["own_filter_heuristic_test_ll"] = None
    if heuristic_test is not None and extractors:
        out["own_filter_heuristic_test_ll"] = float(
            evaluate_filter(extractors[0].filter, heuristic_test)["ll"]
        )
    return out


def measure_all(
    work: Path,
    records: Path,
    ablation_records: Path,
    seeds: Sequence[int],
    reference: Path,
    n_episodes: int,
    seed: int,
    heuristic_test: Path | None,
    progress: bool = True,
) -> dict[str, list[dict[str, Any]]]:
    """Measure (or reuse) every finished run of :data:`ROWS` x ``seeds``; config -> records.

    A run's record also carries its validation curve (from its run folder's
    ``evaluations.npz``: detection rate and the filter's LL on the validation episodes at
    every evaluation), for the figure, and its training wall time from the ablation's record.
    """
    from tqdm.auto import tqdm

    from sb3_pmc.paper.table3_records import validation_curve

    jobs = [(c, s) for c in ROWS for s in seeds]
    out: dict[str, list[dict[str, Any]]] = {c: [] for c in ROWS}
    bar = tqdm(jobs, desc="online-filter comparison", unit="run", disable=not progress)
    for config, s in bar:
        model = run_model(work, config, s)
        path = records / f"{config}_s{s}.json"
        if model is None:  # no run folder here: a committed measurement of it, if it matches
            record = committed_record(path, n_episodes, seed, reference, heuristic_test)
            if record is not None:
                out[config].append(record)
            continue
        key = record_key(file_sha256(model), n_episodes, seed, reference, heuristic_test)
        record = read_record(path, key)
        if record is None:
            bar.set_postfix_str(f"{config} seed {s}")
            record = {
                "key": key,
                "config": config,
                "seed": s,
                "model": str(model),
                "model_sha256": file_sha256(model),
                "reference_filter": str(reference),
                "episodes": n_episodes,
                "first_seed": seed,
                **measure_run(model, reference, n_episodes, seed, heuristic_test),
                "provenance": provenance(),
            }
            # the run's own evaluations (with the filter's LL on its validation episodes)
            record["validation_curve"] = validation_curve(model.parent)
            ablation = _ablation_record(ablation_records, config, s)
            record["train_wall_s"] = ablation.get("wall_s_this_session") if ablation else None
            write_record(path, record)
        out[config].append(record)
    out = {c: recs for c, recs in out.items() if recs}
    if out:  # the scripted reference, on the same episodes
        key = record_key(None, n_episodes, seed, reference, None)
        path = records / f"{HEURISTIC}.json"
        record = read_record(path, key)
        if record is None:
            record = {
                "key": key,
                "config": HEURISTIC,
                "seed": None,
                "reference_filter": str(reference),
                "episodes": n_episodes,
                "first_seed": seed,
                **measure_run(HEURISTIC, reference, n_episodes, seed, None),
                "validation_curve": {},
                "provenance": provenance(),
            }
            write_record(path, record)
        out[HEURISTIC] = [record]
    return out


def committed_record(
    path: Path, n_episodes: int, seed: int, reference: Path, heuristic_test: Path | None
) -> dict[str, Any] | None:
    """The record at ``path`` if it measured its model on these episodes, with this reference
    filter and heuristic test data (its key, recomputed from the model hash it names, must
    match), so a comparison on another machine keeps the rows whose run folders it lacks."""
    record = read_record(path)
    if record is None or not isinstance(record.get("model_sha256"), str):
        return None
    return read_record(path, record_key(record["model_sha256"], n_episodes, seed, reference, heuristic_test))


def _ablation_record(folder: Path, config: str, seed: int) -> dict[str, Any] | None:
    return read_record(folder / f"{config}_s{seed}.json")


def summarise_rows(by_config: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One row per config: mean and std over seeds of each seed's Table 3 metrics and LLs."""
    rows = []
    for config, recs in by_config.items():
        seeds = 0 if config == HEURISTIC else len(recs)
        row: dict[str, Any] = {"config": config, "label": LABELS[config], "seeds": seeds}
        for m in METRICS:
            vals = [r["summary"][f"{m}_mean"] for r in recs]
            row[f"{m}_mean"], row[f"{m}_std"] = float(np.mean(vals)), float(np.std(vals))
        for k in LL_KEYS:
            vals = [r[k] for r in recs if r.get(k) is not None]
            row[f"{k}_mean"] = float(np.mean(vals)) if vals else None
            row[f"{k}_std"] = float(np.std(vals)) if vals else None
        rows.append(row)
    return rows


#: the table's columns
COLUMNS = ("row", "seeds", "detection rate", "closest distance", "reward", "own filter LL",
           "frozen PMC(Heu) LL", "own filter, heuristic test LL")  # fmt: skip


def write_outputs(
    by_config: dict[str, list[dict[str, Any]]],
    out: Path,
    n_seeds: int,
    heuristic_test: Path | None,
    validation_reference: dict[str, float] | None = None,
) -> list[Path]:
    """``online_filter.{md,csv,json}`` and ``figures/online_filter.png``."""
    rows = summarise_rows(by_config)
    prov = provenance()
    lines = [
        *_intro_lines(by_config, prov, heuristic_test),
        *markdown_table(COLUMNS, (_table_cells(row, by_config[row["config"]], n_seeds) for row in rows)),
        *_per_seed_lines(by_config),
    ]
    if any(0 < row["seeds"] < n_seeds for row in rows) or len(rows) < len(LABELS):
        lines += ["", "Rows with fewer seeds than planned (or missing rows) are unfinished runs."]
    paths = write_table_files(
        out, "online_filter", "\n".join(lines) + "\n", rows, {"rows": rows, "runs": by_config}, prov
    )
    figure = _curves_figure(by_config, out, validation_reference)
    return paths + ([figure] if figure is not None else [])


def _intro_lines(
    by_config: dict[str, list[dict[str, Any]]], prov: dict, heuristic_test: Path | None
) -> list[str]:
    """The title, where the table came from and what its columns are."""
    recs0 = next(iter(by_config.values()))[0]
    steps = {
        r["validation_curve"]["env_steps"][-1]
        for c, recs in by_config.items()
        for r in recs
        if c != HEURISTIC and r["validation_curve"].get("env_steps")
    }
    return [
        "# A filter that learns during MARL: frozen, refined online, from scratch online, none",
        "",
        produced_by(prov),
        "",
        f"PMC(Heu)+MADDPG runs of the learning ablation ({', '.join(f'{s:,}' for s in sorted(steps))} env "
        "steps each; the paper's observation, only the filter differs). Each run's `best_model.zip` "
        f"(chosen on validation episodes) on Table 3's {recs0['episodes']} evaluation episodes; "
        "mean ± std over training seeds of each seed's mean.",
        "",
        "- *own filter LL*: the run's own filter (frozen, or as fitted online and saved with the "
        "model) on every searcher observation of the team's own episodes, true evader position in "
        "map units.",
        "- *frozen PMC(Heu) LL*: the pretrained filter on the same states (for the frozen row "
        "the two are the same filter).",
        "- *own filter, heuristic test LL*: the run's own filter on the heuristic team's test "
        f"dataset{f' (`{heuristic_test}`)' if heuristic_test else ' (not measured: no --heuristic-test)'}.",
        "",
    ]


def _table_cells(row: dict[str, Any], recs: list[dict[str, Any]], n_seeds: int) -> list[str]:
    """One table row: label, seeds, Table 3's metrics and the LLs (mean ± std over seeds)."""
    seeds = "—" if row["config"] == HEURISTIC else f"{row['seeds']} of {n_seeds}"
    cells = [mean_std([r["summary"][f"{m}_mean"] for r in recs]) for m in METRICS]
    cells += [mean_std([r.get(k) for r in recs], 2) for k in LL_KEYS]
    return [row["label"], seeds, *cells]


def _per_seed_lines(by_config: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Each learned row's detection rate and filter LLs per seed."""
    lines = ["", "Per seed (detection rate; own / frozen filter LL):", ""]
    for config, recs in by_config.items():
        if config == HEURISTIC:
            continue
        per = ", ".join(
            f"s{r['seed']} {r['summary']['detection_rate_mean']:.3f}"
            + (f" ({r['own_filter_ll']:.2f} / {r['frozen_filter_ll']:.2f})" if r.get("own_filter_ll") is not None
               else f" (— / {r['frozen_filter_ll']:.2f})")
            for r in recs
        )  # fmt: skip
        lines.append(f"- {LABELS[config]}: {per}")
    return lines


def _curves_figure(
    by_config: dict[str, list[dict[str, Any]]], out: Path, validation_reference: dict[str, float] | None
) -> Path | None:
    """``figures/online_filter.png``: validation detection rate and own filter LL per row
    (``None``: no run has a validation curve)."""
    from sb3_pmc.paper.figures import learning_curves_figure

    curves = {
        LABELS[c]: [r["validation_curve"] for r in recs if r["validation_curve"]]
        for c, recs in by_config.items()
    }
    curves = {k: v for k, v in curves.items() if v}
    if not curves:
        return None
    return learning_curves_figure(
        curves,
        out / "figures" / "online_filter.png",
        title="frozen vs online filters",
        reference=validation_reference,
        panels=(
            ("detection_rate", "detection rate on validation episodes"),
            ("filter_ll", "own filter's LL on the team's validation episodes"),
        ),
    )
