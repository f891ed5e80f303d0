"""Training throughput of MADDPG on the Fugitive Escape VecEnv (``python -m sb3_pmc.bench train``).

Measures, in one process on this CPU, for a PMC-filter MADDPG configuration:

- env steps per second of ``learn()`` with its gradient updates (after the buffer holds
  ``learning_starts`` transitions), the figure that bounds a training budget;
- the time of one gradient update (one joint critic + actor step of every agent), median
  over repeats;
- env steps per second of acting alone (VecEnv + policy, no updates), for reference.

The authors' setup (256-unit networks, batch 256, an update every env step) is also timed
per update, so the ratio between the two configurations is measured in the same run.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch as th

CPU_DEFAULT: dict[str, Any] = {
    "n_copies": 8,
    "net_arch": {"pi": [64, 64], "qf": [64, 64, 64]},
    "batch_size": 256,
    "train_freq_env_steps": 64,
    "gradient_steps": 2,
}
AUTHORS: dict[str, Any] = {"net_arch": {"pi": [256, 256], "qf": [256, 256, 256]}, "batch_size": 256}


def _model(
    venv, net_arch, batch_size: int, train_freq: int, gradient_steps: int, filter_path: str, seed: int
):
    from sb3_pmc.extractor import FilterFeaturesExtractor, filter_features_kwargs
    from sb3_pmc.maddpg import MADDPG

    return MADDPG(
        "MlpPolicy",
        venv,
        seed=seed,
        learning_starts=venv.num_envs * 50,
        batch_size=batch_size,
        buffer_size=venv.num_envs * 20_000,
        train_freq=train_freq,
        gradient_steps=gradient_steps,
        policy_kwargs={
            "net_arch": net_arch,
            "features_extractor_class": FilterFeaturesExtractor,
            "features_extractor_kwargs": filter_features_kwargs(filter_path, layout=venv.layout),
        },
    )


def _update_time(model, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.train(gradient_steps=1, batch_size=model.batch_size)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_train(
    env_steps: int = 20_000,
    threads: int = 1,
    seed: int = 0,
    filter_checkpoint: str | None = None,
    config: dict[str, Any] | None = None,
    update_repeats: int = 30,
) -> dict[str, Any]:
    """Throughput of MADDPG training with a PMC filter.

    :param env_steps: env steps of the timed ``learn()`` (after the warm-up).
    :param threads: torch threads (1 is fastest for these networks on 2 cores).
    :param seed: seed of the env and the model.
    :param filter_checkpoint: a PMC checkpoint (default: an untrained PMC; the cost does not
        depend on the weights).
    :param config: overrides of :data:`CPU_DEFAULT`.
    :param update_repeats: timed single updates per configuration.
    """
    from sb3_pmc.filters import PMCFilter
    from sb3_pmc.vec_env import make_vec_env

    cfg = {**CPU_DEFAULT, **(config or {})}
    old_threads = th.get_num_threads()
    th.set_num_threads(threads)
    try:
        venv = make_vec_env(n_copies=cfg["n_copies"], seed=seed)
        with tempfile.TemporaryDirectory() as tmp:
            path = filter_checkpoint
            if path is None:
                path = str(Path(tmp) / "pmc.pt")
                PMCFilter(venv.layout).save(path)
            vec_freq = max(1, round(cfg["train_freq_env_steps"] / cfg["n_copies"]))
            model = _model(
                venv, cfg["net_arch"], cfg["batch_size"], vec_freq, cfg["gradient_steps"], path, seed
            )
            n_agents = venv.n_agents
            model.learn(model.learning_starts + venv.num_envs)  # fill the buffer past learning_starts
            updates0 = model._n_updates
            t0 = time.perf_counter()
            model.learn(env_steps * n_agents, reset_num_timesteps=False)
            learn_s = time.perf_counter() - t0
            n_updates = model._n_updates - updates0
            update_s = _update_time(model, update_repeats)

            obs = venv.reset()
            steps = max(env_steps // (4 * cfg["n_copies"]), 1)
            t0 = time.perf_counter()
            for _ in range(steps):
                actions, _ = model.predict(obs, deterministic=True)
                obs, *_ = venv.step(actions)
            act_sps = steps * cfg["n_copies"] / (time.perf_counter() - t0)

            authors = _model(venv, AUTHORS["net_arch"], AUTHORS["batch_size"], 1, 1, path, seed)
            authors.learn(authors.learning_starts + venv.num_envs)
            authors_update_s = _update_time(authors, max(update_repeats // 3, 5))
        venv.close()
    finally:
        th.set_num_threads(old_threads)
    return {
        "config": cfg,
        "threads": threads,
        "env_steps": env_steps,
        "learn_env_steps_per_s": env_steps / learn_s,
        "updates_during_learn": n_updates,
        "update_ms": update_s * 1e3,
        "act_only_env_steps_per_s": act_sps,
        "authors_update_ms": authors_update_s * 1e3,
        # their schedule: one update per env step (with 1 copy), so env steps/s <= 1 / update time
        "authors_env_steps_per_s_bound": 1.0 / authors_update_s,
        "speedup_vs_authors": (env_steps / learn_s) * authors_update_s,
    }


def print_train(r: dict[str, Any]) -> None:
    """Human-readable summary of :func:`bench_train`."""
    c = r["config"]
    print(
        f"MADDPG + PMC filter, {c['n_copies']} env copies, nets {c['net_arch']}, batch {c['batch_size']}, "
        f"{c['gradient_steps']} updates every {c['train_freq_env_steps']} env steps, {r['threads']} torch thread(s)"
    )
    print(
        f"  training (with updates): {r['learn_env_steps_per_s']:,.0f} env steps/s ({r['updates_during_learn']} updates)"
    )
    print(f"  one gradient update    : {r['update_ms']:.1f} ms (median)")
    print(f"  acting only            : {r['act_only_env_steps_per_s']:,.0f} env steps/s")
    print(
        f"  authors' nets (256, batch 256), one update per env step: {r['authors_update_ms']:.1f} ms per update "
        f"-> at most {r['authors_env_steps_per_s_bound']:.0f} env steps/s; ours is {r['speedup_vs_authors']:.0f}x that"
    )
