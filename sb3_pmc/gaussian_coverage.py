"""Where the evader is relative to the filter's Gaussians on the rule's rollouts:
``python -m sb3_pmc.gaussian_coverage``.

The command line only; the library behind it is :mod:`sb3_pmc.paper.gaussian_coverage`
(what is measured, and the definitions of "near"). Writes
``<out>/gaussian_coverage.{md,json}``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

#: where the files go unless --out says otherwise: never the committed results/
DEFAULT_OUT = Path("runs/gaussian_coverage")
PROG = "python -m sb3_pmc.gaussian_coverage"
DESCRIPTION = (
    "On a team's own rollouts (the rule's by default, validation episodes): how often the evader is "
    "near the filter's heaviest Gaussian, near the 2nd / 3rd only, or near none, by steps since the "
    "last detection; then other teams against it, paired by episode."
)


def main(argv: list[str] | None = None) -> None:
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.common.cli import (
        add_num_threads_argument,
        check_output_folder,
        exit_interrupted,
        parse_kwargs,
        set_num_threads,
        write_errors_exit,
    )
    from sb3_pmc.evaluation.evaluation import resolve_team
    from sb3_pmc.paper.gaussian_coverage import (
        DEFAULT_FILTER,
        DEFAULT_SEED,
        DEFAULT_TEAM,
        CoverageRecorder,
        run,
    )

    p = argparse.ArgumentParser(prog=PROG, description=DESCRIPTION)
    p.add_argument(
        "--team", default=DEFAULT_TEAM, help=f"the team whose rollouts are measured (default {DEFAULT_TEAM})"
    )
    p.add_argument(
        "--filter",
        default=DEFAULT_FILTER,
        help="the filter whose Gaussians classify (a PMC or FC checkpoint)",
    )
    p.add_argument(
        "--compare", nargs="*", default=[], metavar="SPEC",
        help="teams evaluated against --team on the same episodes (e.g. highest-prob-spread:CKPT)",
    )  # fmt: skip
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument(
        "--seed", type=int, default=DEFAULT_SEED,
        help=f"first episode seed (default {DEFAULT_SEED}: the validation episodes; Table 3's start at 100000)",
    )  # fmt: skip
    p.add_argument("--team-seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=10, help="episodes run side by side")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    p.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"folder of the files (default {DEFAULT_OUT})"
    )
    p.add_argument("--progress", action="store_true", help="progress bars")
    add_num_threads_argument(p)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.batch < 1:
        p.error("--episodes and --batch must be >= 1")
    try:
        set_num_threads(args.num_threads)
        env_kwargs = parse_kwargs(args.env_kwargs)
        config = FugitiveConfig.from_kwargs(**env_kwargs)
        for spec in (args.team, *args.compare):  # every spec checked before any episode runs
            resolve_team(spec, config, args.team_seed)
        if not Path(args.filter).is_file():
            raise ValueError(f"--filter: no filter checkpoint at {args.filter}")
        CoverageRecorder(config, args.filter)
        check_output_folder(args.out)
    except (argparse.ArgumentTypeError, ValueError, OSError) as err:
        p.error(str(err).splitlines()[0])
    try:
        with write_errors_exit(PROG):
            paths = run(args.out, args.team, args.filter, args.compare, args.episodes, args.seed, env_kwargs,
                        args.team_seed, args.batch, args.progress)  # fmt: skip
    except KeyboardInterrupt:
        exit_interrupted("the measurement had not finished; nothing written")
    for path in paths:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
