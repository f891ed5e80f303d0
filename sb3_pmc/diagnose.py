"""Where a trained team falls short of a scripted one: ``python -m sb3_pmc.diagnose MODEL.zip``.

The command line only; the library behind it is :mod:`sb3_pmc.evaluation.diagnosis`.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.common.cli import (
    add_num_threads_argument,
    check_output_file,
    exit_interrupted,
    parse_kwargs,
    set_num_threads,
    write_errors_exit,
)
from sb3_pmc.common.provenance import provenance, write_json
from sb3_pmc.evaluation.diagnosis import (
    diagnose,
    format_table,
)
from sb3_pmc.evaluation.evaluation import resolve_team

PROG = "python -m sb3_pmc.diagnose"


def _team(spec: str) -> str:
    """What a spec evaluates, without its ``LABEL=`` (a file as its resolved path)."""
    label, eq, rest = spec.partition("=")
    if eq and label and not Path(spec).exists():
        spec = rest
    return str(Path(spec).resolve()) if Path(spec).exists() else spec


def main(argv: list[str] | None = None) -> None:
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument(
        "model", help="the team to diagnose: a trained model (.zip), or any evaluate team spec"
    )
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=VALIDATION_SEED, help="first episode seed")
    parser.add_argument(
        "--against",
        default="heuristic",
        help="the team to compare with (any evaluate team spec other than the model's)",
    )
    parser.add_argument("--out", help="write the results as this JSON file")
    parser.add_argument("--team-seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=10, help="episodes run side by side")
    parser.add_argument("--states", type=int, default=256, help="states for the critic alignment")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    parser.add_argument("--no-progress", action="store_true")
    add_num_threads_argument(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.batch < 1 or args.states < 1:
        parser.error("--episodes, --batch and --states must be >= 1")
    if _team(args.model) == _team(args.against):
        parser.error(
            f"{args.model} would be diagnosed against itself (--against {args.against}); "
            "compare it with another team, e.g. --against eed"
        )
    try:
        set_num_threads(args.num_threads)
        env_kwargs = parse_kwargs(args.env_kwargs)
        config = FugitiveConfig.from_kwargs(**env_kwargs)
        for spec in (args.model, args.against):
            resolve_team(spec, config, args.team_seed)
        if args.out:  # before the work, not after it
            check_output_file(args.out)
    except (argparse.ArgumentTypeError, ValueError, OSError) as err:
        parser.error(str(err))
    except KeyboardInterrupt:
        exit_interrupted("before any episode ran; nothing written")
    start = time.perf_counter()
    try:
        result = diagnose(
            args.model, args.against, args.episodes, args.seed, env_kwargs, args.team_seed, args.batch,
            args.states, progress=not args.no_progress,
        )  # fmt: skip
    except KeyboardInterrupt:
        exit_interrupted("the diagnosis had not finished; nothing written")
    elapsed = time.perf_counter() - start
    print()
    print(f"{args.episodes} episodes from seed {args.seed} ({elapsed:.0f} s)")
    print(format_table(result))
    if args.out:
        with write_errors_exit(PROG):
            write_json(
                args.out,
                {
                    "provenance": provenance(),
                    "model": args.model,
                    "against": args.against,
                    "episodes": args.episodes,
                    "first_seed": args.seed,
                    "team_seed": args.team_seed,
                    "env_kwargs": env_kwargs,
                    "seconds": elapsed,
                    "results": result,
                },
            )
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
