"""The paper's Tables 1 and 2 on our data, the PMC ablation and the split by time since the
last detection (``python -m sb3_pmc.bench filters``).

Datasets (collected if absent, reused if present with the same seeds): training episodes
seeded ``0 .. n_train - 1``, test episodes ``500 .. 500 + n_test - 1`` (published: 300 and
100). The fits are :mod:`sb3_pmc.paper.filter_fits`' plan: PMC and both FCs with every fitting
seed, the sequence models with the first ``seq_seeds``, the ablation rows on the ablation
datasets; each finished fit leaves a committed record, so the command resumes where it
stopped (``--time-limit`` stops starting fits). Once every fit has its record it writes:

- ``table1_filters_random.{md,csv}``, ``table2_filters_heuristic.{md,csv}``: mean ± std over
  seeds of LL, ADE and CTP on the test split, the seed count, RT, the paper's numbers, and
  a claim check (PMC vs FC beyond the seeds' spread: PMC's worst seed better than FC's
  best);
- ``filter_ablation.{md,csv}``: the authors' PMC and each single change back;
- ``filter_dt_split.{md,csv}`` and ``figures/filter_dt_split.png``: LL and ADE per bin of
  time since the last detection, for every model;
- ``filters_<datasets>.json``: every number.

FC is the better of its two mean parametrisations (sigmoid, clipped linear) by mean
*validation* NLL over seeds (never by test metrics); both are listed. RT is the median
no-grad forward time of one batch of 128 test rows, one thread, of a model of each row's
architecture and hyperparameters, timed in one pass after the fits (the time of a forward
pass does not depend on the fitted weights: denormals are flushed).
"""

from __future__ import annotations

import csv
import functools
import io
import shutil
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_pmc.common.provenance import comment_header, provenance, write_json, write_text
from sb3_pmc.common.records import read_record
from sb3_pmc.common.report import markdown_table, pm, provenance_lines
from sb3_pmc.data.dataset import Dataset, DatasetError, load_dataset, save_dataset
from sb3_pmc.paper.numbers import FILTER_LABELS, TABLE1_RANDOM, TABLE2_HEURISTIC

MODELS = (
    "lstm", "gnn", "vrnn", "vrnn_gnn", "fc", "pmc", "pmc_motion_last", "pmc_motion_prior_last",
    "pmc_motion_prior_last_sigma", "pmc_motion_prior_track_sigma_joint",
)  # fmt: skip
POLICIES = ("random", "heuristic")
TEST_FIRST_SEED = 500
RT_BATCH = 128
PAPER = {"random": TABLE1_RANDOM, "heuristic": TABLE2_HEURISTIC}
TABLE_NAMES = {"random": "table1_filters_random", "heuristic": "table2_filters_heuristic"}
METRICS = (("ll", "LL ↑", max), ("ade", "ADE ↓", min), ("ctp", "CTP ↑", max))
#: the bin of time since the last detection that the long-gap claim reads
DT_BIN_LONG = "21+"


def ensure_dataset(
    path: Path, policy: str, seeds: list[int], workers: int = 1, progress: bool = True
) -> Dataset:
    """Load the dataset at ``path`` if it holds exactly these seeds, else collect it."""
    from sb3_pmc.data.collection import collect

    try:
        d = load_dataset(path)
        if d.metadata["policy"] == policy and d.metadata["seeds"] == seeds:
            return d
    except DatasetError:
        pass
    rows = collect(policy, seeds, {}, workers=workers, progress=progress)
    save_dataset(path, rows, {}, policy, seeds, overwrite=True)
    return load_dataset(path)


def rt_batch(model, data, rows: np.ndarray) -> torch.Tensor:
    """The first ``RT_BATCH`` inputs of the test split, in the model's input kind."""
    from sb3_pmc.filters.training_data import FilterData

    fd = FilterData(data, model.input_kind, model.window)
    return fd.batch(rows[:RT_BATCH])[0]


