"""The README's main job: the shipped PMC(Heu)+MADDPG team against Heuristic and EED.

The command line only; the library behind it is :mod:`sb3_pmc.paper.demo`.
"""

from __future__ import annotations

import argparse

from sb3_pmc.common.cli import (
    add_num_threads_argument,
    check_output_folder,
    exit_interrupted,
    set_num_threads,
)
from sb3_pmc.evaluate import EVAL_SEED, format_table
from sb3_pmc.paper.demo import (
    DEFAULT_MODEL,
    run_demo,
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_pmc.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="demo_output", help="output folder")
    parser.add_argument("-n", "--episodes", type=int, default=5, help="evaluation episodes per team")
    parser.add_argument("--model", default=str(DEFAULT_MODEL), help="trained MADDPG model (.zip)")
    parser.add_argument("--teams", nargs="+", default=["heuristic", "eed"], help="teams to compare with")
    add_num_threads_argument(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    try:
        set_num_threads(args.num_threads)
        check_output_folder(args.out)  # before the work, not after it
        r = run_demo(args.out, args.episodes, args.model, tuple(args.teams))
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    except KeyboardInterrupt:
        exit_interrupted("the demo had not finished")
    print()
    print(format_table(r["rows"]))
    print(
        f"\n{args.episodes} evaluation episodes per team (seeds {EVAL_SEED}..{EVAL_SEED + args.episodes - 1})."
    )
    print(f"table      : {r['table']}")
    print(f"bar chart  : {r['bars']}")
    print(f"replay GIF : {r['gif']}  (strip of three frames: {r['strip']})")
    print("Full reproduction of Table 3: python -m sb3_pmc.reproduce (see README)")


if __name__ == "__main__":
    main()
