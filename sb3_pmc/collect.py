"""Collect filter datasets: ``python -m sb3_pmc.collect --policy heuristic --episodes 300 --seed 0 --out DIR``.

The command line only; the library behind it is :mod:`sb3_pmc.data.collection`. Ctrl-C
writes the episodes finished so far as a partial dataset (which loaders refuse); the same
command with ``--resume`` collects the missing episodes and writes the whole dataset, the
same as one uninterrupted run.

With ``--env-kwargs n_evaders:N`` (N > 1) each episode gives one-evader rows per evader
(each evader's view of the observations and its own true position), so the dataset is a
one-evader dataset that ``fit_filter`` fits and ``score_filter`` scores as any other; its
``evader`` array and ``n_evaders`` metadata say whose rows they are
(:mod:`sb3_pmc.data.dataset`).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.common.cli import (
    check_output_folder,
    exit_interrupted,
    parse_kwargs,
    sigint_ignored,
    write_errors_exit,
)
from sb3_pmc.data.collection import POLICIES, CollectionInterrupted, collect_by_seed
from sb3_pmc.data.dataset import (
    METADATA_FILE,
    PARTIAL_FIELD,
    DatasetError,
    load_dataset,
    save_dataset,
    split_episodes,
)
from sb3_pmc.data.rollout import concatenate

PROG = "python -m sb3_pmc.collect"


def _resume_command(argv: list[str]) -> str:
    """The command line that completes this collection: this one with ``--resume``."""
    args = [a for a in argv if a not in ("--overwrite", "--resume")]
    return shlex.join(["python", "-m", "sb3_pmc.collect", *args, "--resume"])


def _finished_episodes(out: Path, args, env_kwargs: dict, seeds: list[int]) -> dict[int, dict]:
    """The episodes of the partial dataset in ``out`` (``--resume``), checked against this
    command's arguments.

    :raises ValueError: ``out`` holds a complete dataset, or a partial one of other arguments.
    """
    dataset = load_dataset(out, allow_partial=True)
    partial = dataset.metadata.get(PARTIAL_FIELD)
    if partial is None:
        raise ValueError(f"--resume: {out} holds a complete dataset; nothing to resume")
    meta = dataset.metadata
    mine = {"policy": args.policy, "env_kwargs": env_kwargs, "seeds": seeds, "max_steps": args.max_steps}
    theirs = {"policy": meta["policy"], "env_kwargs": meta["env_kwargs"], "seeds": partial.get("seeds"),
              "max_steps": partial.get("max_steps")}  # fmt: skip
    for key, value in mine.items():
        if theirs[key] != value:
            shown = (lambda v: f"{v[0]}..{v[-1]}" if v else "none") if key == "seeds" else repr
            raise ValueError(
                f"--resume: the partial dataset in {out} was collected with {key} {shown(theirs[key])}, "
                f"this command has {shown(value)}; resume it with {partial.get('resume')}"
            )
    return split_episodes(dataset.arrays)


def _env_evaders(env_kwargs: dict) -> int:
    """The evader count of the env ``env_kwargs`` make, its arguments checked before any
    episode runs (a bad one would otherwise stop every worker with a traceback).

    :raises ValueError: ``env_kwargs`` do not make a valid env (the message names the flag).
    """
    try:
        return FugitiveConfig.from_kwargs(**env_kwargs).n_evaders
    except ValueError as err:
        raise ValueError(f"--env-kwargs: {err}") from None


def _is_partial(folder: Path) -> bool:
    """Whether ``folder``'s metadata says it is a partial dataset (unchecked otherwise)."""
    try:
        return PARTIAL_FIELD in json.loads((folder / METADATA_FILE).read_text())
    except (OSError, ValueError, TypeError):
        return False


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, choices=POLICIES)
    parser.add_argument("--episodes", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--out", required=True, help="dataset folder")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=None, help="per-episode step cap (>= 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument(
        "--resume", action="store_true", help="complete the partial dataset an interrupted run left in --out"
    )
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.workers < 1:
        parser.error("--episodes and --workers must be >= 1")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps must be >= 1 (leave it out for whole episodes), got {args.max_steps}")
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other")
    try:
        env_kwargs = parse_kwargs(args.env_kwargs)
    except argparse.ArgumentTypeError as err:
        parser.error(f"--env-kwargs: {err}")
    out = Path(args.out)
    seeds = list(range(args.seed, args.seed + args.episodes))
    resume = _resume_command(sys.argv[1:] if argv is None else list(argv))
    done: dict[int, dict] = {}
    try:
        n_evaders = _env_evaders(env_kwargs)
        check_output_folder(out)
        if args.resume and (out / METADATA_FILE).is_file():
            done = _finished_episodes(out, args, env_kwargs, seeds)
        elif out.exists() and any(out.iterdir()) and not args.overwrite:
            if _is_partial(out):
                parser.error(f"{out} holds a partial dataset; complete it with {resume}, or pass --overwrite")
            parser.error(f"{out} exists and is not empty; pass --overwrite to replace it")
    except (ValueError, DatasetError) as err:
        parser.error(str(err))
    except KeyboardInterrupt:
        exit_interrupted("before any episode ran; nothing written")
    todo = [s for s in seeds if s not in done]
    try:
        done.update(collect_by_seed(args.policy, todo, env_kwargs, args.workers, args.max_steps))
    except CollectionInterrupted as stop:
        done.update(stop.episodes)
        finished = [s for s in seeds if s in done]
        if not finished:
            exit_interrupted("no episode had finished; nothing written")
        with sigint_ignored(), write_errors_exit(PROG):
            save_dataset(
                out, concatenate([done[s] for s in finished]), env_kwargs, args.policy, finished,
                overwrite=True,
                extra_metadata={PARTIAL_FIELD: {"seeds": seeds, "max_steps": args.max_steps, "resume": resume}},
            )  # fmt: skip
        exit_interrupted(
            f"wrote the {len(finished)} finished episodes of {len(seeds)} to {out} as a partial dataset "
            f"(loaders refuse it); complete it with {resume}"
        )
    rows = concatenate([done[s] for s in seeds])
    with write_errors_exit(PROG):
        save_dataset(out, rows, env_kwargs, args.policy, seeds, overwrite=args.overwrite or args.resume)
    per_evader = f" (one-evader rows of each of {n_evaders} evaders)" if n_evaders > 1 else ""
    print(f"wrote {out}: {len(seeds)} episodes, {len(rows['t'])} rows{per_evader}")


if __name__ == "__main__":
    main()
