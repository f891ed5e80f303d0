"""Digests of whole one-evader episodes, to show ``n_evaders=1`` plays the game of before.

Each case is an env configuration, a policy and seeds; each episode is played from
``reset(seed=seed)`` to its end and reduced to sha256 digests of its observations, rewards,
terminations, truncations and infos (reset and every step, every agent, every byte of every
array, floats exactly), with its length and summed reward for a reader; each case also records its observation
layout (``to_dict``: version, fields) and a digest of its spaces.

``tests/data/single_evader_reference.json`` was written by running this file against the
code from before evaders could be several (commit e0b4f5a, the env of ``/work/base``)::

    PYTHONPATH=<that checkout>:<that checkout>/envs python tests/single_evader_reference.py \\
        tests/data/single_evader_reference.json

``tests/test_multi_evader.py`` plays the same episodes on today's env (with the default and
with ``n_evaders=1`` passed) and compares every digest.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from collections.abc import Callable
from typing import Any

import numpy as np

#: (name, env kwargs, policy, seeds); "chase" heads for the true evader (detections,
#: evasion, giving up), "random" acts at random (episodes end at a hideout)
CASES: tuple[tuple[str, dict, str, tuple[int, ...]], ...] = (
    ("default_random", {}, "random", (0, 1, 2, 3, 4)),
    ("default_chase", {}, "chase", (0, 1, 2)),
    (
        "variant_chase",
        {"n_helicopters": 2, "n_known_hideouts": 2, "detection_factor": 7.0, "max_timesteps": 600},
        "chase",
        (5, 6),
    ),
    ("truncated_no_start_camera", {"max_timesteps": 120, "camera_at_evader_start": False}, "chase", (7, 8)),
)


class _Digest:
    """A sha256 of values fed in order: arrays by dtype, shape and bytes, floats exactly."""

    def __init__(self) -> None:
        self.h = hashlib.sha256()

    def add(self, value: Any) -> None:
        h = self.h
        if isinstance(value, dict):
            h.update(b"{")
            for key in sorted(value):
                h.update(repr(key).encode())
                self.add(value[key])
            h.update(b"}")
        elif isinstance(value, list | tuple):
            h.update(f"[{len(value)}".encode())
            for v in value:
                self.add(v)
        elif isinstance(value, np.ndarray):
            h.update(f"a{value.dtype.str}{value.shape}".encode())
            h.update(np.ascontiguousarray(value).tobytes())
        elif isinstance(value, bool | np.bool_):
            h.update(b"T" if value else b"F")
        elif isinstance(value, float | np.floating):
            h.update(b"f" + float(value).hex().encode())
        elif isinstance(value, int | np.integer):
            h.update(b"i" + str(int(value)).encode())
        elif isinstance(value, str):
            h.update(b"s" + value.encode())
        else:
            raise TypeError(f"cannot digest {type(value).__name__}")

    def hexdigest(self) -> str:
        return self.h.hexdigest()


def _policy(name: str, env, rng: np.random.Generator) -> Callable[[dict], dict[str, np.ndarray]]:
    if name == "random":
        return lambda infos: {a: rng.uniform(-1, 1, size=2).astype(np.float32) for a in env.agents}

    def chase(infos: dict) -> dict[str, np.ndarray]:
        target = np.asarray(next(iter(infos.values()))["evader_position"], dtype=np.float64)
        target = target.reshape(-1, 2)[0]  # the first evader (the only one here)
        out = {}
        for i, a in enumerate(env.agents):
            d = target - env.world.positions[i]
            out[a] = (d / max(np.hypot(*d), 1e-9) + rng.normal(0, 0.3, size=2)).astype(np.float32)
        return out

    return chase


def episode_digest(make_env: Callable[..., Any], kwargs: dict, policy: str, seed: int) -> dict:
    """Play one episode of ``make_env(**kwargs)`` with ``policy`` from ``reset(seed=seed)``.

    :return: ``{"length", "reward_sum", "observations", "rewards", "terminations",
        "truncations", "infos"}``, the last five sha256 hex digests.
    """
    env = make_env(**kwargs)
    rng = np.random.default_rng(10_000 + seed)
    act = _policy(policy, env, rng)
    digests = {k: _Digest() for k in ("observations", "rewards", "terminations", "truncations", "infos")}
    obs, infos = env.reset(seed=seed)
    digests["observations"].add(obs)
    digests["infos"].add(infos)
    length, reward_sum = 0, 0.0
    while env.agents:
        obs, rewards, terminations, truncations, infos = env.step(act(infos))
        for key, value in zip(digests, (obs, rewards, terminations, truncations, infos), strict=True):
            digests[key].add(value)
        length += 1
        reward_sum += sum(rewards.values())
    env.close()
    return {"length": length, "reward_sum": reward_sum} | {k: d.hexdigest() for k, d in digests.items()}


def layout_record(make_env: Callable[..., Any], kwargs: dict) -> dict:
    """The observation layout of ``make_env(**kwargs)`` (its ``to_dict``) and a digest of its
    agents' observation and action spaces (bounds, shapes, dtypes)."""
    env = make_env(**kwargs)
    spaces = _Digest()
    for agent in env.possible_agents:
        for space in (env.observation_space(agent), env.action_space(agent)):
            spaces.add([agent, space.low, space.high, str(space.dtype)])
    return {"layout": env.layout.to_dict(), "spaces": spaces.hexdigest()}


def reference(make_env: Callable[..., Any]) -> dict[str, dict[str, dict]]:
    """Every case's layout and episodes: ``{case: {"layout": layout_record(...), str(seed):
    episode_digest(...), ...}}``."""
    return {
        name: {"layout": layout_record(make_env, kwargs)}
        | {str(seed): episode_digest(make_env, kwargs, policy, seed) for seed in seeds}
        for name, kwargs, policy, seeds in CASES
    }


def main(argv: list[str]) -> None:
    if len(argv) != 1:
        raise SystemExit("usage: single_evader_reference.py OUT.json")
    import fugitive_escape

    data = {
        "source": "fugitive_escape before n_evaders (e0b4f5a)",
        "cases": reference(fugitive_escape.parallel_env),
    }
    out = argv[0]
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(out)), suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1, sort_keys=True)
        f.write("\n")
    os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
    os.replace(tmp, out)


if __name__ == "__main__":
    main(sys.argv[1:])