def build_tables(
    data_dir: str | Path = "data",
    ckpt_dir: str | Path | None = None,
    out_dir: str | Path = "results",
    models: tuple[str, ...] = MODELS,
    policies: tuple[str, ...] = POLICIES,
    budget: float = 1.0,
    train_episodes: int = 300,
    test_episodes: int = 100,
    conf: str | Path | None = None,
    workers: int = 1,
    seeds: tuple[int, ...] = (0, 1, 2),
    seq_seeds: int = 1,
    ablation_policies: tuple[str, ...] = ("heuristic",),
    records_dir: str | Path | None = None,
    n_jobs: int = 2,
    time_limit_s: float | None = None,
    progress: bool = True,
    rt_repeats: int = 200,
    downstream_episodes: int = 50,
) -> dict[str, Any]:
    """Collect the datasets, run the fits that have no record, and, once all have one,
    write every table; return every number (``{"complete": False, ...}`` while fits are left).

    :param data_dir: where the datasets live (collected there if absent).
    :param ckpt_dir: fitted checkpoints (default ``<data_dir>/filters``): one per fit under
        ``<dataset>/``, and the first seed's PMC and FC as ``<arch>_<dataset>.pt``.
    :param out_dir: where the tables go.
    :param models: architectures of Tables 1 and 2, in table order.
    :param policies: datasets (``random`` -> Table 1, ``heuristic`` -> Table 2).
    :param budget: scales every model's epochs (at least 1).
    :param train_episodes: training episodes per dataset.
    :param test_episodes: test episodes per dataset.
    :param conf: the filters YAML (default ``zoo_configs/filters.yml``).
    :param workers: processes for collection.
    :param seeds: fitting seeds of PMC, FC and the ablation rows.
    :param seq_seeds: how many of ``seeds`` the sequence models are fitted with.
    :param ablation_policies: datasets that get the ablation table (only those in
        ``policies`` and only when ``pmc`` is in ``models``).
    :param records_dir: fit records (default ``<out_dir>/filter_fits``).
    :param n_jobs: fits run at a time, one torch thread each.
    :param time_limit_s: start no new fit after this many seconds.
    :param progress: show progress bars.
    :param rt_repeats: timed forward passes per RT figure.
    :param downstream_episodes: Table 3's first episodes that the Highest-Prob rule plays with
        each PMC and FC row's first-seed filter (the downstream column; 0: none).
    """
    from sb3_pmc.paper.filter_fits import plan_jobs, run_jobs
    from sb3_pmc.zoo.config import default_config_path

    prov = provenance()  # the revision that runs, not the one at the end of a long run
    data_dir = Path(data_dir)
    ckpt_dir = Path(ckpt_dir) if ckpt_dir else data_dir / "filters"
    records_dir = Path(records_dir) if records_dir else Path(out_dir) / "filter_fits"
    conf = conf or default_config_path("filters")
    dirs, tests, timings = prepare_datasets(
        data_dir, policies, train_episodes, test_episodes, workers, progress
    )
    ablations = tuple(p for p in ablation_policies if p in policies) if "pmc" in models else ()
    jobs = plan_jobs(conf, policies, seeds, seq_seeds, ablations, budget, models)
    first = seeds[0]

    t0 = time.perf_counter()
    keep = functools.partial(table_checkpoint, first)
    ran = run_jobs(jobs, dirs, ckpt_dir, records_dir, n_jobs, time_limit_s, progress, keep)
    timings["fits_s"] = time.perf_counter() - t0
    results = _run_summary(ran, timings, budget=budget, train_episodes=train_episodes,
                           test_episodes=test_episodes, seeds=list(seeds), seq_seeds=seq_seeds)  # fmt: skip
    if ran["left"]:
        return results
    records = fit_records(jobs, dirs, records_dir, policies)
    for policy in policies:
        results.update(
            policy_results(policy, records[policy], models, tests[policy], rt_repeats, policy in ablations)
        )
        copy_table_checkpoints(results[policy], jobs, policy, first, ckpt_dir)
        add_downstream(results[policy], jobs, policy, first, ckpt_dir, downstream_episodes, progress)
    write_tables(results, out_dir, policies, prov)
    return results


def _run_summary(ran: dict[str, list[str]], timings: dict[str, float], **settings: Any) -> dict[str, Any]:
    """The results' head: complete or not, the settings, the fit counts, what is left, timings."""
    return {
        "complete": not ran["left"],
        **settings,
        "fits": {k: len(v) for k, v in ran.items()},
        "left": ran["left"],
        "timings_s": timings,
    }


