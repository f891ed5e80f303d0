"""Score a filter on a dataset: ``python -m sb3_pmc.score_filter --filter CKPT --data DIR``.

Prints the Tables 1 / 2 metrics (LL, ADE, CTP; :mod:`sb3_pmc.filters.metrics`) of the
filter checkpoint ``--filter`` on every row of the dataset folder ``--data`` (a test split:
``python -m sb3_pmc.collect`` with seeds the filter was not fitted on). On a dataset of
several evaders (``collect --env-kwargs n_evaders:2``: one-evader rows per evader) this is
the one-evader filter applied to each evader; ``--by-evader`` adds each evader's rows
alone. ``--out FILE.json`` also writes the numbers, with the checkpoint's and the dataset's
sha256.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

from sb3_pmc.common.cli import check_output_file, write_errors_exit
from sb3_pmc.common.provenance import provenance, write_json

PROG = "python -m sb3_pmc.score_filter"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--filter", required=True, help="filter checkpoint (.pt)")
    parser.add_argument("--data", required=True, help="dataset folder (python -m sb3_pmc.collect)")
    parser.add_argument("--by-evader", action="store_true", help="also each evader's rows alone")
    parser.add_argument("--out", default=None, help="also write the numbers to this JSON file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    return parser


def format_metrics(metrics: dict) -> str:
    """The metrics as a few aligned lines (one per evader after the whole dataset's)."""
    rows = [("all", metrics)] + [(f"evader {m['evader']}", m) for m in metrics.get("per_evader", [])]
    lines = [f"{'rows':<10} {'n':>8} {'LL':>9} {'ADE':>8} {'CTP':>7}"]
    lines += [
        f"{name:<10} {m['n_rows']:>8} {m['ll']:>9.4f} {m['ade']:>8.4f} {m['ctp']:>7.4f}" for name, m in rows
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    """Parse the command line, score, print; returns the metrics."""
    import torch

    from sb3_pmc.data.dataset import DatasetError, load_dataset
    from sb3_pmc.filters import load_filter
    from sb3_pmc.filters.base import FilterCheckpointError
    from sb3_pmc.filters.fit import evaluate_filter

    parser = build_parser()
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # the filters' ops are too small to split
    if args.out is not None:
        out = Path(args.out)
        if out.exists() and not args.overwrite:
            parser.error(f"--out {out} exists; pass --overwrite to replace it")
        try:
            check_output_file(out)
        except ValueError as err:
            parser.error(str(err))
    if not Path(args.filter).is_file():
        parser.error(f"--filter {args.filter} is not a file")
    try:
        dataset = load_dataset(args.data)
    except (DatasetError, FileNotFoundError) as err:
        parser.error(f"--data: {err}")
    try:
        model = load_filter(args.filter, expected_layout=dataset.layout)
    except FilterCheckpointError as err:
        parser.error(f"--filter: {err}")
    metrics = evaluate_filter(model, dataset, by_evader=args.by_evader)
    print(f"{args.filter} on {args.data} ({dataset.n_evaders} evader(s), {len(dataset.episodes)} episodes)")
    print(format_metrics(metrics))
    if args.out is not None:
        record = {
            "filter": str(args.filter),
            "filter_sha256": hashlib.sha256(Path(args.filter).read_bytes()).hexdigest(),
            "data": str(args.data),
            "data_sha256": dataset.metadata["data_sha256"],
            "n_evaders": dataset.n_evaders,
            "n_episodes": len(dataset.episodes),
            "metrics": metrics,
            "provenance": provenance(),
        }
        with write_errors_exit(PROG):
            write_json(args.out, record)
    return metrics


if __name__ == "__main__":
    main()
