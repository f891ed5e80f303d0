"""Benchmarks: ``python -m sb3_pmc.bench env``, ``... filters``, ``... train`` and ``... threads``.

``threads`` times small training and acting workloads at several torch thread counts, on
an idle and a busy machine (see :mod:`sb3_pmc.paper.thread_bench`): the measurement behind the
commands' default of one torch thread.

``train`` measures MADDPG training throughput (see :mod:`sb3_pmc.paper.train_bench`).

``filters`` fits every filter on the random and the heuristic dataset (PMC and FC with 3
seeds, the PMC ablation) and writes the paper's Tables 1 and 2 for our data, the ablation
and the split by time since the last detection (see :mod:`sb3_pmc.paper.filter_tables`). Each
finished fit leaves a record under ``results/filter_fits/``: run it again and it goes on
where it stopped (``--time-limit MINUTES`` stops starting new fits).

``env`` measures, each as the median of ``--repeats`` runs in one process:

- map construction: terrain + planner fields from scratch (caches cleared), and a second
  env of the same map (cached);
- the raw ParallelEnv with random actions (actions drawn beforehand, so only the env is
  timed), in env steps per second (one env step = all agents act once);
- an ``--copies``-copy SB3 VecEnv built by :func:`sb3_pmc.common.vec_env.make_parallel_vec_env`, in env steps
  per second (one VecEnv step = ``copies`` env steps), in-process.

Speeds are compared as ratios within one run (``vec / raw``). ``--out FILE`` also writes
the numbers as JSON with the command, git revision and machine.

``env --evaders 1 2 3`` also times the raw env with several evaders
(:func:`bench_evaders`): paired rounds, each count in turn on the same pre-drawn actions,
so a busy machine slows every count of a round alike; it reports each count's median env
steps/s and the median over rounds of its ratio to the first count's.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np


def _median_time(fn: Callable[[], object], repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def _run_raw(env, actions: np.ndarray, seed: int) -> None:
    """Reset ``env`` at ``seed`` and step it with the pre-drawn ``actions`` ``(steps, agents, 2)``,
    resetting whenever an episode ends."""
    env.reset(seed=seed)
    agents = env.possible_agents
    for a in actions:
        if not env.agents:
            env.reset()
        env.step({agent: a[j] for j, agent in enumerate(agents)})


def bench_env(steps: int = 20_000, copies: int = 8, repeats: int = 3, seed: int = 0) -> dict:
    """Construction time and steps per second of the raw env and of the VecEnv.

    :param steps: env steps per timed run of the raw env (VecEnv runs ``steps // copies``
        VecEnv steps, the same number of env steps).
    :param copies: env copies of the VecEnv.
    :param repeats: timed runs per figure (the median is reported).
    :param seed: seed of the episodes and of the random actions.
    """
    import fugitive_escape
    from fugitive_escape import planner, terrain

    def construct_cold() -> None:
        terrain.clear_cache()
        planner.clear_cache()
        fugitive_escape.parallel_env()

    cold, _ = _median_time(construct_cold, repeats)
    warm, _ = _median_time(fugitive_escape.parallel_env, repeats)

    env = fugitive_escape.parallel_env()
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(steps, len(env.possible_agents), 2))

    raw, raw_runs = _median_time(lambda: _run_raw(env, actions, seed), repeats)

    from sb3_pmc.common.vec_env import make_parallel_vec_env

    venv = make_parallel_vec_env(n_copies=copies, seed=seed)
    vec_steps = steps // copies
    vec_actions = rng.uniform(-1, 1, size=(vec_steps, venv.num_envs, 2)).astype(np.float32)

    def run_vec() -> None:
        venv.reset()
        for i in range(vec_steps):
            venv.step(vec_actions[i])

    vec, vec_runs = _median_time(run_vec, repeats)
    venv.close()
    raw_sps = steps / raw
    vec_sps = vec_steps * copies / vec
    return {
        "construct_cold_s": cold,
        "construct_cached_s": warm,
        "raw_env_steps_per_s": raw_sps,
        "raw_env_runs_s": raw_runs,
        "vec_env_copies": copies,
        "vec_env_steps_per_s": vec_sps,
        "vec_env_runs_s": vec_runs,
        "vec_over_raw": vec_sps / raw_sps,
        "steps_per_run": steps,
        "repeats": repeats,
    }


def print_env(r: dict) -> None:
    """Print :func:`bench_env`'s result, one line per measurement.

    :param r: the result.
    """
    print(f"map construction (cold, caches cleared): {r['construct_cold_s']:.3f} s (median)")
    print(f"map construction (cached map)          : {r['construct_cached_s'] * 1e3:.1f} ms (median)")
    print(f"raw ParallelEnv, random actions         : {r['raw_env_steps_per_s']:,.0f} env steps/s (median)")
    print(
        f"SB3 VecEnv, {r['vec_env_copies']} copies, in-process     : "
        f"{r['vec_env_steps_per_s']:,.0f} env steps/s (median), {r['vec_over_raw']:.2f}x raw"
    )


def bench_evaders(counts: list[int], steps: int = 2_000, rounds: int = 20, seed: int = 0) -> dict:
    """Raw ParallelEnv env steps per second for each evader count, in paired rounds.

    :param counts: evader counts (``n_evaders``), the first the reference of the ratios.
    :param steps: env steps per count and round.
    :param rounds: rounds (each times every count once, in turn).
    :param seed: seed of the episodes and of the random actions.
    :return: ``{"counts", "steps_per_round", "rounds", "steps_per_s": {count: median},
        "ratio_to_first": {count: median of the per-round ratios}}``.
    """
    import fugitive_escape

    envs = {n: fugitive_escape.parallel_env(n_evaders=n) for n in counts}
    agents = envs[counts[0]].possible_agents
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(steps, len(agents), 2))

    def run(env) -> float:
        t0 = time.perf_counter()
        _run_raw(env, actions, seed)
        return steps / (time.perf_counter() - t0)

    per_round = [{n: run(envs[n]) for n in counts} for _ in range(rounds)]
    return {
        "counts": list(counts),
        "steps_per_round": steps,
        "rounds": rounds,
        "steps_per_s": {n: statistics.median(r[n] for r in per_round) for n in counts},
        "ratio_to_first": {n: statistics.median(r[n] / r[counts[0]] for r in per_round) for n in counts},
    }


def print_evaders(r: dict) -> None:
    """Print :func:`bench_evaders`'s result, one line per evader count.

    :param r: the result.
    """
    first = r["counts"][0]
    for n in r["counts"]:
        print(
            f"raw ParallelEnv, {n} evader(s)            : {r['steps_per_s'][n]:,.0f} env steps/s (median), "
            f"{r['ratio_to_first'][n]:.2f}x {first} evader(s) (median paired ratio, {r['rounds']} rounds)"
        )