def prepare_datasets(
    data_dir: Path,
    policies: tuple[str, ...],
    train_episodes: int,
    test_episodes: int,
    workers: int,
    progress: bool,
) -> tuple[dict[str, tuple[str, str]], dict[str, Dataset], dict[str, float]]:
    """Each policy's training and test datasets under ``data_dir``, collected where absent.

    :return: ``(dirs, tests, timings)``: policy -> (training folder, test folder), policy ->
        its loaded test dataset, and ``datasets_<policy>_s`` -> seconds.
    """
    timings: dict[str, float] = {}
    dirs: dict[str, tuple[str, str]] = {}
    tests: dict[str, Dataset] = {}
    for policy in policies:
        t0 = time.perf_counter()
        train_dir, test_dir = data_dir / f"{policy}_train", data_dir / f"{policy}_test"
        ensure_dataset(train_dir, policy, list(range(train_episodes)), workers, progress)
        test_seeds = list(range(TEST_FIRST_SEED, TEST_FIRST_SEED + test_episodes))
        tests[policy] = ensure_dataset(test_dir, policy, test_seeds, workers, progress)
        dirs[policy] = (str(train_dir), str(test_dir))
        timings[f"datasets_{policy}_s"] = time.perf_counter() - t0
    return dirs, tests, timings


def fit_records(
    jobs: list, dirs: dict[str, tuple[str, str]], records_dir: Path, policies: tuple[str, ...]
) -> dict[str, dict[str, list[dict]]]:
    """policy -> row -> the records of its fits, in plan order.

    :raises RuntimeError: a job has no matching record (after :func:`run_jobs` ran them all).
    """
    from sb3_pmc.paper.filter_fits import job_keys, record_path

    records: dict[str, dict[str, list[dict]]] = {p: {} for p in policies}
    for job, key in zip(jobs, job_keys(jobs, dirs), strict=True):
        rec = read_record(record_path(records_dir, job), key)
        if rec is None:
            raise RuntimeError(f"fit {job.dataset}/{job.name} has no matching record after running")
        records[job.dataset].setdefault(job.row, []).append(rec)
    return records


def policy_results(
    policy: str,
    recs: dict[str, list[dict]],
    models: tuple[str, ...],
    test: Dataset,
    rt_repeats: int,
    ablation: bool,
) -> dict[str, Any]:
    """One dataset's numbers: its table rows with RT (and PMC's fused RT), both FC variants,
    and its ablation rows when ``ablation``."""
    rows = table_rows(recs, models)
    for r in rows:
        r["rt_s"] = time_row(r["arch"], r["hparams"], test, rt_repeats)
        if _fusable(r):
            r["rt_fused_s"] = time_row(r["arch"], r["hparams"], test, rt_repeats, fused=True)
    out: dict[str, Any] = {
        policy: rows,
        f"{policy}_fc_variants": [summarise_row(recs[k], k) for k in recs if k.startswith("fc_")],
    }
    if ablation:
        out[f"{policy}_ablation"] = ablation_rows(recs)
    return out


def copy_table_checkpoints(
    rows: list[dict[str, Any]], jobs: list, policy: str, first: int, ckpt_dir: Path
) -> None:
    """The tables' PMC and FC of ``policy`` (first seed) as ``<ckpt_dir>/<arch>_<policy>.pt``."""
    from sb3_pmc.paper.filter_fits import checkpoint_path

    for arch in ("pmc", "fc"):
        row = next((r for r in rows if r["model"] == arch), None)
        if row is not None:
            job = next(j for j in jobs if j.dataset == policy and j.row == row["row"] and j.seed == first)
            shutil.copyfile(checkpoint_path(ckpt_dir, job), ckpt_dir / f"{arch}_{policy}.pt")


def table_checkpoint(first: int, job) -> bool:
    """Whether the fit of ``job`` must keep its checkpoint file: the first seed of the PMC rows
    and both FCs (what reproduce, the shipped filter and the downstream column read)."""
    from sb3_pmc.paper.filter_fits import PMC_DEPARTURES

    return job.seed == first and job.row in ("pmc", *PMC_DEPARTURES, "fc_sigmoid", "fc_clip")


