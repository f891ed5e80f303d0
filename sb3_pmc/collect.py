"""Collect filter datasets: ``python -m sb3_pmc.collect --policy heuristic --episodes 300 --seed 0 --out DIR``.

The command line only; the library behind it is :mod:`sb3_pmc.data.collection`.
"""

from __future__ import annotations

import argparse

from sb3_pmc.common.cli import parse_kwargs
from sb3_pmc.data.collection import (
    POLICIES,
    collect,
)
from sb3_pmc.data.dataset import save_dataset


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_pmc.collect", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, choices=POLICIES)
    parser.add_argument("--episodes", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--out", required=True, help="dataset folder")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=None, help="per-episode step cap")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.workers < 1:
        parser.error("--episodes and --workers must be >= 1")
    try:
        env_kwargs = parse_kwargs(args.env_kwargs)
    except argparse.ArgumentTypeError as err:
        parser.error(f"--env-kwargs: {err}")
    from pathlib import Path

    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        parser.error(f"{out} exists and is not empty; pass --overwrite to replace it")
    seeds = list(range(args.seed, args.seed + args.episodes))
    rows = collect(args.policy, seeds, env_kwargs, args.workers, args.max_steps)
    save_dataset(out, rows, env_kwargs, args.policy, seeds, overwrite=args.overwrite)
    print(f"wrote {out}: {len(seeds)} episodes, {len(rows['t'])} rows")


if __name__ == "__main__":
    main()
