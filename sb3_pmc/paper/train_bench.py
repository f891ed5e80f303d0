"""Training throughput of MADDPG on the Fugitive Escape VecEnv (``python -m sb3_pmc.bench train``).

Measures, in one process on this CPU, for the default block of ``zoo_configs/maddpg.yml``
(MADDPG with the PMC(Heu) filter):

- env steps per second of ``learn()`` with its gradient updates (after the buffer holds
  ``learning_starts`` transitions), the figure that bounds a training budget;
- the time of one gradient update (one joint critic + actor step of every agent), median
  over repeats;
- env steps per second of acting alone (VecEnv + policy, no updates), for reference.

The authors' setup (256-unit networks, batch 256, an update every env step), the compact
critic input and the shared critic trunk (``critic_trunk: shared``) are also timed per
update on the same buffer, so the ratios between the configurations are measured in the
same run.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch as th

AUTHORS_NETS = {"pi": [256, 256], "qf": [256, 256, 256]}
DEFAULT_BLOCK = "FugitiveEscape-v0"  # the YAML's default: PMC(Heu)


def block_takes_filter(block_name: str) -> bool:
    """Whether a ``zoo_configs/maddpg.yml`` block's extractor is the ``filter`` variant (the
    only blocks the bench gives a filter checkpoint).

    :raises ValueError: no such block.
    """
    from sb3_pmc.zoo.config import load_config_file, select_block
    from sb3_pmc.zoo.experiment import DEFAULT_CONF

    block = select_block(load_config_file(DEFAULT_CONF), block_name, DEFAULT_CONF)
    extractor = (block.get("policy_kwargs") or {}).get("features_extractor") or {}
    return isinstance(extractor, dict) and extractor.get("variant") == "filter"


def _resolved(block_name: str, filter_path: str | None, overrides: dict[str, Any], venv):
    from sb3_pmc.zoo.config import (
        apply_overrides,
        load_config_file,
        resolve,
        select_block,
        validate_hyperparams,
    )
    from sb3_pmc.zoo.experiment import DEFAULT_CONF, agent_max_speeds

    block = select_block(load_config_file(DEFAULT_CONF), block_name, DEFAULT_CONF)
    if filter_path is not None:  # only blocks of the filter variant take one
        overrides = {"policy_kwargs.features_extractor.filter_checkpoint": filter_path, **overrides}
    block = apply_overrides(block, overrides)
    hp = validate_hyperparams(block, f"{DEFAULT_CONF} [{block_name}]")
    speeds = agent_max_speeds(hp.get("env_kwargs"))
    return hp, resolve(hp, venv.n_agents, venv.layout, 2, agent_speeds=speeds)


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
    block: str = DEFAULT_BLOCK,
    update_repeats: int = 30,
) -> dict[str, Any]:
    """Throughput of MADDPG training with the YAML's default PMC configuration.

    :param env_steps: env steps of the timed ``learn()`` (after the warm-up).
    :param threads: torch threads (1 is fastest for these networks on 2 cores).
    :param seed: seed of the env and the model.
    :param filter_checkpoint: a PMC checkpoint for a block of the filter variant (default:
        an untrained PMC; the cost does not depend on the weights).
    :param block: the ``zoo_configs/maddpg.yml`` block to time (any variant: a block without
        a filter gets none).
    :param update_repeats: timed single updates per configuration.
    :raises ValueError: no such block, or ``filter_checkpoint`` for a block without a filter.
    """
    takes_filter = block_takes_filter(block)
    if filter_checkpoint is not None and not takes_filter:
        raise ValueError(
            f"--filter {filter_checkpoint}: block {block} has no filter (its variant is not filter)"
        )
    old_threads = th.get_num_threads()
    th.set_num_threads(threads)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = filter_checkpoint
            if path is None and takes_filter:
                path = str(Path(tmp) / "pmc.pt")
            hp, resolved, venv, model = _bench_model(
                block, path, filter_checkpoint is None and takes_filter, seed
            )
            learn_s, n_updates = _time_learn(model, venv, env_steps)
            update_s = _update_time(model, update_repeats)
            act_sps = _act_speed(model, venv, max(env_steps // (4 * resolved.n_envs), 1), resolved.n_envs)
            variants = _variant_update_times(block, path, venv, model, seed, update_repeats)
            update_s = _update_time(model, update_repeats)  # again, interleaved: the ratio is fair
        venv.close()
    finally:
        th.set_num_threads(old_threads)
    authors_update_s, compact_update_s, trunk_update_s = variants
    return {
        "block": block,
        "variant": hp.get("policy_kwargs", {}).get("features_extractor", {}).get("variant"),
        "config": {k: hp[k] for k in ("n_envs", "batch_size", "train_freq", "gradient_steps") if k in hp}
        | {"net_arch": hp.get("policy_kwargs", {}).get("net_arch")},
        "threads": threads,
        "env_steps": env_steps,
        "learn_env_steps_per_s": env_steps / learn_s,
        "updates_during_learn": n_updates,
        "update_ms": update_s * 1e3,
        "act_only_env_steps_per_s": act_sps,
        "compact_critic_update_ms": compact_update_s * 1e3,
        "compact_critic_speedup": update_s / compact_update_s,
        "shared_trunk_update_ms": trunk_update_s * 1e3,
        "shared_trunk_speedup": update_s / trunk_update_s,
        "authors_update_ms": authors_update_s * 1e3,
        # their schedule: one update per env step, so env steps/s <= 1 / update time
        "authors_env_steps_per_s_bound": 1.0 / authors_update_s,
        "speedup_vs_authors": (env_steps / learn_s) * authors_update_s,
    }


def _bench_model(block: str, path: str | None, make_filter: bool, seed: int) -> tuple[dict, Any, Any, Any]:
    """The block resolved (an untrained PMC saved at ``path`` first if ``make_filter``), its
    VecEnv and its model with the buffer filled past ``learning_starts``."""
    from sb3_pmc.common.vec_env import make_parallel_vec_env
    from sb3_pmc.filters import PMCFilter
    from sb3_pmc.maddpg import MADDPG

    probe = make_parallel_vec_env(n_copies=1, seed=seed)
    if make_filter:
        PMCFilter(probe.layout).save(path)
    hp, resolved = _resolved(block, path, {}, probe)
    probe.close()
    venv = make_parallel_vec_env(n_copies=resolved.n_envs, env_kwargs=resolved.env_kwargs, seed=seed)
    model = MADDPG(env=venv, seed=seed, **resolved.model_kwargs)
    model.learn(model.learning_starts + venv.num_envs)  # fill the buffer past learning_starts
    return hp, resolved, venv, model


def _time_learn(model, venv, env_steps: int) -> tuple[float, int]:
    """Seconds of ``env_steps`` env steps of ``learn()`` and the updates done in them."""
    updates0 = model._n_updates
    t0 = time.perf_counter()
    model.learn(env_steps * venv.n_agents, reset_num_timesteps=False)
    return time.perf_counter() - t0, model._n_updates - updates0


def _act_speed(model, venv, steps: int, n_envs: int) -> float:
    """Env steps per second of acting alone (deterministic ``predict`` and ``step``)."""
    obs = venv.reset()
    t0 = time.perf_counter()
    for _ in range(steps):
        actions, _ = model.predict(obs, deterministic=True)
        obs, *_ = venv.step(actions)
    return steps * n_envs / (time.perf_counter() - t0)


def _variant_update_times(
    block: str, path: str | None, venv, model, seed: int, update_repeats: int
) -> tuple[float, float, float]:
    """Seconds of one update of the authors' networks and batch, of the compact critic input
    and of a shared critic trunk, each on the model's buffer."""
    from stable_baselines3.common.logger import configure

    from sb3_pmc.maddpg import MADDPG

    def variant_update_s(overrides: dict[str, Any], repeats: int) -> float:
        """One update of the block with ``overrides``, on the model's buffer."""
        _, cfg = _resolved(block, path, overrides, venv)
        other = MADDPG(env=venv, seed=seed, **cfg.model_kwargs)
        other.replay_buffer = model.replay_buffer
        other.set_logger(configure(None, []))  # train() logs; learn() was never called
        other.num_timesteps = model.num_timesteps  # past actor_learning_starts, as the model
        return _update_time(other, repeats)

    # the authors' networks and batch, timed per update on the same buffer contents
    authors = variant_update_s(
        {"policy_kwargs.net_arch": AUTHORS_NETS, "batch_size": 256}, max(update_repeats // 3, 5)
    )
    # the compact critic input (each shared field once)
    compact = variant_update_s({"policy_kwargs.critic_input": "compact"}, update_repeats)
    # heads on one observation trunk shared by the agents (critic_trunk: shared)
    trunk = variant_update_s({"policy_kwargs.critic_trunk": "shared"}, update_repeats)
    return authors, compact, trunk


def print_train(r: dict[str, Any]) -> None:
    """Human-readable summary of :func:`bench_train`."""
    c = r["config"]
    what = (
        "MADDPG + PMC filter"
        if r.get("variant", "filter") == "filter"
        else f"MADDPG, {r['variant']} observations"
    )
    print(
        f"{what} ({r['block']}), {c['n_envs']} env copies, nets {c['net_arch']}, batch {c['batch_size']}, "
        f"{c['gradient_steps']} updates every {c['train_freq']} env steps, {r['threads']} torch thread(s)"
    )
    print(
        f"  training (with updates): {r['learn_env_steps_per_s']:,.0f} env steps/s ({r['updates_during_learn']} updates)"
    )
    print(f"  one gradient update    : {r['update_ms']:.1f} ms (median)")
    print(
        f"  with the compact critic: {r['compact_critic_update_ms']:.1f} ms "
        f"({r['compact_critic_speedup']:.2f}x faster, same buffer)"
    )
    if "shared_trunk_update_ms" in r:
        print(
            f"  with a shared critic trunk: {r['shared_trunk_update_ms']:.1f} ms "
            f"({r['shared_trunk_speedup']:.2f}x faster, same buffer)"
        )
    print(f"  acting only            : {r['act_only_env_steps_per_s']:,.0f} env steps/s")
    print(
        f"  authors' nets (256, batch 256), one update per env step: {r['authors_update_ms']:.1f} ms per update "
        f"-> at most {r['authors_env_steps_per_s_bound']:.0f} env steps/s; ours is {r['speedup_vs_authors']:.0f}x that"
    )
