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


def _pm(values: list[float], digits: int) -> str:
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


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
    from sb3_pmc.data.ahead import write_shifted
    from sb3_pmc.data.dataset import load_dataset
    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.fit import evaluate_filter
    from sb3_pmc.paper.filter_fits import (
        checkpoint_path,
        code_fingerprint,
        job_key,
        plan_jobs,
        read_record,
        record_path,
        run_jobs,
    )

    name = f"heuristic_ahead{steps}"
    dirs = {}
    for split in ("train", "test"):
        src, dst = data / f"heuristic_{split}", data / f"{name}_{split}"
        if not (dst / "metadata.json").is_file():
            write_shifted(src, dst, steps, overwrite=True)
        dirs[split] = dst
    plan = plan_jobs(conf, [name], seeds, 0, [], budget=budget, models=("pmc", "fc"))
    first_pmc = next(j for j in plan if j.row == "pmc")
    run_jobs(plan, {name: (dirs["train"], dirs["test"])}, ckpt_dir, records, jobs,
             keep_checkpoint=lambda j: j == first_pmc)  # fmt: skip

    shas = [load_dataset(dirs[s]).metadata["data_sha256"] for s in ("train", "test")]
    fingerprint = code_fingerprint()
    by_row: dict[str, list[dict[str, Any]]] = {}
    for job in plan:
        record = read_record(record_path(records, job), job_key(job, *shas, fingerprint))
        if record is None:
            raise RuntimeError(f"fit {name}/{job.name} has no record after running")
        by_row.setdefault(job.row, []).append(record)
    # the tables' FC: the parametrisation of lower mean validation NLL
    fc = min(("fc_sigmoid", "fc_clip"), key=lambda r: np.mean([x["fit"]["best_val_nll"] for x in by_row[r]]))
    rows = []
    for row, label in (("pmc", "PMC fitted one step ahead"), (fc, f"FC fitted one step ahead ({fc})")):
        recs = by_row[row]
        rows.append({
            "filter": label, "target": f"position {steps} step(s) ahead", "seeds": len(recs),
            **{m: [float(r["test"][m]) for r in recs] for m in ("ll", "ade", "ctp")},
        })  # fmt: skip
    ref = load_filter(reference)
    for split, target in (
        (data / "heuristic_test", "current position"),
        (dirs["test"], f"position {steps} ahead"),
    ):
        metrics = evaluate_filter(ref, load_dataset(split))
        rows.append({
            "filter": f"{reference} (current-position PMC)", "target": target, "seeds": 1,
            **{m: [float(metrics[m])] for m in ("ll", "ade", "ctp")},
        })  # fmt: skip

    ckpt_dir.mkdir(parents=True, exist_ok=True)
    shipped = ckpt_dir / f"pmc_heuristic_ahead{steps}.pt"
    shutil.copyfile(checkpoint_path(ckpt_dir, first_pmc), shipped)
    prov = provenance()
    lines = [
        f"# Filters of the evader's position {steps} step(s) ahead (heuristic data)",
        "",
        f"Produced by `{prov['command']}` at git {prov['git_revision']} on {prov['machine']} ({prov['date_utc']}).",
        "",
        "Test split of the heuristic dataset (seeds 500-599); each filter scored against its target. "
        "Detection is checked after the evader's move, so the next position is where an actor should aim.",
        "",
        "| filter | target | seeds | LL ↑ | ADE ↓ | CTP ↑ |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['filter']} | {r['target']} | {r['seeds']} | {_pm(r['ll'], 3)} | {_pm(r['ade'], 4)} | "
            f"{_pm(r['ctp'], 3)} |"
        )
    lines += ["", f"The first seed's PMC is `{shipped}` (a training block's `filter_checkpoint`)."]
    out.mkdir(parents=True, exist_ok=True)
    return [
        write_text(out / f"filter_ahead{steps}.md", "\n".join(lines) + "\n"),
        write_json(
            out / f"filter_ahead{steps}.json", {"provenance": prov, "rows": rows, "checkpoint": str(shipped)}
        ),
    ]
