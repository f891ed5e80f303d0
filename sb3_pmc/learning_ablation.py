"""Which training change helps the learned team: ``python -m sb3_pmc.learning_ablation``.

The command line only; the library behind it is :mod:`sb3_pmc.paper.learning_ablation`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_pmc.common.cli import check_output_folder, exit_interrupted, write_errors_exit
from sb3_pmc.paper.learning_ablation import (
    CONFIGS,
    DEFAULT_SEEDS,
    FILTER,
    heuristic_reference,
    load_records,
    plan,
    rule_reference,
    run_all,
    run_key,
    write_outputs,
)

PROG = "python -m sb3_pmc.learning_ablation"
#: outside results/, so a trial run never replaces the committed tables
DEFAULT_OUT = Path("runs/tables")


def main(argv: list[str] | None = None) -> None:
    from sb3_pmc.zoo.experiment import DEFAULT_CONF

    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), help=f"from {', '.join(CONFIGS)}")
    p.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS), help="training seeds")
    p.add_argument("--steps", type=int, default=300_000, help="env steps per run")
    p.add_argument("--evals", type=int, default=6, help="validation evaluations per run")
    p.add_argument("--eval-episodes", type=int, default=20, help="validation episodes per evaluation")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (one torch thread each)")
    p.add_argument("--time-limit", type=float, default=None, help="minutes: start no new run after this")
    p.add_argument("--work", type=Path, default=Path("runs/learning_ablation"), help="run folders")
    p.add_argument("--records", type=Path, default=Path("results/learning_ablation"), help="run records")
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help="the folder of the tables and figures (default: %(default)s; the committed ones: --out results)",
    )
    p.add_argument("-conf", type=Path, default=Path(DEFAULT_CONF), help="YAML config")
    p.add_argument("--rerun", action="store_true", help="train again even where a record matches")
    p.add_argument(
        "--tables-only", action="store_true", help="write the tables from the records, train nothing"
    )
    args = p.parse_args(argv)
    for flag, value, low in (("--steps", args.steps, 1), ("--evals", args.evals, 1), ("--jobs", args.jobs, 1),
                             ("--eval-episodes", args.eval_episodes, 1)):  # fmt: skip
        if value < low:
            p.error(f"{flag} must be >= {low}, got {value}")
    if not Path(FILTER).is_file():
        p.error(f"the filter {FILTER} is missing (run from the repository root)")
    try:
        runs = plan(args.configs, args.seeds, args.steps, args.evals, args.eval_episodes)
        for run in {r.config: r for r in runs}.values():
            run_key(run, args.conf)  # every override is checked before any run starts
        # every folder it writes in, before the work, not after it
        check_output_folder(args.out)
        check_output_folder(args.out / "figures", "--out")
        check_output_folder(args.records, "--records")
        if not args.tables_only:
            check_output_folder(args.work, "--work")
    except ValueError as err:
        p.error(str(err))
    try:
        if not args.tables_only:
            limit = None if args.time_limit is None else args.time_limit * 60
            done = run_all(runs, args.work, args.conf, args.records, args.jobs, limit, args.rerun)
            print(
                f"runs: {len(done['reused'])} reused, {len(done['trained'])} trained, {len(done['left'])} left"
            )
        by_config = load_records(args.records, runs, args.conf)
        if not by_config:
            what = f"no record in {args.records} matches these runs ({len(runs)} planned)"
            if args.tables_only:
                p.error(
                    f"--tables-only: {what}; train them without --tables-only (or name the folder with --records)"
                )
            print(f"{what}: no table written")
            return
        with write_errors_exit(PROG):
            heuristic = heuristic_reference(args.records, args.eval_episodes)
            rule = rule_reference(args.records, args.eval_episodes)
            for path in write_outputs(by_config, runs, args.out, heuristic, rule=rule):
                print(f"wrote {path}")
    except KeyboardInterrupt:
        exit_interrupted(f"the finished runs' records are kept in {args.records}; the same command resumes")


if __name__ == "__main__":
    main()
