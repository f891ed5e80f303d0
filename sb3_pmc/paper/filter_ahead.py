"""A filter of where the evader will be when detection is checked: ``python -m sb3_pmc.filter_ahead``.

The env checks detection after the evader's move, one step after the observation an actor
acts on, so the position an actor should aim at is the evader's next one. This command (a
departure from the paper's filters, which estimate the current position):

1. makes the one-step-ahead datasets of the heuristic data (:mod:`sb3_pmc.data.ahead`;
   the source folders are those of ``python -m sb3_pmc.bench filters``);
2. fits PMC and FC (both mean parametrisations) on them with ``--seeds`` fitting seeds at
   the filters YAML's schedule, through the same records as Tables 1-2
   (``results/filter_fits/heuristic_ahead<k>/``: a finished fit is reused);
3. writes ``results/filter_ahead<k>.md`` (and ``.json``): Tables 1-2's metrics (LL, ADE,
   CTP on the test split, mean +- std over seeds) of the ahead fits against the next
   position, beside the current-position filter (``--reference``, the shipped PMC) scored
   against the current and against the next position;
4. copies the first seed's PMC to ``data/filters/pmc_heuristic_ahead<k>.pt`` (what the
   ``filter_checkpoint`` of a training block names).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common.provenance import provenance, write_json, write_text
from sb3_pmc.common.records import read_record
from sb3_pmc.common.report import markdown_table, mean_std, produced_by

#: the table's columns
COLUMNS = ("filter", "target", "seeds", "LL ↑", "ADE ↓", "CTP ↑")


def run(
    steps: int,
    seeds: list[int],
    jobs: int,
    data: Path,
    records: Path,
    ckpt_dir: Path,
    out: Path,
    reference: Path,
    conf: Path,
    budget: float = 1.0,
) -> list[Path]:
    """Steps 1-4 of the module docstring; returns the files written."""
    from sb3_pmc.paper.filter_fits import checkpoint_path, plan_jobs, run_jobs

    name = f"heuristic_ahead{steps}"
    dirs = ahead_datasets(data, steps)
    plan = plan_jobs(conf, [name], seeds, 0, [], budget=budget, models=("pmc", "fc"))
    first_pmc = next(j for j in plan if j.row == "pmc")
    run_jobs(plan, {name: (dirs["train"], dirs["test"])}, ckpt_dir, records, jobs,
             keep_checkpoint=lambda j: j == first_pmc)  # fmt: skip
    rows = [*fitted_rows(plan, dirs, records, steps), *reference_rows(reference, data, dirs, steps)]
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    shipped = ckpt_dir / f"pmc_heuristic_ahead{steps}.pt"
    shutil.copyfile(checkpoint_path(ckpt_dir, first_pmc), shipped)
    prov = provenance()
    out.mkdir(parents=True, exist_ok=True)
    return [
        write_text(out / f"filter_ahead{steps}.md", markdown(rows, steps, shipped, prov)),
        write_json(
            out / f"filter_ahead{steps}.json", {"provenance": prov, "rows": rows, "checkpoint": str(shipped)}
        ),
    ]


def ahead_datasets(data: Path, steps: int) -> dict[str, Path]:
    """Step 1: ``{"train", "test"}`` -> the ``heuristic_ahead<steps>_<split>`` folders under
    ``data``, made from ``heuristic_<split>`` where missing."""
    from sb3_pmc.data.ahead import write_shifted

    dirs = {}
    for split in ("train", "test"):
        src, dst = data / f"heuristic_{split}", data / f"heuristic_ahead{steps}_{split}"
        if not (dst / "metadata.json").is_file():
            write_shifted(src, dst, steps, overwrite=True)
        dirs[split] = dst
    return dirs


def fitted_rows(plan: list, dirs: dict[str, Path], records: Path, steps: int) -> list[dict[str, Any]]:
    """The table's PMC and FC rows from the fits' records (FC: the mean parametrisation of
    lower mean validation NLL, as Tables 1-2 choose it).

    :raises RuntimeError: a fit of ``plan`` has no matching record.
    """
    from sb3_pmc.paper.filter_fits import job_keys, record_path

    name = f"heuristic_ahead{steps}"
    by_row: dict[str, list[dict[str, Any]]] = {}
    for job, key in zip(plan, job_keys(plan, {name: (dirs["train"], dirs["test"])}), strict=True):
        record = read_record(record_path(records, job), key)
        if record is None:
            raise RuntimeError(f"fit {name}/{job.name} has no record after running")
        by_row.setdefault(job.row, []).append(record)
    fc = min(("fc_sigmoid", "fc_clip"), key=lambda r: np.mean([x["fit"]["best_val_nll"] for x in by_row[r]]))
    rows = []
    for row, label in (("pmc", "PMC fitted one step ahead"), (fc, f"FC fitted one step ahead ({fc})")):
        recs = by_row[row]
        rows.append({
            "filter": label, "target": f"position {steps} step(s) ahead", "seeds": len(recs),
            **{m: [float(r["test"][m]) for r in recs] for m in ("ll", "ade", "ctp")},
        })  # fmt: skip
    return rows


def reference_rows(reference: Path, data: Path, dirs: dict[str, Path], steps: int) -> list[dict[str, Any]]:
    """The current-position filter scored against the current and against the next position."""
    from sb3_pmc.data.dataset import load_dataset
    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.fit import evaluate_filter

    ref = load_filter(reference)
    rows = []
    for split, target in (
        (data / "heuristic_test", "current position"),
        (dirs["test"], f"position {steps} ahead"),
    ):
        metrics = evaluate_filter(ref, load_dataset(split))
        rows.append({
            "filter": f"{reference} (current-position PMC)", "target": target, "seeds": 1,
            **{m: [float(metrics[m])] for m in ("ll", "ade", "ctp")},
        })  # fmt: skip
    return rows


def markdown(rows: list[dict[str, Any]], steps: int, shipped: Path, prov: dict[str, str]) -> str:
    """``filter_ahead<steps>.md``: the rows, mean ± std over seeds."""
    cells = (
        [
            r["filter"],
            r["target"],
            r["seeds"],
            mean_std(r["ll"], 3),
            mean_std(r["ade"], 4),
            mean_std(r["ctp"], 3),
        ]
        for r in rows
    )
    lines = [
        f"# Filters of the evader's position {steps} step(s) ahead (heuristic data)",
        "",
        produced_by(prov),
        "",
        "Test split of the heuristic dataset (seeds 500-599); each filter scored against its target. "
        "Detection is checked after the evader's move, so the next position is where an actor should aim.",
        "",
        *markdown_table(COLUMNS, cells),
        "",
        f"The first seed's PMC is `{shipped}` (a training block's `filter_checkpoint`).",
    ]
    return "\n".join(lines) + "\n"
