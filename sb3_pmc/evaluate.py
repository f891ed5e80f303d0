"""Evaluate search teams: ``python -m sb3_pmc.evaluate --teams heuristic eed random -n 50``.

The command line only; the library behind it is :mod:`sb3_pmc.common.evaluation`.
"""

from __future__ import annotations

import argparse

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.common.cli import add_num_threads_argument, parse_kwargs, set_num_threads
from sb3_pmc.common.env_match import ALLOW_FLAG
from sb3_pmc.common.evaluation import (
    EVAL_SEED,
    evaluate_teams,
    format_table,
    resolve_team,
    to_csv,
    to_markdown,
)
from sb3_pmc.common.provenance import comment_header, provenance, write_json, write_text
from sb3_pmc.teams import TEAM_NAMES


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_pmc.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--teams", nargs="+", required=True, help=f"scripted: {', '.join(TEAM_NAMES)}")
    parser.add_argument("-n", "--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed")
    parser.add_argument("--team-seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=10, help="episodes run side by side")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    parser.add_argument("--out", help="write OUT.json and OUT.csv (e.g. results/table3_nonlearning)")
    parser.add_argument("--render", metavar="DIR", help="save a GIF of each team's first episode")
    parser.add_argument(
        ALLOW_FLAG,
        action="store_true",
        help="evaluate a model zip under env kwargs it was not trained with that change what its "
        "observations mean (max_timesteps, team size, map size, known hideouts, evader top speed)",
    )
    add_num_threads_argument(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.batch < 1:
        parser.error("--episodes and --batch must be >= 1")
    try:
        set_num_threads(args.num_threads)
        env_kwargs = parse_kwargs(args.env_kwargs)
        for spec in args.teams:
            resolve_team(
                spec, FugitiveConfig.from_kwargs(**env_kwargs), 0, allow_env_mismatch=args.allow_env_mismatch
            )
    except (argparse.ArgumentTypeError, ValueError) as err:
        parser.error(str(err))
    rows = evaluate_teams(
        args.teams,
        args.episodes,
        args.seed,
        env_kwargs,
        args.team_seed,
        args.batch,
        args.render,
        allow_env_mismatch=args.allow_env_mismatch,
    )
    print()
    print(format_table(rows))
    if args.out:
        prov = provenance()
        write_json(
            f"{args.out}.json",
            {
                "provenance": prov,
                "episodes": args.episodes,
                "first_seed": args.seed,
                "env_kwargs": env_kwargs,
                "rows": rows,
            },
        )
        write_text(f"{args.out}.csv", comment_header(prov) + to_csv(rows))
        write_text(f"{args.out}.md", to_markdown(rows, prov))
        print(f"\nwrote {args.out}.json, {args.out}.csv and {args.out}.md")
    for r in rows:
        if "gif" in r:
            print(f"GIF of {r['team']}'s first episode: {r['gif']}")


if __name__ == "__main__":
    main()
