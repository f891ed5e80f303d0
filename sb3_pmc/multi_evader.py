"""Several evaders at once: ``python -m sb3_pmc.multi_evader --teams heuristic eed
highest-prob:pretrained/pmc_heuristic.pt oracle pretrained/evaders2/FugitiveEscape-v0.zip``.

Every team on the same episodes for 1, 2 and 3 evaders, with how the searchers split; with
``--gif`` also a side-by-side replay of one 2-evader episode (legend included). The command
line only; the study and its outputs are documented in :mod:`sb3_pmc.paper.multi_evader`.
"""

from __future__ import annotations

import argparse

from sb3_pmc.common.cli import (
    add_num_threads_argument,
    check_output_file,
    exit_interrupted,
    set_num_threads,
    write_errors_exit,
)
from sb3_pmc.evaluation.evaluation import EVAL_SEED
from sb3_pmc.paper.multi_evader import COUNTS, DEFAULT_TEAMS, REFERENCE_TEAMS, run_study, write_study

PROG = "python -m sb3_pmc.multi_evader"
#: outside results/, so a trial run never replaces the committed study
DEFAULT_OUT = "runs/tables/multi_evader"


def _replay(specs: list[str], n_evaders: int, seed: int, gif: str) -> list:
    """A side-by-side replay of episode ``seed`` with ``n_evaders`` evaders (GIF + strip)."""
    from pathlib import Path

    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.evaluation.evaluation import resolve_team
    from sb3_pmc.paper.figures import side_by_side_replay

    config = FugitiveConfig.from_kwargs(n_evaders=n_evaders)
    teams = [resolve_team(spec, config, 0) for spec in specs]
    gif_path = Path(gif)
    strip = gif_path.with_name(gif_path.stem + "_strip.png")
    return list(
        side_by_side_replay(teams, seed, gif_path, strip, env_kwargs={"n_evaders": n_evaders}, every=4)
    )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument(
        "--teams",
        nargs="+",
        default=[*DEFAULT_TEAMS, *REFERENCE_TEAMS],
        help="team specs, as python -m sb3_pmc.evaluate takes them; a model plays the evader "
        "count it was trained for, and LABEL=A.zip,B.zip,C.zip pools several training seeds' models in one "
        "row (default: the scripted teams, PMC(Heu)+Highest-Prob and the oracle)",
    )
    p.add_argument("--counts", nargs="+", type=int, default=list(COUNTS), help="evader counts")
    p.add_argument("-n", "--episodes", type=int, default=50, help="episodes per team and count")
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="first episode seed")
    p.add_argument("--out", default=DEFAULT_OUT, help="writes OUT.{md,csv,json,png} (default: %(default)s)")
    p.add_argument(
        "--gif", default=None, help="also write this replay GIF (and its _strip.png) of one episode"
    )
    p.add_argument(
        "--gif-teams", nargs="+", default=None, help="the replay's teams (default: --teams' first two)"
    )
    p.add_argument("--gif-evaders", type=int, default=2, help="evaders in the replay (default: 2)")
    p.add_argument("--no-progress", action="store_true")
    add_num_threads_argument(p)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if min(args.counts) < 1 or args.gif_evaders < 1:
        p.error(f"evader counts must be >= 1, got --counts {args.counts} --gif-evaders {args.gif_evaders}")
    try:
        set_num_threads(args.num_threads)
        for suffix in (".md", ".csv", ".json", ".png"):  # before the work, not after it
            check_output_file(f"{args.out}{suffix}")
        if args.gif:
            check_output_file(args.gif)
        study = run_study(args.teams, args.counts, args.episodes, args.seed, progress=not args.no_progress)
    except (ValueError, OSError) as err:
        p.error(str(err))
    except KeyboardInterrupt:
        exit_interrupted("the study had not finished; nothing written")
    with write_errors_exit(PROG):
        for path in write_study(study, args.out):
            print(f"wrote {path}")
        if args.gif:
            try:
                paths = _replay(args.gif_teams or args.teams[:2], args.gif_evaders, args.seed, args.gif)
            except ValueError as err:
                p.error(str(err))
            for path in paths:
                print(f"wrote {path}")


if __name__ == "__main__":
    main()
