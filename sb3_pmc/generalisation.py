"""Teams on maps and conditions they were not trained on: ``python -m sb3_pmc.generalisation
--teams heuristic eed highest-prob:pretrained/pmc_heuristic.pt pretrained/FugitiveEscape-v0.zip oracle``
(``oracle``: the reference row told the evader's true position, not observation-only).

The command line only; the conditions and outputs are documented in
:mod:`sb3_pmc.paper.generalisation`.
"""

from __future__ import annotations

import argparse

from sb3_pmc.common.cli import (
    add_num_threads_argument,
    check_output_file,
    exit_interrupted,
    parse_kwargs,
    set_num_threads,
    write_errors_exit,
)
from sb3_pmc.evaluation.evaluation import EVAL_SEED
from sb3_pmc.paper.generalisation import CONDITIONS, DEFAULT_TEAMS, REFERENCE_TEAMS, run_grid, write_grid

PROG = "python -m sb3_pmc.generalisation"
#: outside results/, so a trial run never replaces the committed grid
DEFAULT_OUT = "runs/tables/generalisation"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument(
        "--teams",
        nargs="+",
        default=[*DEFAULT_TEAMS, "pretrained/FugitiveEscape-v0.zip", *REFERENCE_TEAMS],
        help="team specs, as python -m sb3_pmc.evaluate takes them (default: the scripted "
        "teams, PMC(Heu)+Highest-Prob, the shipped learned team and the reference oracle, "
        "told the evader's true position)",
    )
    p.add_argument("--conditions", nargs="+", default=list(CONDITIONS), help=f"of: {', '.join(CONDITIONS)}")
    p.add_argument("-n", "--episodes", type=int, default=20, help="episodes per team and condition")
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="first episode seed")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE", help="under every condition")
    p.add_argument(
        "--out",
        default=DEFAULT_OUT,
        help="writes OUT.{md,csv,json,png} (default: %(default)s; the committed grid is "
        "--out results/generalisation)",
    )
    p.add_argument(
        "--jobs", type=int, default=1, help="conditions at a time (processes, one torch thread each)"
    )
    p.add_argument("--no-progress", action="store_true")
    add_num_threads_argument(p)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.jobs < 1:
        p.error(f"--jobs must be >= 1, got {args.jobs}")
    try:
        set_num_threads(args.num_threads)
        for suffix in (".md", ".csv", ".json", ".png"):  # before the work, not after it
            check_output_file(f"{args.out}{suffix}")
        grid = run_grid(
            args.teams, args.conditions, args.episodes, parse_kwargs(args.env_kwargs), args.seed,
            progress=not args.no_progress, jobs=args.jobs,
        )  # fmt: skip
    except (ValueError, OSError, argparse.ArgumentTypeError) as err:
        p.error(str(err))
    except KeyboardInterrupt:
        exit_interrupted("the grid had not finished; nothing written")
    with write_errors_exit(PROG):
        for path in write_grid(grid, args.out):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
