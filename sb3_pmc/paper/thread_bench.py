"""How many torch threads the commands should use (``python -m sb3_pmc.bench threads``).

The networks of this project are small (64-256 units, batches of 48-256 rows). On such
tensors torch's intra-op threads cost more in hand-offs than they gain, and when another
process holds the other core (a second training run, as ``reproduce --jobs 2`` starts, or
any busy machine) a thread that waits for a descheduled partner stalls every operation.

Each workload runs in a fresh subprocess with ``torch.set_num_threads(T)`` for each
``T`` of ``--threads``, repeated ``--repeats`` times in interleaved order; the median
wall time is reported, and the ratio to one thread within the same run. ``--busy`` repeats
everything while one extra process spins on a core (a stand-in for a busy machine).

Workloads:

- ``sac``: the README's journey 4 (SAC with the frozen-filter extractor, 300 steps);
- ``maddpg``: MADDPG with the PMC extractor on an 8-copy VecEnv, 2,000 env steps of
  ``learn()`` (64-unit networks, batch 64);
- ``predict``: the shipped PMC(Heu)+MADDPG team acting on 2 evaluation episodes.
"""

from __future__ import annotations

import json
import multiprocessing
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the repository
FILTER = ROOT / "pretrained" / "pmc_heuristic.pt"
MODEL = ROOT / "pretrained" / "FugitiveEscape-v0.zip"
WORKLOADS = ("sac", "maddpg", "predict")


def _sac() -> None:
    import gymnasium
    from stable_baselines3 import SAC

    from sb3_pmc import FilterFeaturesExtractor
    from sb3_pmc.features.extractors import filter_features_kwargs

    single = gymnasium.make("sb3_pmc.evaluation.single_agent:FugitiveEscapeSingle-v0", agent="party_0")
    kwargs = filter_features_kwargs(FILTER, layout=single.unwrapped.layout)
    policy_kwargs = dict(features_extractor_class=FilterFeaturesExtractor, features_extractor_kwargs=kwargs)
    SAC("MlpPolicy", single, learning_starts=100, seed=0, policy_kwargs=policy_kwargs).learn(300)


def _maddpg() -> None:
    from sb3_pmc import MADDPG, FilterFeaturesExtractor
    from sb3_pmc.common.vec_env import make_parallel_vec_env
    from sb3_pmc.features.extractors import filter_features_kwargs

    venv = make_parallel_vec_env(n_copies=8, seed=0)
    policy_kwargs = dict(
        net_arch=[64, 64],
        features_extractor_class=FilterFeaturesExtractor,
        features_extractor_kwargs=filter_features_kwargs(FILTER, layout=venv.layout),
    )
    model = MADDPG(
        "MlpPolicy", venv, learning_starts=600, batch_size=64, buffer_size=60_000, seed=0,
        policy_kwargs=policy_kwargs,
    )  # fmt: skip
    model.learn(total_timesteps=venv.num_envs * 250)  # 250 VecEnv steps = 2,000 env steps
    venv.close()


def _predict() -> None:
    from sb3_pmc.evaluation.evaluation import evaluate_policy_episodes
    from sb3_pmc.maddpg.safe_load import load_maddpg

    model = load_maddpg(MODEL, device="cpu")
    evaluate_policy_episodes(model, n_episodes=2, progress=False)


def run_worker(workload: str, threads: int) -> float:
    """Run one workload in this process with ``threads`` torch threads; return seconds."""
    import torch

    torch.set_num_threads(threads)
    fn = {"sac": _sac, "maddpg": _maddpg, "predict": _predict}[workload]
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _spin(stop) -> None:  # pragma: no cover - runs in a child process
    while not stop.is_set():
        sum(range(10_000))


def _time_in_subprocess(workload: str, threads: int) -> float:
    out = subprocess.run(
        [sys.executable, "-m", "sb3_pmc.paper.thread_bench", workload, str(threads)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return float(json.loads(out.stdout.strip().splitlines()[-1])["seconds"])


def bench_threads(
    workloads: Sequence[str] = WORKLOADS,
    threads: Sequence[int] = (1, 2),
    repeats: int = 3,
    busy: bool = False,
    progress: bool = True,
) -> dict:
    """Median wall time of every workload at every thread count.

    :param workloads: names from :data:`WORKLOADS`.
    :param threads: torch thread counts to compare (the ratios are to the first).
    :param repeats: timed runs per (workload, threads), interleaved.
    :param busy: keep one extra process spinning on a core while timing.
    :param progress: show a progress bar.
    """
    from tqdm import tqdm

    for w in workloads:
        if w not in WORKLOADS:
            raise ValueError(f"unknown workload {w!r}; expected one of {', '.join(WORKLOADS)}")
    if repeats < 1 or not threads or min(threads) < 1:
        raise ValueError("repeats and every thread count must be >= 1")
    stop = multiprocessing.Event()
    spinner = multiprocessing.Process(target=_spin, args=(stop,), daemon=True) if busy else None
    if spinner is not None:
        spinner.start()
    times: dict[str, dict[int, list[float]]] = {w: {t: [] for t in threads} for w in workloads}
    jobs = [(w, t) for _ in range(repeats) for w in workloads for t in threads]
    try:
        for w, t in tqdm(jobs, desc="threads bench" + (" (busy)" if busy else ""), disable=not progress):
            times[w][t].append(_time_in_subprocess(w, t))
    finally:
        if spinner is not None:
            stop.set()
            spinner.join(5)
    result: dict = {"busy": busy, "repeats": repeats, "threads": list(threads), "workloads": {}}
    for w in workloads:
        medians = {t: statistics.median(v) for t, v in times[w].items()}
        base = medians[threads[0]]
        result["workloads"][w] = {
            str(t): {
                "median_s": medians[t],
                "runs_s": times[w][t],
                f"over_{threads[0]}_thread": medians[t] / base,
            }
            for t in threads
        }
    return result


def print_threads(result: dict) -> None:
    """One line per workload and thread count."""
    head = "busy machine (one core spinning)" if result["busy"] else "idle machine"
    print(f"{head}, median of {result['repeats']}:")
    first = result["threads"][0]
    for w, by_t in result["workloads"].items():
        for t, r in by_t.items():
            print(f"  {w:<8} {t} thread(s): {r['median_s']:7.2f} s  ({r[f'over_{first}_thread']:.2f}x)")


if __name__ == "__main__":
    # worker mode: python -m sb3_pmc.paper.thread_bench WORKLOAD THREADS
    seconds = run_worker(sys.argv[1], int(sys.argv[2]))
    print(json.dumps({"seconds": seconds}))
