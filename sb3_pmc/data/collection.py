"""Collect filter datasets: ``python -m sb3_pmc.collect --policy heuristic --episodes 300 --seed 0 --out DIR``.

Rolls out a scripted search team on episodes seeded ``seed, seed + 1, ...`` and writes, per
step, the filter inputs (detection fields), every searcher's observation, the true evader
position normalised to [0, 1], the episode id and the time, in the format of
:mod:`sb3_pmc.data.dataset`. Published scale: 300 training episodes (seeds 0-299) and 100
test episodes (seeds 500-599) per policy; keep train and test seeds disjoint.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from typing import Any

from tqdm import tqdm

from sb3_pmc.common.cli import ignore_sigint, sigint_deferred
from sb3_pmc.data.rollout import collect_episodes, concatenate

POLICIES = ("random", "heuristic", "eed")


def _worker(job: tuple[str, int, dict, int | None]) -> tuple[int, dict]:
    policy, seed, env_kwargs, max_steps = job
    return seed, collect_episodes(policy, [seed], env_kwargs, max_steps)


class CollectionInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`collect`; ``episodes`` maps the seed of every finished episode to
    its rows."""

    def __init__(self, episodes: dict[int, dict]) -> None:
        super().__init__(f"interrupted after {len(episodes)} finished episode(s)")
        self.episodes = episodes


def collect_by_seed(
    policy: str,
    seeds: list[int],
    env_kwargs: dict[str, Any] | None = None,
    workers: int = 1,
    max_steps: int | None = None,
    progress: bool = True,
) -> dict[int, dict]:
    """Roll out every seed (in ``workers`` processes); seed -> that episode's rows.

    :param policy: scripted team name.
    :param seeds: episode seeds.
    :param env_kwargs: env arguments.
    :param workers: worker processes (1: this process).
    :param max_steps: per-episode step cap, >= 1.
    :param progress: show a progress bar.
    :raises ValueError: ``max_steps`` below 1.
    :raises CollectionInterrupted: Ctrl-C; it holds the episodes finished before it (the
        workers ignore Ctrl-C, this process ends them).
    """
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1 (or None: the episode's natural end), got {max_steps}")
    env_kwargs = env_kwargs or {}
    jobs = [(policy, s, env_kwargs, max_steps) for s in seeds]
    results: dict[int, dict] = {}
    bar = tqdm(total=len(seeds), desc=f"collect {policy}", unit="episode", disable=not progress)
    pool = None
    try:
        if workers <= 1:
            for job in jobs:
                seed, rows = _worker(job)
                results[seed] = rows
                bar.update(1)
        else:
            ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
            with sigint_deferred():  # the workers ignore Ctrl-C; this process ends them
                pool = ctx.Pool(workers, initializer=ignore_sigint)
            for seed, rows in pool.imap_unordered(_worker, jobs):
                results[seed] = rows
                bar.update(1)
    except KeyboardInterrupt:
        raise CollectionInterrupted(results) from None
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
        bar.close()
    return results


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
    :param max_steps: per-episode step cap, >= 1.
    :param progress: show a progress bar.
    :raises ValueError: ``max_steps`` below 1.
    :raises CollectionInterrupted: Ctrl-C, with the episodes finished before it.
    """
    results = collect_by_seed(policy, seeds, env_kwargs, workers, max_steps, progress)
    return concatenate([results[s] for s in seeds])