def add_downstream(
    rows: list[dict[str, Any]],
    jobs: list,
    policy: str,
    first: int,
    ckpt_dir: Path,
    episodes: int,
    progress: bool = True,
) -> None:
    """The downstream column: each PMC and FC row's ``downstream_detection``, the detection
    rate of the PMC+Highest-Prob rule (every searcher to the top Gaussian) driven by that
    row's first-seed filter on Table 3's first ``episodes`` episodes (its seeds, the paper's
    env), and ``downstream_std`` over those episodes (none when ``episodes`` is 0). What a
    likelihood means for tracking.
    """
    from sb3_pmc.evaluation.evaluation import evaluate_teams
    from sb3_pmc.paper.filter_fits import checkpoint_path

    for row in rows if episodes else []:
        if row["arch"] not in ("pmc", "fc"):
            continue  # a sequence filter reads windows, which the rule does not keep
        job = next(j for j in jobs if j.dataset == policy and j.row == row["row"] and j.seed == first)
        [result] = evaluate_teams(
            [f"highest-prob:{checkpoint_path(ckpt_dir, job)}"], episodes, progress=progress
        )
        rates = [e["detection_rate"] for e in result["episodes"]]
        row["downstream_detection"], row["downstream_std"] = _mean_std(rates)
        row["downstream_episodes"] = len(rates)


def _mean_std(values: list[float]) -> tuple[float, float]:
    return float(np.mean(values)), float(np.std(values)) if len(values) > 1 else 0.0


def _mean_finite(values: list[float]) -> float:
    """Mean of the finite values (NaN: a bin without rows), NaN if there are none."""
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def summarise_row(recs: list[dict], row: str) -> dict[str, Any]:
    """Mean, std, min and max over seeds of one row's records."""
    job = recs[0]["job"]
    out: dict[str, Any] = {
        "row": row,
        "model": job["arch"] if not row.startswith("fc_") else "fc",
        "arch": job["arch"],
        "hparams": job["config"]["hparams"],
        "seeds": [r["job"]["seed"] for r in recs],
        "n_seeds": len(recs),
    }
    for m, _, _ in METRICS:
        values = [r["test"][m] for r in recs]
        out[m], out[f"{m}_std"] = _mean_std(values)
        out[f"{m}_min"], out[f"{m}_max"] = float(min(values)), float(max(values))
    out["val_nll"] = float(np.mean([r["fit"]["best_val_nll"] for r in recs]))
    out["epochs_run"] = statistics.median(r["fit"]["epochs_run"] for r in recs)
    out["best_epoch"] = statistics.median(r["fit"]["best_epoch"] for r in recs)
    out["fit_s"] = float(np.mean([r["fit"]["seconds"] for r in recs]))
    bins = recs[0]["test_by_time_since_detection"]
    out["by_dt"] = {
        b: {
            "share": bins[b]["share"],
            **{
                m: _mean_finite([r["test_by_time_since_detection"][b][m] for r in recs])
                for m in ("ll", "ade")
            },
        }
        for b in bins
    }
    return out


def table_rows(recs: dict[str, list[dict]], models: tuple[str, ...]) -> list[dict[str, Any]]:
    """The Table 1/2 rows in ``models`` order; FC = the FC variant of lower validation NLL."""
    rows = []
    for arch in models:
        if arch == "fc":
            variants = [summarise_row(recs[k], k) for k in ("fc_sigmoid", "fc_clip") if k in recs]
            row = min(variants, key=lambda r: r["val_nll"])
        else:
            row = summarise_row(recs[arch], arch)
            row["model"] = arch  # a departure's architecture is "pmc" too: its own name
        row["label"] = FILTER_LABELS.get(arch, arch)
        rows.append(row)
    return rows


def ablation_rows(recs: dict[str, list[dict]]) -> list[dict[str, Any]]:
    """The ablation rows that have records, in :data:`sb3_pmc.paper.filter_fits.ABLATIONS`
    order, then the long-gap departures' (:data:`~sb3_pmc.paper.filter_fits.GAP_ABLATIONS`)."""
    from sb3_pmc.paper.filter_fits import ABLATION_LABELS, ABLATIONS, GAP_ABLATIONS

    rows = []
    for name in (*ABLATIONS, *GAP_ABLATIONS):
        if name in recs:
            row = summarise_row(recs[name], name)
            row["label"] = ABLATION_LABELS[name]
            rows.append(row)
    return rows


