"""Roll out one episode of a scripted search team and record the filter dataset rows.

Each episode is independent of the others: a fresh team seeded with the episode seed and
``env.reset(seed=episode seed)``, so a dataset is the same whatever the number of worker
processes or the order in which episodes are collected.

With several evaders (``n_evaders > 1``) an episode gives one-evader rows per evader (see
:mod:`sb3_pmc.data.dataset`): for evader ``e``, one row per step it plays (t = 0, and every
step it was in the game for, the one it reaches a hideout on included, as the one-evader
game records its last step), with the observations as the one-evader game shows them about
``e`` (:meth:`ObservationLayout.single_evader_view`) and ``e``'s own position, velocity and
detection; the rows go evader by evader (all of evader 0's steps, then evader 1's) and the
``evader`` array says whose they are.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import fugitive_escape
from sb3_pmc.teams import make_team


def rollout_episode(env, team, seed: int, max_steps: int | None = None) -> dict[str, np.ndarray]:
    """Run one episode and return its rows (see :mod:`sb3_pmc.data.dataset` for arrays).

    :param env: a ``fugitive_escape`` ParallelEnv.
    :param team: an object with SB3's ``predict`` over one copy's ``(n_agents, D)`` batch.
    :param seed: the episode seed.
    :param max_steps: cut the episode after this many steps (default: its natural end).
    """
    lay = env.layout
    agents = env.possible_agents
    size = env.config.map_size
    obs, infos = env.reset(seed=seed)
    rows: dict[str, list] = {k: [] for k in ("obs", "pos", "vel", "det", "t", "playing")}
    n_evaders = lay.n_evaders

    def record(obs: dict, info: dict) -> None:
        rows["obs"].append(np.stack([obs[a] for a in agents]))
        rows["pos"].append(info["evader_position"] / size)
        rows["vel"].append(info["evader_velocity"])
        rows["t"].append(info["t"])
        if n_evaders == 1:
            rows["det"].append(bool(info["detected_by"].any()))
        else:
            rows["det"].append(info["detected_by"].any(axis=1))
            rows["playing"].append(info["evader_in_game"].copy())

    record(obs, infos[agents[0]])
    episode_start = np.ones(1, dtype=bool)
    steps = 0
    while env.agents and (max_steps is None or steps < max_steps):
        batch = np.stack([obs[a] for a in agents])
        actions, _ = team.predict(batch, episode_start=episode_start, deterministic=True)
        episode_start = np.zeros(1, dtype=bool)
        obs, _, _, _, infos = env.step({a: actions[i] for i, a in enumerate(agents)})
        record(obs, infos[agents[0]])
        steps += 1
    if n_evaders > 1:
        return _per_evader_rows(lay, rows, seed)
    observations = np.stack(rows["obs"]).astype(np.float32)
    n = len(observations)
    return {
        "detection_fields": observations[:, 0, lay.detection_slice].copy(),
        "observations": observations,
        "evader_position": np.stack(rows["pos"]).astype(np.float32),
        "evader_velocity": np.stack(rows["vel"]).astype(np.float32),
        "detected": np.array(rows["det"], dtype=bool),
        "episode": np.full(n, seed, dtype=np.int64),
        "t": np.array(rows["t"], dtype=np.int32),
    }


def _per_evader_rows(lay, rows: dict[str, list], seed: int) -> dict[str, np.ndarray]:
    """One episode's rows of several evaders as one-evader rows, evader by evader (see the
    module docstring).

    :param lay: the env's (several-evader) layout.
    :param rows: the per-step records of :func:`rollout_episode`.
    :param seed: the episode seed.
    """
    one = lay.single_evader_layout()
    observations = np.stack(rows["obs"]).astype(np.float32)  # (steps, A, D)
    position, velocity = np.stack(rows["pos"]), np.stack(rows["vel"])  # (steps, E, 2)
    detected, t = np.stack(rows["det"]), np.array(rows["t"], dtype=np.int32)  # (steps, E), (steps,)
    # a row counts for e if e was in the game during the step that led to it (t = 0: all)
    in_game = np.stack(rows["playing"])
    plays = np.concatenate([np.ones((1, lay.n_evaders), dtype=bool), in_game[:-1]])
    parts = []
    for e in range(lay.n_evaders):
        steps = np.flatnonzero(plays[:, e])
        view = lay.single_evader_view(observations[steps], e)
        parts.append(
            {
                "detection_fields": view[:, 0, one.detection_slice].copy(),
                "observations": np.ascontiguousarray(view),
                "evader_position": position[steps, e].astype(np.float32),
                "evader_velocity": velocity[steps, e].astype(np.float32),
                "detected": detected[steps, e].astype(bool),
                "episode": np.full(len(steps), seed, dtype=np.int64),
                "t": t[steps],
                "evader": np.full(len(steps), e, dtype=np.int64),
            }
        )
    return concatenate(parts)


def collect_episodes(
    policy: str, seeds: list[int], env_kwargs: dict[str, Any] | None = None, max_steps: int | None = None
) -> dict[str, np.ndarray]:
    """Roll out ``policy`` on every seed in one process and concatenate the rows.

    :param policy: scripted team name (``random``, ``heuristic``, ``eed``).
    :param seeds: episode seeds.
    :param env_kwargs: env arguments.
    :param max_steps: per-episode step cap.
    """
    env = fugitive_escape.parallel_env(**(env_kwargs or {}))
    parts = [rollout_episode(env, make_team(policy, env.config, seed=s), s, max_steps) for s in seeds]
    return concatenate(parts)


def concatenate(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate per-episode row dicts in order."""
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
