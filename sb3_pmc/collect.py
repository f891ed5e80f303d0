"""Collect filter datasets: ``python -m sb3_pmc.collect --policy heuristic --episodes 300 --seed 0 --out DIR``.

Rolls out a scripted search team on episodes seeded ``seed, seed + 1, ...`` and writes, per
step, the filter inputs (detection fields), every searcher's observation, the true evader
position normalised to [0, 1], the episode id and the time, in the format of
:mod:`sb3_pmc.data.dataset`. Published scale: 300 training episodes (seeds 0-299) and 100
test episodes (seeds 500-599) per policy; keep train and test seeds disjoint.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
from typing import Any

from tqdm import tqdm

from sb3_pmc.cli import parse_kwargs
from sb3_pmc.data.dataset import save_dataset
from sb3_pmc.data.rollout import collect_episodes, concatenate

POLICIES = ("random", "heuristic", "eed")


def _worker(job: tuple[str, int, dict, int | None]) -> tuple[int, dict]:
    policy, seed, env_kwargs, max_steps = job
    return seed, collect_episodes(policy, [seed], env_kwargs, max_steps)


def collect(
    policy: str,
    seeds: list[int],
    env_kwargs: dict[str, Any] | None = None,
    workers: int = 1,
    max_steps: int | None = None,
    progress: bool = True,
) -> dict:
    """Roll out every seed (in ``workers`` processes) and return the rows in seed order.

    :param policy: scripted team name.
    :param seeds: episode seeds.
    :param env_kwargs: env arguments.
    :param workers: worker processes (1: this process).
    :param max_steps: per-episode step cap.
    :param progress: show a progress bar.
    """
    env_kwargs = env_kwargs or {}
    jobs = [(policy, s, env_kwargs, max_steps) for s in seeds]
    results: dict[int, dict] = {}
    bar = tqdm(total=len(seeds), desc=f"collect {policy}", unit="episode", disable=not progress)
    if workers <= 1:
        for job in jobs:
            seed, rows = _worker(job)
            results[seed] = rows
            bar.update(1)
    else:
        ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
        with ctx.Pool(workers) as pool:
            for seed, rows in pool.imap_unordered(_worker, jobs):
                results[seed] = rows
                bar.update(1)
    bar.close()
    return concatenate([results[s] for s in seeds])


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