def time_row(
    arch: str, hparams: dict[str, Any], test: Dataset, repeats: int = 200, fused: bool = False
) -> float:
    """RT: median forward time of a fresh ``arch`` model on one batch of test rows, one thread.

    :param fused: time PMC's fused inference form (:mod:`sb3_pmc.filters.fused`, the same
        function as three matrix products) instead of the module as trained.
    """
    from sb3_pmc.filters import make_filter
    from sb3_pmc.filters.fused import fuse
    from sb3_pmc.filters.metrics import forward_time

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        model = make_filter(arch, test.layout, **hparams)
        x = rt_batch(model, test, np.arange(len(test)))
        return forward_time(fuse(model) if fused else model, x, repeats=repeats, warmup=20)
    finally:
        torch.set_num_threads(threads)


def _fusable(row: dict[str, Any]) -> bool:
    return row["arch"] == "pmc" and row["hparams"].get("motion", "linear") == "linear"


def _versus_fc(pmc: dict[str, Any], fc: dict[str, Any], name: str) -> list[str]:
    """The claim's lines for one PMC row against FC: each metric, beyond the seeds' spread
    or not (PMC's worst seed better than FC's best), and the LL after long gaps."""
    lines = []
    for m, metric, better in METRICS:
        fmt = ".4f" if m == "ade" else ".3f"
        worst_pmc = pmc[f"{m}_min"] if better is max else pmc[f"{m}_max"]
        best_fc = fc[f"{m}_max"] if better is max else fc[f"{m}_min"]
        ahead = better(pmc[m], fc[m]) == pmc[m] and pmc[m] != fc[m]
        beyond = better(worst_pmc, best_fc) == worst_pmc and worst_pmc != best_fc
        verdict = (
            "ahead beyond the seeds' spread"
            if beyond
            else ("ahead, within the spread" if ahead else "behind")
        )
        lines.append(
            f"- {metric.split()[0]}: {name} {pmc[m]:{fmt}} ± {pmc[f'{m}_std']:{fmt}} ({pmc['n_seeds']} seeds) vs FC "
            f"{fc[m]:{fmt}} ± {fc[f'{m}_std']:{fmt}} ({fc['n_seeds']} seeds): {name} {verdict} "
            f"({name}'s worst seed {worst_pmc:{fmt}}, FC's best {best_fc:{fmt}})."
        )
    gap = DT_BIN_LONG
    if gap in pmc.get("by_dt", {}) and gap in fc.get("by_dt", {}):
        p, f = pmc["by_dt"][gap]["ll"], fc["by_dt"][gap]["ll"]
        lines.append(
            f"- LL after long gaps (dt {gap}): {name} {p:.3f} vs FC {f:.3f} "
            f"({'at least' if p >= f else 'below'} FC's level; means over seeds)."
        )
    return lines


def claim_check(rows: list[dict[str, Any]]) -> list[str]:
    """Sentences on the paper's claim: PMC ahead of FC (beyond the seeds' spread: PMC's worst
    seed better than FC's best; and after long gaps), PMC best of all, FC the closest
    baseline, RT; the same against FC for each PMC departure of the table."""
    by = {r["model"]: r for r in rows}
    if "pmc" not in by or len(by) < 2:
        return []
    pmc = by["pmc"]
    lines = []
    departures = [r for r in rows if r["arch"] == "pmc" and r["model"] != "pmc"]
    if "fc" in by:
        lines += _versus_fc(pmc, by["fc"], "PMC")
        for r in departures:
            lines += _versus_fc(r, by["fc"], f"PMC departure `{r['model']}`")
    others = [r for r in rows if r["arch"] != "pmc"]
    if others:
        best_other = max(others, key=lambda r: r["ll"])
        best_pmc = max([pmc, *departures], key=lambda r: r["ll"])
        lines.append(
            f"- Best on LL: {best_pmc['label'] if best_pmc['ll'] > best_other['ll'] else best_other['label']}; "
            f"closest baseline on LL: {best_other['label']} (the paper: PMC, then FC)."
        )
    if "fc" in by and by["fc"]["rt_s"] > 0:
        fc_rt = by["fc"]["rt_s"]
        forms = [("module as trained", pmc["rt_s"])]
        if "rt_fused_s" in pmc:
            forms.append(("fused inference form, the same function", pmc["rt_fused_s"]))
        for form, rt in forms:
            ok = rt / fc_rt <= 2 and rt < 2e-4
            lines.append(
                f"- RT, PMC {form}: {rt * 1e3:.3f} ms, {rt / fc_rt:.2f}x FC's {fc_rt * 1e3:.3f} ms "
                f"({'within' if ok else 'outside'} the target: at most 2x FC and under 0.2 ms)."
            )
    return lines


