"""Scripted search teams (no learning) with the SB3 ``predict`` interface.

``make_team(name, env_or_config, seed)`` builds one by name: ``"random"`` (the random
dataset's policy), ``"heuristic"`` (the paper's pointwise / intercept / spiral heuristic) or
``"eed"`` (Kwa et al.'s exploration-exploitation dynamics). :class:`FilterGuidedTeam` drives
the searchers by a learned filter (the paper's PMC+Highest-Prob and PMC+Search ablations).
:class:`EvaderSplitTeam` plays any of them against several evaders (the searchers split
among the evaders by a balanced assignment). :class:`OracleTeam` is a reference, not a search team: told the evader's true position
(``needs_true_state``), it is built by the spec ``oracle`` of
:func:`sb3_pmc.evaluation.evaluation.resolve_team`, not by ``make_team``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.teams.base import ScriptedTeam, TeamObservation, dict_policy
from sb3_pmc.teams.eed import EEDTeam
from sb3_pmc.teams.filter_guided import FilterGuidedTeam
from sb3_pmc.teams.heuristic import HeuristicTeam, intercept_point
from sb3_pmc.teams.oracle import ORACLE_LABEL, OracleTeam
from sb3_pmc.teams.random_team import RandomTeam
from sb3_pmc.teams.split import EvaderSplitTeam
from sb3_pmc.teams.steering import Steering

TEAMS: dict[str, type[ScriptedTeam]] = {
    "random": RandomTeam,
    "heuristic": HeuristicTeam,
    "eed": EEDTeam,
}
TEAM_NAMES: tuple[str, ...] = tuple(TEAMS)

__all__ = [
    "ORACLE_LABEL",
    "TEAMS",
    "TEAM_NAMES",
    "EEDTeam",
    "EvaderSplitTeam",
    "FilterGuidedTeam",
    "HeuristicTeam",
    "OracleTeam",
    "RandomTeam",
    "ScriptedTeam",
    "Steering",
    "TeamObservation",
    "config_of",
    "dict_policy",
    "intercept_point",
    "make_team",
]


def config_of(env_or_config: Any) -> FugitiveConfig:
    """The :class:`FugitiveConfig` of an env, a wrapped env, a config or a kwargs mapping.

    :param env_or_config: a ``FugitiveConfig``, a mapping of env arguments, or an env with a
        ``config`` attribute (directly or on ``.unwrapped`` / ``.par_env`` / ``.env``).
    """
    if isinstance(env_or_config, FugitiveConfig):
        return env_or_config
    if isinstance(env_or_config, Mapping):
        return FugitiveConfig.from_kwargs(**env_or_config)
    seen = set()
    obj = env_or_config
    while obj is not None and id(obj) not in seen:
        seen.add(id(obj))
        config = getattr(obj, "config", None)
        if isinstance(config, FugitiveConfig):
            return config
        obj = next(
            (getattr(obj, a) for a in ("unwrapped", "par_env", "env", "aec_env") if hasattr(obj, a)),
            None,
        )
    raise TypeError(f"cannot find a FugitiveConfig in {type(env_or_config).__name__}")


def make_team(
    name: str, env_or_config: Any, seed: int | None = None, **kwargs: Any
) -> ScriptedTeam | EvaderSplitTeam:
    """Build a scripted team by name (for several evaders, one copy per evader, the searchers
    split among them: :class:`EvaderSplitTeam`).

    :param name: ``"random"``, ``"heuristic"`` or ``"eed"``.
    :param env_or_config: the env (or its config, or its keyword arguments).
    :param seed: seed of the team's generators.
    :param kwargs: further constructor arguments of the team class.
    :raises ValueError: an unknown name.
    """
    try:
        cls = TEAMS[name]
    except KeyError:
        raise ValueError(f"unknown team {name!r}; teams are {', '.join(TEAMS)}") from None
    config = config_of(env_or_config)
    if config.n_evaders > 1:
        return EvaderSplitTeam(config, seed, lambda one, s: cls(one, seed=s, **kwargs))
    return cls(config, seed=seed, **kwargs)
