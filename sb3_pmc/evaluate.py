"""Evaluate search teams: ``python -m sb3_pmc.evaluate --teams heuristic eed random -n 50``.

The command line only; the library behind it is :mod:`sb3_pmc.evaluation.evaluation`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.common.cli import (
    add_num_threads_argument,
    check_output_file,
    check_output_folder,
    exit_interrupted,
    parse_kwargs,
    set_num_threads,
    sigint_ignored,
    write_errors_exit,
)
from sb3_pmc.common.env_match import ALLOW_FLAG
from sb3_pmc.common.provenance import atomic_write_all, comment_header, json_bytes, provenance
from sb3_pmc.evaluation.evaluation import (
    EVAL_SEED,
    EvaluationInterrupted,
    evaluate_teams,
    format_table,
    team_labels,
    to_csv,
)
from sb3_pmc.paper.table3_comparison import to_markdown
from sb3_pmc.teams import TEAM_NAMES

PROG = "python -m sb3_pmc.evaluate"
TEAM_SPECS = f"""team specs (--teams), one table row each:
  {", ".join(TEAM_NAMES):<24} a scripted team
  highest-prob:CKPT        a team guided by the filter checkpoint CKPT (e.g.
                           pretrained/pmc_heuristic.pt): every searcher drives to the
                           mean of the filter's most probable Gaussian
  filter-search:CKPT       the same filter: the searchers split among its Gaussians,
                           each circling its Gaussian's mean
  oracle                   a reference, NOT observation-only: every searcher is told
                           the evader's true position and drives there at full speed
  MODEL.zip                a trained MADDPG / MATD3 model
                           (e.g. pretrained/FugitiveEscape-v0.zip)
  MODEL.zip@CKPT           that model with the filter checkpoint CKPT read in place
                           of its own (same layout and mixture size)
  LABEL=SPEC               any of these, its row named LABEL (labels must differ)
"""


def build_parser() -> argparse.ArgumentParser:
    """The command line (the team specs in the epilog)."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=__doc__.splitlines()[0],
        epilog=TEAM_SPECS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--teams", nargs="+", required=True, metavar="SPEC", help="team specs (see below)")
    parser.add_argument("-n", "--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed")
    parser.add_argument("--team-seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=10, help="episodes run side by side")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    parser.add_argument(
        "--out",
        help="write OUT.json (every episode), OUT.csv and OUT.md (the table with its provenance), "
        "e.g. results/table3_nonlearning; Ctrl-C writes the teams finished so far, marked partial",
    )
    parser.add_argument("--render", metavar="DIR", help="save a GIF of each team's first episode")
    parser.add_argument(
        ALLOW_FLAG,
        action="store_true",
        help="evaluate a model zip under env kwargs it was not trained with that change what its "
        "observations mean (max_timesteps, team size, map size, known hideouts, evader top speed)",
    )
    add_num_threads_argument(parser)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    env_kwargs = _check_args(parser, args)
    rows, partial = _evaluate(args, env_kwargs)
    if rows:
        print()
        print(format_table(rows))
    written = _write_outputs(args, env_kwargs, rows, partial) if args.out and rows else ""
    if partial:
        kept = f"wrote the {len(rows)} finished team(s) to {written} (marked partial)" if written else (
            f"{len(rows)} team(s) had finished (table above); nothing written" if rows
            else "no team had finished; nothing written"
        )  # fmt: skip
        exit_interrupted(kept)
    if written:
        print(f"\nwrote {written}")
    for r in rows:
        if "gif" in r:
            print(f"GIF of {r['team']}'s first episode: {r['gif']}")


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict:
    """Check the flags, the team specs and the outputs before any episode runs; the env kwargs."""
    if args.episodes < 1 or args.batch < 1:
        parser.error("--episodes and --batch must be >= 1")
    try:
        set_num_threads(args.num_threads)
        env_kwargs = parse_kwargs(args.env_kwargs)
        team_labels(
            args.teams,
            FugitiveConfig.from_kwargs(**env_kwargs),
            0,
            allow_env_mismatch=args.allow_env_mismatch,
        )
        if args.out:  # before the work, not after it
            for suffix in (".json", ".csv", ".md"):
                check_output_file(f"{args.out}{suffix}")
        if args.render:
            check_output_folder(args.render, "--render")
    except (argparse.ArgumentTypeError, ValueError, OSError) as err:
        parser.error(str(err))
    except KeyboardInterrupt:
        exit_interrupted("before any episode ran; nothing written")
    return env_kwargs


def _evaluate(args: argparse.Namespace, env_kwargs: dict) -> tuple[list[dict], str | None]:
    """The rows of the teams evaluated, and the partial note if Ctrl-C stopped it (else ``None``)."""
    try:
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
    except EvaluationInterrupted as stop:
        return stop.rows, f"Partial: interrupted (Ctrl-C) after {len(stop.rows)} of {len(args.teams)} teams"
    return rows, None


def _write_outputs(args: argparse.Namespace, env_kwargs: dict, rows: list[dict], partial: str | None) -> str:
    """OUT.json, OUT.csv and OUT.md, all three or none; what was written, for the message."""
    with sigint_ignored(), write_errors_exit(PROG):
        prov = provenance()
        payload = {
            "provenance": prov,
            "episodes": args.episodes,
            "first_seed": args.seed,
            "env_kwargs": env_kwargs,
            **({"partial": partial, "teams_requested": args.teams} if partial else {}),
            "rows": rows,
        }
        head = comment_header(prov) + (f"# {partial}\n" if partial else "")
        atomic_write_all(  # the three or none: a full disk leaves the old ones as they were
            {
                Path(f"{args.out}.json"): json_bytes(payload),
                Path(f"{args.out}.csv"): (head + to_csv(rows)).encode(),
                Path(f"{args.out}.md"): to_markdown(rows, prov, note=partial).encode(),
            }
        )
    return f"{args.out}.json, {args.out}.csv and {args.out}.md"


if __name__ == "__main__":
    main()
