"""The paper's Table 3 from scratch: ``python -m sb3_pmc.reproduce [--budget B]``.

The command line only; the library behind it is :mod:`sb3_pmc.paper.table3`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sb3_pmc.common.cli import add_num_threads_argument, check_output_folder, parse_kwargs, set_num_threads
from sb3_pmc.paper.table3 import (
    DEFAULT_SEEDS,
    rehash_shipped,
    reproduce,
    ship_filter,
)


def build_parser() -> argparse.ArgumentParser:
    """The command line: the stages' settings, where the results go, the one-off jobs."""
    p = argparse.ArgumentParser(prog="python -m sb3_pmc.reproduce", description=__doc__.splitlines()[0])
    _add_stage_arguments(p)
    _add_output_arguments(p)
    _add_only_arguments(p)
    add_num_threads_argument(p)  # this process's evaluation; each training run has 1
    return p


def _add_stage_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget", type=float, default=1.0, help="scales every stage (1: full size)")
    p.add_argument(
        "--filter-budget",
        type=float,
        default=None,
        help="scales the filter stage alone (datasets, epochs; default --budget)",
    )
    p.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS), help="training seeds")
    p.add_argument("--work", default="data", help="datasets, filters and training logs")
    p.add_argument("--out", default="results", help="table3.{md,csv,json} and figures/")
    p.add_argument("--jobs", type=int, default=2, help="training runs in parallel")
    p.add_argument("-conf", "--conf-file", default=None, help="MADDPG YAML (default zoo_configs/maddpg.yml)")
    p.add_argument("--variants", nargs="+", default=None, help="learning rows (default all)")
    p.add_argument(
        "--reuse-filters", action="store_true", help="keep fitted FC/PMC checkpoints in <work>/filters"
    )


def _add_output_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--ship", default=None, metavar="DIR", help="copy the PMC(Heu) models to DIR with a model card"
    )
    p.add_argument(
        "--ship-variant",
        default="PMC-Heu",
        metavar="VARIANT",
        help="the learning row whose models --ship receives (default PMC-Heu)",
    )
    p.add_argument(
        "--episodes", type=int, default=None, help="evaluation episodes per row (default 50 x budget)"
    )
    p.add_argument(
        "--records",
        default=None,
        metavar="DIR",
        help="finished runs' records, reused when their settings match (default <out>/table3_runs)",
    )
    p.add_argument(
        "--storage",
        default=None,
        metavar="URL",
        help="an Optuna storage: the runs become a queue that any number of workers drain "
        "(run this same command on each; sb3_pmc.paper.table3_queue)",
    )
    p.add_argument("--study-name", default="table3", help="the queue's study (with --storage)")
    p.add_argument(
        "--heartbeat-interval",
        type=int,
        default=60,
        help="seconds between a queued run's heartbeats; silent for two, it is run again elsewhere",
    )
    p.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="the env of every row's episodes (default: the paper's game), e.g. n_evaders:2; "
        "each variant's block must train on it",
    )
    p.add_argument("--no-progress", action="store_true")


def _add_only_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rehash-shipped",
        default=None,
        metavar="DIR",
        help="only re-record the sha256 of DIR's shipped files in its model card (and MODEL_CARD.md)",
    )
    p.add_argument(
        "--ship-filter",
        default=None,
        metavar="CKPT",
        help="only replace the shipped filter of --ship DIR by CKPT (the agents' own is kept beside it)",
    )


def main(argv: list[str] | None = None) -> None:
    p = build_parser()
    args = p.parse_args(argv)
    try:
        set_num_threads(args.num_threads)
    except ValueError as err:
        p.error(str(err))
    if args.ship_filter is not None or args.rehash_shipped is not None:
        _run_only(p, args)
        return
    _check_outputs(p, args)
    try:
        env_kwargs = parse_kwargs(args.env_kwargs)
    except (ValueError, argparse.ArgumentTypeError) as err:
        p.error(f"--env-kwargs: {err}")
    try:
        result = reproduce(
            args.budget, args.seeds, args.work, args.out, args.jobs, args.conf_file, args.variants,
            args.reuse_filters, args.ship, not args.no_progress, args.episodes, args.records,
            args.ship_variant, args.filter_budget, args.storage, args.study_name,
            args.heartbeat_interval, env_kwargs,
        )  # fmt: skip
    except ValueError as err:
        p.error(str(err))
    print()
    print(Path(args.out, "table3.md").read_text())
    print(json.dumps(result["stage_wall_s"], indent=1))


def _run_only(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``--ship-filter`` (first) or ``--rehash-shipped``: that job alone, nothing trained."""
    try:
        if args.ship_filter is not None:
            if args.ship is None:
                p.error("--ship-filter needs --ship DIR (the shipped folder)")
            written = ship_filter(args.ship_filter, args.ship)
        else:
            written = rehash_shipped(args.rehash_shipped)
    except (FileNotFoundError, ValueError) as err:
        p.error(str(err))
    print("\n".join(f"wrote {w}" for w in written))


def _check_outputs(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The output folders are writable, before hours of work, not after them."""
    try:
        check_output_folder(args.out)
        check_output_folder(args.work, "--work")
        if args.records:
            check_output_folder(args.records, "--records")
    except ValueError as err:
        p.error(str(err))


if __name__ == "__main__":
    main()
