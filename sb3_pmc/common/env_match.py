"""Which env kwargs a model was trained with, and refusing an env whose observations mean
something else (a leaf: stdlib only, no env import, so ``maddpg/`` may use it).

**The record.** A :class:`~sb3_pmc.maddpg.MADDPG` built on an env of
:func:`sb3_pmc.common.vec_env.make_parallel_vec_env` keeps ``model.env_kwargs``: every field
of that env's :class:`fugitive_escape.config.FugitiveConfig`, as JSON values (the VecEnv's
``env_kwargs``). It is a plain attribute, so SB3 writes it into the zip's ``data`` JSON as
JSON (no pickle: the safe loader reads it as it is), and it is set once, when the model is
built: loading, ``set_env`` and further training keep it (the model's features extractor
keeps the layout it was built for too).

**What is compared.** Only the fields that change what an observation means
(:data:`LAYOUT_KWARGS`): ``map_size`` (positions are divided by it), ``max_timesteps``
(times), ``evader_max_speed`` (velocities), ``n_search_parties`` and ``n_helicopters``
(the identity one-hot and the other searchers' offsets: which row is which searcher) and
``n_known_hideouts`` (the hideout offsets) and ``n_evaders`` (a detection block per evader) — the figures of
:meth:`fugitive_escape.observation.ObservationLayout.for_config`, the team split in two.
The detection factor, the map seed, the hideout candidates... change the episodes, not the
meaning of an observation: a model runs under them (``python -m sb3_pmc.generalisation``).

**Zips without the record** (saved before it existed, e.g. the shipped ``pretrained/`` ones)
are judged by the observation layout their features extractor records
(``policy_kwargs["features_extractor_kwargs"]["layout"]``, or the policy's legacy
``layout``): ``map_size``, ``max_timesteps``, ``evader_max_speed`` (its ``velocity_scale``),
``n_known_hideouts`` and the team size ``n_searchers`` (the split is not in a layout).

A mismatch is refused with :class:`EnvMismatchError` naming every differing kwarg with both
values, unless ``allow_env_mismatch=True`` (``--allow-env-mismatch`` of ``evaluate``,
``enjoy`` and ``train -i``), which runs it with a warning.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from collections.abc import Mapping
from typing import Any

#: the env kwargs that define what an observation means (see the module docstring)
LAYOUT_KWARGS = (
    "map_size",
    "max_timesteps",
    "evader_max_speed",
    "n_search_parties",
    "n_helicopters",
    "n_known_hideouts",
    # several evaders: one detection block each in the observation (layout obs-2)
    "n_evaders",
)
#: the flag of the commands that run a model under other values anyway
ALLOW_FLAG = "--allow-env-mismatch"
# a layout records the team size only
_TEAM = ("n_search_parties", "n_helicopters")
# how a message names the team size (what a user sets is its two parts)
_LABELS = {"n_searchers": "n_search_parties + n_helicopters"}


class EnvMismatchError(ValueError):
    """A model asked to run on an env whose observations mean something else than in the
    one it was trained on (the message names each kwarg and both values)."""


def plain_env_kwargs(config: Any) -> dict[str, Any]:
    """Every field of an env config dataclass (a ``FugitiveConfig``) as JSON values (tuples
    become lists): what a model records.

    :param config: a dataclass instance.
    """
    return json.loads(json.dumps(dataclasses.asdict(config)))


def env_kwargs_of(env: Any) -> dict[str, Any] | None:
    """The ``env_kwargs`` an env says it was built with (a VecEnv of
    ``make_parallel_vec_env``, through any SB3 wrapper); ``None`` for an env that says
    nothing."""
    try:
        kwargs = getattr(env, "env_kwargs", None)
    except Exception:  # a VecEnv in subprocess mode may refuse attribute look-ups
        return None
    return dict(kwargs) if isinstance(kwargs, Mapping) else None


def _from_layout(layout: Any) -> dict[str, Any] | None:
    try:
        return {
            "map_size": layout["map_size"],
            "max_timesteps": layout["max_timesteps"],
            "evader_max_speed": float(layout["velocity_scale"]),
            "n_known_hideouts": layout["n_known_hideouts"],
            "n_searchers": layout["n_searchers"],
            "n_evaders": layout.get("n_evaders", 1),  # a one-evader layout does not record it
        }
    except (AttributeError, KeyError, TypeError, ValueError):
        return None


def trained_env_kwargs(source: Any) -> dict[str, Any] | None:
    """What a model records of the env it was trained on: its ``env_kwargs``, or for a model
    saved before those were recorded, the figures of the observation layout its policy keeps
    (see the module docstring); ``None`` when it records neither.

    :param source: a zip's ``data`` JSON (:func:`sb3_pmc.maddpg.safe_load.read_data`) or a
        loaded model.
    """
    if isinstance(source, Mapping):
        record, policy_kwargs = source.get("env_kwargs"), source.get("policy_kwargs")
    else:
        record, policy_kwargs = getattr(source, "env_kwargs", None), getattr(source, "policy_kwargs", None)
    if isinstance(record, Mapping):
        return dict(record)
    if not isinstance(policy_kwargs, Mapping):
        return None
    extractor = policy_kwargs.get("features_extractor_kwargs")
    for layout in (
        extractor.get("layout") if isinstance(extractor, Mapping) else None,
        policy_kwargs.get("layout"),
    ):
        found = _from_layout(layout) if isinstance(layout, Mapping) else None
        if found is not None:
            return found
    return None


def _same(a: Any, b: Any) -> bool:
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in (a, b)):
        return float(a) == float(b)
    return a == b


def env_mismatches(trained: Mapping[str, Any], env: Mapping[str, Any]) -> list[tuple[str, Any, Any]]:
    """``(kwarg, trained value, env value)`` of every :data:`LAYOUT_KWARGS` that differs
    (the team size ``n_searchers`` when the record holds only that).

    :param trained: what the model records (:func:`trained_env_kwargs`).
    :param env: the env's kwargs (all fields: :func:`plain_env_kwargs`).
    """
    trained, env = dict(trained), dict(env)
    for side in (trained, env):
        side.setdefault("n_evaders", 1)  # records from before several evaders: one
        if "n_searchers" not in side and all(k in side for k in _TEAM):
            side["n_searchers"] = side["n_search_parties"] + side["n_helicopters"]
    keys = [k for k in LAYOUT_KWARGS if k in trained and k in env]
    if not any(k in trained for k in _TEAM):
        keys.append("n_searchers")
    return [
        (k, trained[k], env[k]) for k in keys if k in trained and k in env and not _same(trained[k], env[k])
    ]


def check_env_kwargs(
    trained: Mapping[str, Any] | None,
    env: Mapping[str, Any] | None,
    name: str,
    *,
    allow_env_mismatch: bool = False,
) -> list[tuple[str, Any, Any]]:
    """Refuse to run the model ``name`` on an env whose observations mean something else.

    :param trained: what the model records (:func:`trained_env_kwargs`; ``None``: nothing
        to check).
    :param env: the env's kwargs (``None``: nothing to check).
    :param name: the model, for the message (its path).
    :param allow_env_mismatch: warn instead of refusing.
    :return: the mismatches (:func:`env_mismatches`), empty when none.
    :raises EnvMismatchError: a mismatch, unless ``allow_env_mismatch``.
    """
    if trained is None or env is None:
        return []
    diffs = env_mismatches(trained, env)
    if not diffs:
        return diffs
    was = ", ".join(f"{_LABELS.get(k, k)}={v!r}" for k, v, _ in diffs)
    now = ", ".join(f"{_LABELS.get(k, k)}={v!r}" for k, _, v in diffs)
    if allow_env_mismatch:
        warnings.warn(
            f"{name} was trained with {was}, the env has {now}: run anyway (allow_env_mismatch)",
            UserWarning,
            stacklevel=2,
        )
        return diffs
    raise EnvMismatchError(
        f"{name} was trained with {was}, but the env has {now}: its observations mean something "
        f"else there (positions, times and velocities are scaled by these, the team size sets "
        f"the rows), so it would act on garbage; run it with the env kwargs it was trained with, "
        f"retrain it for these, or pass {ALLOW_FLAG} (allow_env_mismatch=True) to run it anyway"
    )