def _provenance_lines(prov: dict, results: dict) -> list[str]:
    return [
        *provenance_lines(prov, more=True),
        f"Data: {results['train_episodes']} training episodes (seeds 0-{results['train_episodes'] - 1}), "
        f"{results['test_episodes']} test episodes (seeds {TEST_FIRST_SEED}-"
        f"{TEST_FIRST_SEED + results['test_episodes'] - 1}); epochs scaled by budget {results['budget']}; "
        f"fitting seeds {results['seeds']} (sequence models: the first {results['seq_seeds']}). "
        "Metrics on the test split, mean ± std over seeds. Fits reused from their records "
        "(`results/filter_fits/`) where nothing they depend on changed.",
    ]


def _downstream_episodes(rows: list[dict[str, Any]]) -> str:
    counts = {r["downstream_episodes"] for r in rows if "downstream_episodes" in r}
    return "none" if not counts else "/".join(str(c) for c in sorted(counts))


def _pm(row: dict, m: str) -> str:
    return pm(row[m], row[f"{m}_std"], 4 if m == "ade" else 3)


#: Tables 1 and 2's columns
TABLE_COLUMNS = ("filter", "seeds", "RT (s)", "RT fused (s)", "LL ↑", "ADE ↓", "CTP ↑", "Highest-Prob detection ↑",
                 "epochs (best), median", "paper RT", "paper LL", "paper ADE", "paper CTP")  # fmt: skip


def _table_cells(r: dict[str, Any], p: tuple | None) -> list[str]:
    """One row of Table 1 / 2: ours, then the paper's (``p``; dashes where it has none)."""
    ref = [f"{p[0]:.2e}", f"{p[1]:.2f}", f"{p[2]:.3f}", f"{p[3]:.3f}"] if p else ["–"] * 4
    label = r["label"] + (f" ({r['hparams'].get('means')} means)" if r["model"] == "fc" else "")
    fused = f"{r['rt_fused_s']:.2e}" if "rt_fused_s" in r else "–"
    downstream = pm(r["downstream_detection"], r["downstream_std"]) if "downstream_detection" in r else "–"
    return [label, str(r["n_seeds"]), f"{r['rt_s']:.2e}", fused, _pm(r, "ll"), _pm(r, "ade"), _pm(r, "ctp"),
            downstream, f"{r['epochs_run']:g} ({r['best_epoch']:g})", *ref]  # fmt: skip


def _table_markdown(policy: str, rows: list[dict[str, Any]], results: dict, prov: dict) -> str:
    paper = PAPER[policy]
    title = "Table 1: random search policy" if policy == "random" else "Table 2: heuristic search policy"
    lines = [
        f"# {title} dataset, filter metrics on the test split",
        "",
        *_provenance_lines(prov, results),
        f"RT: median forward time of one batch of {RT_BATCH}, one CPU thread, timed after all fits "
        "(RT fused: PMC's inference form as three matrix products, `sb3_pmc.filters.fused`). "
        "Highest-Prob detection: the detection rate of PMC+Highest-Prob (every searcher at full speed "
        "to the top Gaussian) driven by the row's first-seed filter on Table 3's first episodes "
        f"({_downstream_episodes(rows)} of seeds 100000 on, the paper's game), mean ± std over episodes: "
        "what the likelihood means for tracking.",
        "",
    ]
    lines += markdown_table(TABLE_COLUMNS, (_table_cells(r, paper.get(r["model"])) for r in rows))
    variants = results.get(f"{policy}_fc_variants") or []
    if len(variants) > 1:
        lines += ["", "FC's two mean parametrisations (the table's FC: lower mean validation NLL):", ""]
        lines += [
            f"- {v['row']}: validation NLL {v['val_nll']:.3f}; test LL {_pm(v, 'll')}, ADE {_pm(v, 'ade')}, "
            f"CTP {_pm(v, 'ctp')}"
            for v in variants
        ]
    check = claim_check(rows)
    if check:
        lines += ["", "The paper's claim on this dataset:", "", *check]
    return "\n".join(lines) + "\n"


