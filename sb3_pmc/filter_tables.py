"""The paper's Tables 1 and 2 on our data: every filter trained on the random and on the
heuristic dataset, scored on the test split (``python -m sb3_pmc.bench filters``).

Datasets (collected if absent, reused if present with the same seeds): training episodes
seeded ``0 .. n_train - 1``, test episodes ``500 .. 500 + n_test - 1`` (published: 300 and
100). Each model is fitted with its block of ``zoo_configs/filters.yml`` (epochs scaled by
``budget``), its best checkpoint (validation NLL) is scored on the test split for LL, ADE
and CTP, and timed for RT (median no-grad forward time of one batch of 128, one thread, after all
fits so that no training shares the CPU).
The tables are written as markdown and CSV next to the paper's numbers, with a check of
the paper's claim: PMC best on LL, ADE and CTP, FC the closest baseline.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_pmc.data.dataset import Dataset, DatasetError, load_dataset, save_dataset
from sb3_pmc.paper import FILTER_LABELS, TABLE1_RANDOM, TABLE2_HEURISTIC
from sb3_pmc.provenance import provenance, write_json, write_text

MODELS = ("lstm", "gnn", "vrnn", "vrnn_gnn", "fc", "pmc")
POLICIES = ("random", "heuristic")
TEST_FIRST_SEED = 500
RT_BATCH = 128
PAPER = {"random": TABLE1_RANDOM, "heuristic": TABLE2_HEURISTIC}
TABLE_NAMES = {"random": "table1_filters_random", "heuristic": "table2_filters_heuristic"}


def ensure_dataset(
    path: Path, policy: str, seeds: list[int], workers: int = 1, progress: bool = True
) -> Dataset:
    """Load the dataset at ``path`` if it holds exactly these seeds, else collect it."""
    from sb3_pmc.collect import collect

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
    seed: int = 0,
    tensorboard_log: str | None = None,
    progress: bool = True,
    num_threads: int | None = 1,
) -> dict[str, Any]:
    """Collect, fit, score and write the filter tables; return every number.

    :param data_dir: where the datasets live (collected there if absent).
    :param ckpt_dir: where the fitted checkpoints go (default ``<data_dir>/filters``).
    :param out_dir: where the tables go.
    :param models: architectures, in table order.
    :param policies: datasets (``random`` -> Table 1, ``heuristic`` -> Table 2).
    :param budget: scales every model's epochs (at least 1).
    :param train_episodes: training episodes per dataset.
    :param test_episodes: test episodes per dataset.
    :param conf: the filters YAML (default ``zoo_configs/filters.yml``).
    :param workers: processes for collection.
    :param seed: training seed.
    :param tensorboard_log: TensorBoard folder for the fits.
    :param progress: show progress bars.
    :param num_threads: torch threads while fitting (1 is fastest for these small models on
        a shared 2-core CPU; ``None`` keeps torch's setting).
    """
    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.fit import evaluate_filter, fit_filter, load_filter_config
    from sb3_pmc.filters.metrics import forward_time
    from sb3_pmc.fit_filter import DEFAULT_CONF

    prov = provenance()  # the revision that runs, not the one at the end of a long run
    data_dir = Path(data_dir)
    ckpt_dir = Path(ckpt_dir) if ckpt_dir else data_dir / "filters"
    conf = conf or DEFAULT_CONF
    results: dict[str, Any] = {
        "budget": budget,
        "train_episodes": train_episodes,
        "test_episodes": test_episodes,
    }
    timings: dict[str, float] = {}
    rt_jobs: list = []
    for policy in policies:
        t0 = time.perf_counter()
        train = ensure_dataset(
            data_dir / f"{policy}_train", policy, list(range(train_episodes)), workers, progress
        )
        test_seeds = list(range(TEST_FIRST_SEED, TEST_FIRST_SEED + test_episodes))
        test = ensure_dataset(data_dir / f"{policy}_test", policy, test_seeds, workers, progress)
        timings[f"datasets_{policy}_s"] = time.perf_counter() - t0
        rows = []
        for arch in models:
            t0 = time.perf_counter()
            cfg = load_filter_config(conf, arch, {})
            epochs = max(1, round(cfg["epochs"] * budget))
            path = ckpt_dir / f"{arch}_{policy}.pt"
            fit = fit_filter(
                arch,
                train,
                path,
                cfg["hparams"],
                epochs=epochs,
                batch_size=cfg["batch_size"],
                lr=cfg["lr"],
                weight_decay=cfg["weight_decay"],
                patience=cfg["patience"],
                val_fraction=cfg["val_fraction"],
                seed=seed,
                tensorboard_log=tensorboard_log,
                progress=progress,
                num_threads=num_threads,
            )
            model = load_filter(path)
            scores = evaluate_filter(model, test)
            rt_jobs.append((len(rows), policy, model, test))
            rows.append(
                {
                    "model": arch,
                    "label": FILTER_LABELS.get(arch, arch),
                    "rt_s": float("nan"),
                    **{k: scores[k] for k in ("ll", "ade", "ctp")},
                    "epochs_run": fit.epochs_run,
                    "best_epoch": fit.best_epoch,
                    "best_val_nll": fit.best_val_nll,
                    "checkpoint": str(path),
                    "fit_s": time.perf_counter() - t0,
                }
            )
            timings[f"fit_{arch}_{policy}_s"] = rows[-1]["fit_s"]
        results[policy] = rows
    # RT after every fit, all in one pass: no fit shares the CPU with the timing
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for i, policy, model, test in rt_jobs:
            x = rt_batch(model, test, np.arange(len(test)))
            results[policy][i]["rt_s"] = forward_time(model, x, repeats=200, warmup=20)
    finally:
        torch.set_num_threads(threads)
    results["timings_s"] = timings
    write_tables(results, out_dir, policies, prov)
    return results


def claim_check(rows: list[dict[str, Any]]) -> list[str]:
    """Sentences on the paper's claim (PMC best on LL, ADE, CTP; FC the closest baseline)."""
    by = {r["model"]: r for r in rows}
    if "pmc" not in by or len(by) < 2:
        return []
    lines = []
    for metric, better, fmt in (("ll", max, ".3f"), ("ade", min, ".4f"), ("ctp", max, ".3f")):
        best_other = better((r for r in rows if r["model"] != "pmc"), key=lambda r: r[metric])
        pmc = by["pmc"][metric]
        wins = better(pmc, best_other[metric]) == pmc and pmc != best_other[metric]
        lines.append(
            f"- {metric.upper()}: PMC {pmc:{fmt}} vs best baseline {best_other['label']} "
            f"{best_other[metric]:{fmt}}: PMC {'wins' if wins else 'does not win'} "
            f"(margin {abs(pmc - best_other[metric]):{fmt}})."
        )
    others = [r for r in rows if r["model"] != "pmc"]
    closest = max(others, key=lambda r: r["ll"])
    lines.append(f"- Closest baseline on LL: {closest['label']} (the paper: FC).")
    return lines


def _table_markdown(policy: str, rows: list[dict[str, Any]], results: dict, prov: dict) -> str:
    paper = PAPER[policy]
    title = "Table 1: random search policy" if policy == "random" else "Table 2: heuristic search policy"
    lines = [
        f"# {title} dataset, filter metrics on the test split",
        "",
        f"Command: `{prov['command']}`  ",
        f"Git revision: `{prov['git_revision']}`  ",
        f"Machine: {prov['machine']}  ",
        f"Date (UTC): {prov['date_utc']}  ",
        f"Data: {results['train_episodes']} training episodes (seeds 0-{results['train_episodes'] - 1}), "
        f"{results['test_episodes']} test episodes (seeds {TEST_FIRST_SEED}-"
        f"{TEST_FIRST_SEED + results['test_episodes'] - 1}); epochs scaled by budget {results['budget']}. "
        f"RT: median forward time of one batch of {RT_BATCH}, one CPU thread, timed after all fits.",
        "",
        "| filter | RT (s) | LL ↑ | ADE ↓ | CTP ↑ | epochs (best) | paper RT | paper LL | paper ADE | paper CTP |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = paper.get(r["model"])
        ref = f"{p[0]:.2e} | {p[1]:.2f} | {p[2]:.3f} | {p[3]:.3f}" if p else "– | – | – | –"
        lines.append(
            f"| {r['label']} | {r['rt_s']:.2e} | {r['ll']:.3f} | {r['ade']:.4f} | {r['ctp']:.3f} "
            f"| {r['epochs_run']} ({r['best_epoch']}) | {ref} |"
        )
    check = claim_check(rows)
    if check:
        lines += ["", "The paper's claim on this dataset:", "", *check]
    return "\n".join(lines) + "\n"


def _table_csv(rows: list[dict[str, Any]], prov: dict) -> str:
    buf = io.StringIO()
    buf.write(f"# command: {prov['command']}\n# git: {prov['git_revision']}\n# machine: {prov['machine']}\n")
    fields = ["model", "rt_s", "ll", "ade", "ctp", "epochs_run", "best_epoch", "best_val_nll"]
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_tables(
    results: dict[str, Any],
    out_dir: str | Path,
    policies: tuple[str, ...],
    prov: dict[str, str] | None = None,
) -> list[Path]:
    """Markdown + CSV per dataset, and all numbers as JSON, under ``out_dir``."""
    out_dir = Path(out_dir)
    prov = prov or provenance()
    written = []
    for policy in policies:
        name = TABLE_NAMES[policy]
        written.append(
            write_text(out_dir / f"{name}.md", _table_markdown(policy, results[policy], results, prov))
        )
        written.append(write_text(out_dir / f"{name}.csv", _table_csv(results[policy], prov)))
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

    The fits time RT right after training, while other work may share the CPU; this re-times
    every checkpoint in one process, one thread, batch 128 of the test split, so the ratios
    between models (PMC / FC) are measured in the same run.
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
        f"Command: `{prov['command']}`  ",
        f"Git revision: `{prov['git_revision']}`  ",
        f"Machine: {prov['machine']}  ",
        f"Date (UTC): {prov['date_utc']}  ",
        f"Median of {repeats} no-grad forward passes after 20 warm-up passes, all in one process.",
        "",
        "| filter | " + " | ".join(f"{p} dataset (s)" for p in policies) + " | paper (random, s) |",
        "|---|" + "---|" * len(policies) + "---|",
    ]
    for arch in models:
        cells = " | ".join(f"{by[(p, arch)]:.2e}" for p in policies)
        lines.append(f"| {FILTER_LABELS.get(arch, arch)} | {cells} | {TABLE1_RANDOM[arch][0]:.2e} |")
    if "pmc" in models and "fc" in models:
        ratios = ", ".join(f"{p}: {by[(p, 'pmc')] / by[(p, 'fc')]:.2f}x" for p in policies)
        lines += ["", f"PMC / FC forward time, same run: {ratios} (paper: {9.17e-4 / 5.02e-4:.2f}x)."]
    write_text(Path(out_dir) / "filters_rt.md", "\n".join(lines) + "\n")
    write_json(Path(out_dir) / "filters_rt.json", {"provenance": prov, "repeats": repeats, "rows": rows})
    return rows
