"""A small registry of env ids, in the spirit of ``gymnasium.make`` for PettingZoo envs.

PettingZoo has no registry of its own; rl-zoo style configs name envs by id, so
``make("FugitiveEscape-v0", **kwargs)`` builds the ParallelEnv registered under that id.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pettingzoo import ParallelEnv

_REGISTRY: dict[str, Callable[..., ParallelEnv]] = {}


def register(env_id: str, entry_point: Callable[..., ParallelEnv]) -> None:
    """Register ``entry_point`` (a ParallelEnv factory) under ``env_id``."""
    if env_id in _REGISTRY and _REGISTRY[env_id] is not entry_point:
        raise ValueError(f"env id {env_id!r} is already registered")
    _REGISTRY[env_id] = entry_point


def make(env_id: str, **kwargs: Any) -> ParallelEnv:
    """Build the ParallelEnv registered as ``env_id`` with ``kwargs``."""
    try:
        factory = _REGISTRY[env_id]
    except KeyError:
        raise ValueError(f"unknown env id {env_id!r}; registered: {sorted(_REGISTRY)}") from None
    return factory(**kwargs)


def registered_ids() -> list[str]:
    """All registered env ids."""
    return sorted(_REGISTRY)