#: the ablation table's columns
ABLATION_COLUMNS = (
    "PMC",
    "change",
    "seeds",
    "LL ↑",
    "ADE ↓",
    "CTP ↑",
    "ΔLL vs authors'",
    "epochs (best), median",
)


def _ablation_cells(r: dict[str, Any], base: dict[str, Any] | None) -> list[str]:
    """One ablation row: what changed from the authors' layout (``base``) and the metrics."""
    delta = f"{r['ll'] - base['ll']:+.3f}" if base is not None else "–"
    change = ", ".join(f"{k}={v}" for k, v in r["hparams"].items()) if r["row"] != "pmc" else "–"
    if r["row"] not in ("pmc", "pmc_v1") and base is not None:
        change = ", ".join(f"{k}={v}" for k, v in r["hparams"].items() if base["hparams"].get(k) != v)
    return [r["label"], change, str(r["n_seeds"]), _pm(r, "ll"), _pm(r, "ade"), _pm(r, "ctp"), delta,
            f"{r['epochs_run']:g} ({r['best_epoch']:g})"]  # fmt: skip


def _ablation_markdown(policy: str, rows: list[dict[str, Any]], results: dict, prov: dict) -> str:
    lines = [
        f"# PMC ablation, {policy} dataset: the authors' layout, each single change back toward our first PMC, "
        "and each long-gap departure alone",
        "",
        *_provenance_lines(prov, results),
        "",
    ]
    base = next((r for r in rows if r["row"] == "pmc"), None)
    lines += markdown_table(ABLATION_COLUMNS, (_ablation_cells(r, base) for r in rows))
    return "\n".join(lines) + "\n"


def _dt_cells(r: dict[str, Any], bins: list[str]) -> list[str]:
    """One row of the split by time since the last detection: LL per bin, then ADE per bin."""
    return [
        r["label"],
        *(f"{r['by_dt'][b]['ll']:.3f}" for b in bins),
        *(f"{r['by_dt'][b]['ade']:.4f}" for b in bins),
    ]


def _dt_markdown(results: dict, policies: tuple[str, ...], prov: dict) -> str:
    lines = [
        "# LL and ADE by time since the team's last detection (test split)",
        "",
        *_provenance_lines(prov, results),
        "",
    ]
    for policy in policies:
        rows = results[policy]
        bins = list(rows[0]["by_dt"])
        shares = ", ".join(f"{b}: {rows[0]['by_dt'][b]['share']:.0%}" for b in bins)
        lines += [
            f"## {policy} dataset (share of rows per bin of steps since the last detection: {shares})",
            "",
        ]
        header = ["filter", *(f"LL dt {b}" for b in bins), *(f"ADE dt {b}" for b in bins)]
        lines += markdown_table(header, (_dt_cells(r, bins) for r in rows))
        lines.append("")
    return "\n".join(lines)


def _csv(rows: list[dict[str, Any]], prov: dict, fields: list[str]) -> str:
    buf = io.StringIO()
    buf.write(comment_header(prov))
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


_ROW_FIELDS = ["model", "row", "n_seeds", "rt_s", "rt_fused_s", "ll", "ll_std", "ade", "ade_std", "ctp", "ctp_std", "downstream_detection", "downstream_std",
               "val_nll", "epochs_run", "best_epoch"]  # fmt: skip


