"""Where a trained team falls short of a scripted one: ``python -m sb3_pmc.diagnose MODEL.zip``.

The command line only; the library behind it is :mod:`sb3_pmc.common.diagnosis`.
"""

from __future__ import annotations

import argparse
import time

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.common.cli import add_num_threads_argument, parse_kwargs, set_num_threads
from sb3_pmc.common.diagnosis import (
    diagnose,
    format_table,
)
from sb3_pmc.common.provenance import provenance, write_json
from sb3_pmc.evaluate import resolve_team


def main(argv: list[str] | None = None) -> None:
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    parser = argparse.ArgumentParser(prog="python -m sb3_pmc.diagnose", description=__doc__.splitlines()[0])
    parser.add_argument("model", help="the trained model (.zip)")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=VALIDATION_SEED, help="first episode seed")
    parser.add_argument(
        "--against", default="heuristic", help="the team to compare with (any evaluate team spec)"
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
    try:
        set_num_threads(args.num_threads)
        env_kwargs = parse_kwargs(args.env_kwargs)
        config = FugitiveConfig.from_kwargs(**env_kwargs)
        for spec in (args.model, args.against):
            resolve_team(spec, config, args.team_seed)
    except (argparse.ArgumentTypeError, ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    start = time.perf_counter()
    result = diagnose(
        args.model, args.against, args.episodes, args.seed, env_kwargs, args.team_seed, args.batch,
        args.states, progress=not args.no_progress,
    )  # fmt: skip
    elapsed = time.perf_counter() - start
    print()
    print(f"{args.episodes} episodes from seed {args.seed} ({elapsed:.0f} s)")
    print(format_table(result))
    if args.out:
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