def write_tables(
    results: dict[str, Any],
    out_dir: str | Path,
    policies: tuple[str, ...],
    prov: dict[str, str] | None = None,
) -> list[Path]:
    """Markdown + CSV per table, the dt-split figure, and all numbers as JSON, under ``out_dir``."""
    from sb3_pmc.paper.figures import dt_split_figure

    out_dir = Path(out_dir)
    prov = prov or provenance()
    written = []
    for policy in policies:
        name = TABLE_NAMES[policy]
        written.append(
            write_text(out_dir / f"{name}.md", _table_markdown(policy, results[policy], results, prov))
        )
        written.append(write_text(out_dir / f"{name}.csv", _csv(results[policy], prov, _ROW_FIELDS)))
        if results.get(f"{policy}_ablation"):
            rows = results[f"{policy}_ablation"]
            written.append(
                write_text(
                    out_dir / f"filter_ablation_{policy}.md", _ablation_markdown(policy, rows, results, prov)
                )
            )
            written.append(
                write_text(
                    out_dir / f"filter_ablation_{policy}.csv", _csv(rows, prov, ["label", *_ROW_FIELDS])
                )
            )
    written.append(write_text(out_dir / "filter_dt_split.md", _dt_markdown(results, policies, prov)))
    dt_rows = [
        {"dataset": p, "model": r["model"], "bin": b, **r["by_dt"][b]}
        for p in policies
        for r in results[p]
        for b in r["by_dt"]
    ]
    written.append(
        write_text(
            out_dir / "filter_dt_split.csv",
            _csv(dt_rows, prov, ["dataset", "model", "bin", "share", "ll", "ade"]),
        )
    )
    written.append(
        dt_split_figure({p: results[p] for p in policies}, out_dir / "figures" / "filter_dt_split.png")
    )
    name = "filters_" + "_".join(policies)  # one JSON per run, so runs per dataset can go in parallel
    written.append(write_json(out_dir / f"{name}.json", {"provenance": prov, **results}))
    return written


def time_checkpoints(
    ckpt_dir: str | Path,
    data_dir: str | Path,
    out_dir: str | Path = "results",
    models: tuple[str, ...] = MODELS,
    policies: tuple[str, ...] = POLICIES,
    repeats: int = 200,
) -> list[dict[str, Any]]:
    """RT of fitted checkpoints on an otherwise idle machine (``python -m sb3_pmc.bench filters-rt``).

    Re-times every ``<ckpt_dir>/<arch>_<policy>.pt`` in one process, one thread, batch 128 of
    the test split, so the ratios between models (PMC / FC) are measured in the same run.
    """
    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.metrics import forward_time

    rows = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for policy in policies:
            test = load_dataset(Path(data_dir) / f"{policy}_test")
            for arch in models:
                model = load_filter(Path(ckpt_dir) / f"{arch}_{policy}.pt")
                x = rt_batch(model, test, np.arange(len(test)))
                rt = forward_time(model, x, repeats=repeats, warmup=20)
                rows.append(
                    {"model": arch, "label": FILTER_LABELS.get(arch, arch), "policy": policy, "rt_s": rt}
                )
    finally:
        torch.set_num_threads(threads)
    prov = provenance()
    by = {(r["policy"], r["model"]): r["rt_s"] for r in rows}
    lines = [
        "# RT: forward time of one batch of 128 (median), each fitted filter, one CPU thread",
        "",
        *provenance_lines(prov, more=True),
        f"Median of {repeats} no-grad forward passes after 20 warm-up passes, all in one process.",
        "",
    ]
    header = ["filter", *(f"{p} dataset (s)" for p in policies), "paper (random, s)"]
    cells = (
        [
            FILTER_LABELS.get(arch, arch),
            *(f"{by[(p, arch)]:.2e}" for p in policies),
            f"{TABLE1_RANDOM[arch][0]:.2e}",
        ]
        for arch in models
    )
    lines += markdown_table(header, cells)
    if "pmc" in models and "fc" in models:
        ratios = ", ".join(f"{p}: {by[(p, 'pmc')] / by[(p, 'fc')]:.2f}x" for p in policies)
        lines += ["", f"PMC / FC forward time, same run: {ratios} (paper: {9.17e-4 / 5.02e-4:.2f}x)."]
    write_text(Path(out_dir) / "filters_rt.md", "\n".join(lines) + "\n")
    write_json(Path(out_dir) / "filters_rt.json", {"provenance": prov, "repeats": repeats, "rows": rows})
    return rows
