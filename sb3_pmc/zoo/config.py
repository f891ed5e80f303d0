"""The schema of ``zoo_configs/maddpg.yml`` and its translation into :class:`MADDPG` arguments.

The file follows rl-baselines3-zoo's format: one top-level block per experiment, named
``<env id>`` or ``<env id>-<variant>`` (e.g. ``FugitiveEscape-v0-BaseObs``); top-level
keys starting with ``_`` only hold YAML anchors and are not blocks. It is read with
``yaml.safe_load`` and never passed to ``eval()``: every key is checked against
:data:`HYPERPARAMS` (an unknown key, a typo or a wrong type is a :class:`ValueError` that
names the key and suggests the closest allowed one), and classes are named by dotted path
and imported only if the path is in :data:`ALLOWED_CLASSES`. Values follow the rules of
:mod:`sb3_pmc.common.schema`, shared with the filter-fitting config (numbers, integers,
booleans; a number written as a string, such as PyYAML's ``1e-3``, is that number).

The default files ship inside the package (``sb3_pmc.zoo_configs``, the repository's
top-level ``zoo_configs/`` folder); :func:`default_config_path` finds them, in a source
checkout, an editable install or a wheel alike.

Units: ``n_timesteps``, ``learning_starts``, ``buffer_size`` and ``train_freq`` are *env
steps* (one step of one env copy). :func:`resolve` converts them: the first three times
``n_agents`` (SB3 counts one row per agent), ``train_freq`` into VecEnv steps
``max(1, round(train_freq / n_envs))`` (each VecEnv step is ``n_envs`` env steps); a
``train_freq`` of ``[k, episode]`` means ``k`` finished copy-episodes (SB3: ``k * n_agents``
rows).

Exploration noise: ``noise_type`` and ``noise_std`` (the amplitude: a Normal noise's std,
or the output scale of ``ou-discrete``, the authors' discrete OU process of
:mod:`sb3_pmc.maddpg.noise` with ``noise_theta`` and ``noise_sigma``); ``lin_<number>``
decays it to 0 over ``noise_decay_fraction`` of training; ``noise_per_agent: speed`` gives
agent ``i`` the amplitude times ``min_speed / max_speed_i``. ``normalize_rewards: true``
samples each agent's reward z-normalised over the stored transitions
(:class:`~sb3_pmc.maddpg.buffers.JointReplayBuffer`).

Filter checkpoints: a missing ``data/filters/pmc_heuristic.pt`` (relative to the working
folder; the default fitting path of the shipped filter) is replaced by the repository's
``pretrained/pmc_heuristic.pt`` (:func:`locate_filter_checkpoint`); any other missing
checkpoint is refused with the ``collect`` and ``fit_filter`` commands that make it
(:func:`make_filter_command`). ``policy_kwargs.optimizer_kwargs`` are checked against the
optimiser's constructor (a number default takes a number, ``eps: 1e-5`` included).
"""

from __future__ import annotations

import copy
import difflib
import importlib
import importlib.resources
import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_pmc.common.schedules import LinearSchedule
from sb3_pmc.common.schema import (
    Param,
    boolean,
    check_keys,
    choice,
    fail,
    int_list,
    integer,
    number,
    number_from_string,
    optional,
    real,
    type_name,
)

#: Dotted class paths a config may name, and what each may be used for.
ALLOWED_CLASSES: dict[str, str] = {
    "torch.nn.ReLU": "activation",
    "torch.nn.Tanh": "activation",
    "torch.nn.ELU": "activation",
    "torch.nn.LeakyReLU": "activation",
    "torch.nn.SiLU": "activation",
    "torch.nn.GELU": "activation",
    "torch.optim.Adam": "optimizer",
    "torch.optim.AdamW": "optimizer",
    "torch.optim.RMSprop": "optimizer",
    "torch.optim.SGD": "optimizer",
    "sb3_pmc.features.extractors.FilterFeaturesExtractor": "features_extractor",
    "sb3_pmc.features.extractors.BaseObsFeaturesExtractor": "features_extractor",
    "sb3_pmc.features.extractors.DetectionsFeaturesExtractor": "features_extractor",
    # their paths before the moves (sb3_pmc.extractor, then sb3_pmc.common.extractors)
    "sb3_pmc.extractor.FilterFeaturesExtractor": "features_extractor",
    "sb3_pmc.common.extractors.FilterFeaturesExtractor": "features_extractor",
    "sb3_pmc.common.extractors.BaseObsFeaturesExtractor": "features_extractor",
    "sb3_pmc.common.extractors.DetectionsFeaturesExtractor": "features_extractor",
    "stable_baselines3.common.noise.NormalActionNoise": "noise",
    "stable_baselines3.common.noise.OrnsteinUhlenbeckActionNoise": "noise",
    "sb3_pmc.maddpg.noise.DiscreteOUActionNoise": "noise",
}
#: ``noise_type`` short names (the zoo's, and ``ou-discrete``: the authors' OU noise) and
#: the class each stands for.
NOISE_TYPES: dict[str, str] = {
    "normal": "stable_baselines3.common.noise.NormalActionNoise",
    "ornstein-uhlenbeck": "stable_baselines3.common.noise.OrnsteinUhlenbeckActionNoise",
    "ou-discrete": "sb3_pmc.maddpg.noise.DiscreteOUActionNoise",
}
#: the extractor of each observation variant, unless the block names a ``class``
DEFAULT_EXTRACTORS: dict[str, str] = {
    "base": "sb3_pmc.features.extractors.BaseObsFeaturesExtractor",
    "detections": "sb3_pmc.features.extractors.DetectionsFeaturesExtractor",
    "filter": "sb3_pmc.features.extractors.FilterFeaturesExtractor",
}
#: ``--algo`` presets applied over the YAML block (before ``-params``). MATD3 = MADDPG with
#: TD3's twin critics, target policy smoothing and delayed actor updates.
ALGO_PRESETS: dict[str, dict[str, Any]] = {
    "maddpg": {},
    "matd3": {"policy_kwargs.n_critics": 2, "policy_delay": 2, "target_policy_noise": 0.2},
}
_LIN = re.compile(r"^lin_(.+)$")


# -- value checkers: (value, key) -> normalised value, or ValueError naming the key ----------
# The generic ones (numbers, integers, booleans, choices...) are sb3_pmc.common.schema's, shared
# with the filter-fitting config; these are the ones only this file has.


def _schedule(positive: bool) -> Callable[[Any, str], float | str]:
    """A number, or ``lin_<number>`` (kept as the string; :func:`parse_schedule` builds it)."""

    def check(value: Any, key: str) -> float | str:
        if isinstance(value, str) and number_from_string(value) is None:
            parse_schedule(value, key)
            return value
        x = number(value, key)  # a number string ("1e-3") is saved as the number
        if x < 0 or (positive and x == 0):
            raise fail(key, f"must be {'> 0' if positive else '>= 0'}, got {x}")
        return x

    return check


def parse_schedule(value: float | str, key: str = "learning_rate") -> float | LinearSchedule:
    """A constant, or the :class:`LinearSchedule` of ``"lin_<start>"`` (``start -> 0``).

    :param value: a number (or a number string, :mod:`sb3_pmc.common.schema`) or ``"lin_<number>"``.
    :param key: the config key, for the error message.
    :raises ValueError: anything else.
    """
    if isinstance(value, str) and number_from_string(value) is not None:
        return number_from_string(value)
    if isinstance(value, str):
        m = _LIN.match(value.strip())
        # the <number> follows the schema's rule for numbers written as strings
        start = number_from_string(m.group(1)) if m else None
        if start is None or start < 0:
            raise fail(key, f"expected a number or lin_<number> (e.g. lin_5e-4), got {value!r}")
        return LinearSchedule(start, 0.0)
    return float(value)


def _allowed_class(group: str | None) -> Callable[[Any, str], str]:
    """A dotted class path of ``group`` in :data:`ALLOWED_CLASSES` (``None``: any group)."""

    def check(value: Any, key: str) -> str:
        if not isinstance(value, str):
            raise fail(key, f"expected a dotted class path, got {type_name(value)} {value!r}")
        allowed = [path for path, g in ALLOWED_CLASSES.items() if group is None or g == group]
        if value not in allowed:
            close = difflib.get_close_matches(value, allowed, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise fail(key, f"class {value!r} is not in the allow-list{hint}; allowed: {', '.join(allowed)}")
        return value

    return check


def resolve_class(path: str, key: str = "class") -> type:
    """Import the class at dotted ``path``, only if it is in :data:`ALLOWED_CLASSES`.

    :param path: e.g. ``"torch.nn.ReLU"``.
    :param key: the config key, for the error message.
    :raises ValueError: a path outside the allow-list.
    """
    if path not in ALLOWED_CLASSES:
        _allowed_class(None)(path, key)  # raises, listing the allow-list
    module, _, name = path.rpartition(".")
    return getattr(importlib.import_module(module), name)


def _noise_type(value: Any, key: str) -> str | None:
    if value is None or value in NOISE_TYPES:
        return value
    if isinstance(value, str) and value in ALLOWED_CLASSES:
        return _allowed_class("noise")(value, key)
    choices = [*NOISE_TYPES, *(p for p, g in ALLOWED_CLASSES.items() if g == "noise")]
    close = difflib.get_close_matches(str(value), choices, n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise fail(key, f"unknown noise type {value!r}{hint}; choose from {', '.join(choices)} or null")


def _warmup(value: Any, key: str) -> str | None:
    """``warmup``: null (SB3's uniform random actions), ``policy``, a scripted team's name, or
    a filter-guided team ``highest-prob:CHECKPOINT`` / ``filter-search:CHECKPOINT`` (without
    ``:CHECKPOINT``: the block's own filter, :func:`warmup_with_block_filter`)."""
    from sb3_pmc.evaluation.evaluation import FILTER_MODES
    from sb3_pmc.teams import TEAM_NAMES

    if value is None or value == "policy" or value in TEAM_NAMES or value in FILTER_MODES:
        return value
    if isinstance(value, str):
        mode, sep, path = value.partition(":")
        if sep and mode in FILTER_MODES and path and not path.endswith(".zip"):
            return value
    choices = ["policy", *TEAM_NAMES, *FILTER_MODES, *(f"{m}:CHECKPOINT" for m in FILTER_MODES)]
    close = difflib.get_close_matches(str(value), choices, n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise fail(key, f"unknown warm-up team {value!r}{hint}; choose null, {', '.join(choices)}")


def _train_freq(value: Any, key: str) -> int | list:
    if isinstance(value, list | tuple):
        if len(value) != 2 or value[1] not in ("step", "episode"):
            raise fail(key, f"expected an integer or [integer, step|episode], got {value!r}")
        return [integer(1)(value[0], key), value[1]]
    return integer(1)(value, key)


def _net_arch(value: Any, key: str) -> list[int] | dict[str, list[int]]:
    if isinstance(value, dict):
        check_keys(value, {"pi", "qf"}, key)
        missing = {"pi", "qf"} - set(value)
        if missing:
            raise fail(key, f"needs both pi and qf, missing {', '.join(sorted(missing))}")
        return {k: int_list(v, f"{key}.{k}") for k, v in value.items()}
    return int_list(value, key)


def _plain_mapping(value: Any, key: str) -> dict[str, Any]:
    """A mapping of names to plain YAML scalars or lists of them."""
    if not isinstance(value, dict):
        raise fail(key, f"expected a mapping, got {type_name(value)} {value!r}")
    for k, v in value.items():
        items = v if isinstance(v, list) else [v]
        if not isinstance(k, str) or not all(
            isinstance(x, bool | int | float | str) or x is None for x in items
        ):
            raise fail(f"{key}.{k}", f"expected a number, string, boolean or a list of them, got {v!r}")
    return dict(value)


def _env_kwargs(value: Any, key: str) -> dict[str, Any]:
    value = _plain_mapping(value, key)
    from fugitive_escape.config import FugitiveConfig

    try:  # the env's own check names the bad argument and lists the valid ones
        FugitiveConfig.from_kwargs(**value)
    except (TypeError, ValueError) as err:
        raise fail(key, str(err)) from None
    return value


def _features_extractor(value: Any, key: str) -> dict[str, Any]:
    from sb3_pmc.features.extractors import VARIANTS

    if not isinstance(value, dict):
        raise fail(
            key, f"expected a mapping like {{variant: filter, filter_checkpoint: PATH}}, got {value!r}"
        )
    check_keys(value, {"variant", "filter_checkpoint", "class", *FILTER_OPTIONS}, key)
    out = dict(value)
    if "variant" not in out:
        raise fail(key, f"needs a variant: one of {', '.join(VARIANTS)}")
    out["variant"] = choice(*VARIANTS)(out["variant"], f"{key}.variant")
    for name, check in FILTER_OPTIONS.items():
        if name in out:
            out[name] = check(out[name], f"{key}.{name}")
            if out["variant"] != "filter":
                raise fail(f"{key}.{name}", f"only variant filter takes it, not {out['variant']!r}")
    if "class" in out:
        out["class"] = _allowed_class("features_extractor")(out["class"], f"{key}.class")
    checkpoint = out.get("filter_checkpoint")
    if out["variant"] == "filter":
        if not isinstance(checkpoint, str) or not checkpoint:
            raise fail(
                f"{key}.filter_checkpoint", f"variant filter needs a checkpoint path, got {checkpoint!r}"
            )
    elif checkpoint is not None:
        raise fail(f"{key}.filter_checkpoint", f"only variant filter uses a filter, not {out['variant']!r}")
    return out


#: Options of the filter variant that let the actor lead (departures, see the extractor).
LEAD_OPTIONS: dict[str, Callable[[Any, str], Any]] = {
    "append_last_detection": boolean,
    "offset_unit": optional(real(0.0, lo_open=True)),
    # with offset_unit: tanh of each component (the default) or of the length, direction kept
    "offset_squash": optional(choice("component", "radial")),
    # a residual actor on a scripted prior (resolve() fills in the agents' speeds)
    "prior_action": optional(choice("top_gaussian")),
}

#: Every option of the filter variant: the lead options, and where the filter's weights
#: come from (``random``: no warm-start data, for ``online_filter``)
FILTER_OPTIONS: dict[str, Callable[[Any, str], Any]] = {
    **LEAD_OPTIONS,
    "filter_init": choice("checkpoint", "random"),
}

POLICY_KWARGS: dict[str, Callable[[Any, str], Any]] = {
    "net_arch": _net_arch,
    "activation_fn": _allowed_class("activation"),
    "n_critics": integer(1),
    "share_parameters": boolean,
    "share_features_extractor": boolean,
    "optimizer_class": _allowed_class("optimizer"),
    "optimizer_kwargs": _plain_mapping,
    "features_extractor": _features_extractor,
    "critic_input": choice("concat", "compact"),
    # heads on one observation trunk shared by the agents (a departure; SharedTrunkQ)
    "critic_trunk": choice(None, "shared"),
    # residual actors: the residual's bound beta and how prior + residual becomes an action
    # (the learning issue's bounded residual; MultiAgentActor)
    "residual_scale": real(0.0, 2.0, lo_open=True),
    "residual_squash": choice("clip", "disc", "disc_st"),
    "residual_per_agent": choice("equal", "speed"),
    # layer norm in the critics' hidden layers (a departure for high replay ratios)
    "critic_layer_norm": boolean,
}


def _online_filter(value: Any, key: str) -> dict[str, Any] | None:
    """``online_filter``: null, or a mapping of :mod:`sb3_pmc.maddpg.online_filter` options
    (numbers written as strings count as numbers, as everywhere in the config)."""
    from sb3_pmc.maddpg.online_filter import DEFAULTS, check_options

    if value is None:
        return None
    if not isinstance(value, dict):
        raise fail(key, f"expected a mapping of options or null, got {value!r}")
    check_keys(value, set(DEFAULTS), key)
    out = {}
    for name, v in value.items():
        if name in ("batch_size", "gradient_steps", "accept_rows"):
            out[name] = integer(1)(v, f"{key}.{name}")
        elif name == "accept_every":
            out[name] = integer(0)(v, f"{key}.{name}")
        elif name == "max_grad_norm":
            out[name] = optional(real(0.0, lo_open=True))(v, f"{key}.{name}")
        elif name == "rehearsal":
            if v is not None and not (isinstance(v, str) and v):
                raise fail(f"{key}.{name}", f"expected a dataset folder or null, got {v!r}")
            out[name] = v
        elif name == "rehearsal_fraction":
            out[name] = real(0.0, 1.0, lo_open=True, hi_open=True)(v, f"{key}.{name}")
        else:
            out[name] = real(0.0, lo_open=name == "learning_rate")(v, f"{key}.{name}")
    try:
        check_options(out)
    except ValueError as err:
        raise fail(key, str(err)) from None
    return out


def _policy_kwargs(value: Any, key: str) -> dict[str, Any]:
    if isinstance(value, str):
        raise fail(
            key,
            "must be a YAML mapping (e.g. {net_arch: [64, 64]}), not a string: strings are never eval()ed",
        )
    if not isinstance(value, dict):
        raise fail(key, f"expected a mapping, got {type_name(value)} {value!r}")
    check_keys(value, set(POLICY_KWARGS), key)
    out = {k: POLICY_KWARGS[k](v, f"{key}.{k}") for k, v in value.items()}
    if "optimizer_kwargs" in out:
        optimizer = out.get("optimizer_class", DEFAULT_OPTIMIZER)
        out["optimizer_kwargs"] = _optimizer_kwargs(
            out["optimizer_kwargs"], optimizer, f"{key}.optimizer_kwargs"
        )
    return out


#: SB3's optimiser when ``policy_kwargs`` names no ``optimizer_class``
DEFAULT_OPTIMIZER = "torch.optim.Adam"


def _optimizer_kwargs(value: dict[str, Any], optimizer: str, key: str) -> dict[str, Any]:
    """``optimizer_kwargs`` checked against the arguments of the optimiser's constructor.

    Each argument takes what its default's type says (:mod:`sb3_pmc.common.schema`'s rules, so
    ``eps: 1e-5``, a string to PyYAML, is the number 1e-05): a number default a number (a
    float: ``weight_decay``'s default 0 does not make it an integer), a boolean default
    ``true``/``false``, a tuple default (``betas``) a list of as many numbers, a ``None``
    default (``foreach``, ``fused``) ``true``/``false``/``null``. ``lr`` is
    ``learning_rate``'s, ``params`` SB3's: both refused.

    :raises ValueError: an unknown argument (with the closest one), ``lr``, or a bad value.
    """
    import inspect

    params = {
        name: p.default
        for name, p in inspect.signature(
            resolve_class(optimizer, "policy_kwargs.optimizer_class")
        ).parameters.items()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and name != "params"
    }
    if "lr" in value:
        raise fail(f"{key}.lr", "the learning rate is the block's learning_rate, not an optimizer argument")
    check_keys(value, set(params) - {"lr"}, key)
    out = {}
    for name, v in value.items():
        default, where = params[name], f"{key}.{name}"
        if isinstance(default, bool) or default is None:
            out[name] = (boolean if isinstance(default, bool) else optional(boolean))(v, where)
        elif isinstance(default, int | float):
            out[name] = number(v, where)
        elif isinstance(default, tuple):
            if not isinstance(v, list) or len(v) != len(default):
                raise fail(where, f"expected a list of {len(default)} numbers, got {type_name(v)} {v!r}")
            out[name] = [number(x, f"{where}[{i}]") for i, x in enumerate(v)]
        else:  # no rule for this argument's type: as given
            out[name] = v
    return out


#: Every key a block may hold. Step counts are env steps.
HYPERPARAMS: dict[str, Param] = {
    "n_timesteps": Param(integer(1), None, "env steps of training (x n_agents = SB3 total_timesteps)"),
    "policy": Param(choice("MlpPolicy"), "MlpPolicy", "the policy class alias"),
    "policy_kwargs": Param(_policy_kwargs, None, "a YAML mapping (see POLICY_KWARGS)"),
    "n_envs": Param(integer(1), 1, "env copies in the VecEnv"),
    "env_kwargs": Param(_env_kwargs, None, "arguments of the env"),
    "learning_rate": Param(_schedule(positive=True), None, "a number or lin_<number>"),
    "buffer_size": Param(integer(1), 200_000, "replay capacity in env steps (x n_agents rows)"),
    "learning_starts": Param(
        integer(0), 1_000, "env steps before updates (of uniform random actions, or warmup's)"
    ),
    "actor_learning_starts": Param(
        integer(0), 0, "env steps before the first actor update (the critic learns alone until then)"
    ),
    "residual_alpha": Param(
        optional(real(0.0, lo_open=True)),
        None,
        "residual actors: TD3+BC-style weight of Q against the residual's size, or null",
    ),
    "bc_alpha": Param(
        optional(real(0.0, lo_open=True)),
        None,
        "plain actors: TD3+BC's weight of Q against the distance to the buffer's actions, or null",
    ),
    "n_steps": Param(
        integer(1),
        1,
        "n-step returns for the critics' targets (SB3's TD3 n_steps, in the joint buffer; 1: one-step)",
    ),
    "bc_steps": Param(
        integer(0),
        0,
        "behaviour-cloning actor steps on the buffer (a scripted warmup's actions) before the first update",
    ),
    "warmup": Param(
        _warmup,
        None,
        "how to act before learning_starts: null (uniform random), policy, or a scripted team "
        "(heuristic, eed, random, highest-prob:CHECKPOINT, filter-search:CHECKPOINT); noise added",
    ),
    "action_rule": Param(
        choice(None, "unit_disc"),
        None,
        "null, or unit_disc: the critics learn on the action the env executes (norm > 1 scaled to 1)",
    ),
    "batch_size": Param(integer(1), None, "joint transitions per update"),
    "train_freq": Param(_train_freq, 1, "env steps between updates, or [k, episode]"),
    "gradient_steps": Param(integer(1), None, "updates per train_freq"),
    "gamma": Param(real(0.0, 1.0), None, "discount"),
    "tau": Param(real(0.0, 1.0, lo_open=True), None, "Polyak coefficient"),
    "policy_delay": Param(integer(1), None, "critic updates per actor update (TD3; 1 for MADDPG)"),
    "target_policy_noise": Param(real(0.0), None, "target smoothing noise (TD3; 0 for MADDPG)"),
    "target_noise_clip": Param(real(0.0), None, "clip of the target smoothing noise"),
    "max_grad_norm": Param(optional(real(0.0, lo_open=True)), None, "gradient-norm clip or null"),
    "noise_type": Param(
        _noise_type, None, "normal, ornstein-uhlenbeck, ou-discrete (the authors'), an allowed class or null"
    ),
    "noise_std": Param(
        _schedule(positive=False),
        None,
        "noise scale (normal: the std; ou-discrete: the output scale): a number or lin_<number>",
    ),
    "noise_decay_fraction": Param(
        real(0.0, 1.0, lo_open=True), None, "lin_ noise reaches 0 after this share of training"
    ),
    # |1 - theta| < 1 keeps the discrete process stationary; above 1 it overshoots the mean
    "noise_theta": Param(real(0.0, 1.0, lo_open=True), 0.15, "ou-discrete: mean reversion per step"),
    "noise_sigma": Param(real(0.0, lo_open=True), 15.0, "ou-discrete: the process's sigma"),
    "noise_per_agent": Param(
        choice("equal", "speed"),
        "equal",
        "equal: one noise scale; speed: x min_speed / max_speed_i (the same in cells per step)",
    ),
    "normalize_rewards": Param(
        boolean, False, "sample each agent's reward z-normalised over the stored transitions"
    ),
    "online_filter": Param(
        _online_filter,
        None,
        "fit the extractor's filter during training on the true evader positions: a mapping "
        "of options ({} for the defaults: learning_rate, batch_size, gradient_steps, "
        "weight_decay, max_grad_norm) or null (frozen)",
    ),
    "privileged_critic": Param(
        boolean,
        False,
        "the critics (never the actors) also read the evader's true position and velocity from "
        "the env's infos at training time",
    ),
}
#: the noise keys that only ``noise_type: ou-discrete`` takes
OU_DISCRETE_KEYS = ("noise_theta", "noise_sigma")


def validate_hyperparams(block: Mapping[str, Any], where: str = "config") -> dict[str, Any]:
    """Check a block against :data:`HYPERPARAMS` and return a normalised copy.

    Class paths and ``lin_`` strings stay strings (the copy is what ``config.yml`` saves);
    :func:`resolve` builds the objects.

    :param block: one block of the YAML file, after overrides.
    :param where: e.g. ``"zoo_configs/maddpg.yml [FugitiveEscape-v0-BaseObs]"``, prefixed to
        every error.
    :raises ValueError: an unknown key (with the closest allowed one), a wrong type or value,
        a class outside :data:`ALLOWED_CLASSES`, ``noise_std`` without ``noise_type`` or the
        other way round, a noise key the noise type does not take (:func:`_check_noise_keys`),
        or no ``n_timesteps``.
    """
    try:
        if not isinstance(block, Mapping):
            raise ValueError(f"a block must be a mapping of keys, got {type_name(block)}")
        check_keys(block, set(HYPERPARAMS), "")
        out = {k: HYPERPARAMS[k].check(v, k) for k, v in block.items()}
        if "n_timesteps" not in out:
            raise fail("n_timesteps", "missing (give it in the block or with -n)")
        if (out.get("noise_type") is None) != (out.get("noise_std") is None):
            raise fail("noise_std", "noise_type and noise_std go together (both, or neither / null)")
        if "noise_decay_fraction" in out and not isinstance(out.get("noise_std"), str):
            raise fail("noise_decay_fraction", "only applies to a decaying noise_std: lin_<number>")
        _check_noise_keys(out)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    return out


def noise_class_path(noise_type: str) -> str:
    """The dotted class path of a ``noise_type`` (a short name or an allowed class path)."""
    return NOISE_TYPES.get(noise_type, noise_type)


def _check_noise_keys(hp: Mapping[str, Any]) -> None:
    """The noise keys that depend on ``noise_type``.

    :raises ValueError: ``noise_theta`` / ``noise_sigma`` without ``noise_type: ou-discrete``,
        ``noise_per_agent`` without a noise, or ``speed`` with SB3's Ornstein-Uhlenbeck noise.
    """
    noise_type = hp.get("noise_type")
    path = None if noise_type is None else noise_class_path(noise_type)
    for key in OU_DISCRETE_KEYS:
        if key in hp and path != NOISE_TYPES["ou-discrete"]:
            raise fail(key, f"only applies to noise_type: ou-discrete, not {noise_type!r}")
    if "noise_per_agent" in hp:
        if path is None:
            raise fail("noise_per_agent", "needs a noise_type (and noise_std)")
        scalable = (NOISE_TYPES["normal"], NOISE_TYPES["ou-discrete"])
        if hp["noise_per_agent"] == "speed" and path not in scalable:
            # SB3's OU noise has no output scale to multiply: its sigma feeds its state
            raise fail(
                "noise_per_agent", f"speed works with noise_type normal or ou-discrete, not {noise_type!r}"
            )


# -- files, blocks, overrides -----------------------------------------------------------------
#: The package holding the default YAML files (setup.cfg maps it to the top-level zoo_configs/).
CONFIG_PACKAGE = "sb3_pmc.zoo_configs"
#: The default file of each ``--algo`` (MATD3 is MADDPG's file with a preset) and of the filters.
DEFAULT_CONFIGS: dict[str, str] = {"maddpg": "maddpg.yml", "matd3": "maddpg.yml", "filters": "filters.yml"}


def default_config_path(name: str = "maddpg") -> Path:
    """The default YAML file of ``name``, shipped as package data (:data:`CONFIG_PACKAGE`).

    Found with :mod:`importlib.resources` in an installed wheel. Where no
    ``sb3_pmc.zoo_configs`` can be imported -- the source tree on ``sys.path``, or an
    editable install (setuptools' editable finder serves only mapped folders that have an
    ``__init__.py``) -- ``sb3_pmc`` is the repository's own folder, and the repository's
    top-level ``zoo_configs/`` next to it is used.

    :param name: an ``--algo`` (``"maddpg"``, ``"matd3"``) or ``"filters"``.
    :return: the file's path (it may be missing in a broken install: callers check).
    :raises ValueError: an unknown ``name``.
    """
    if name not in DEFAULT_CONFIGS:
        raise ValueError(f"no default config for {name!r}; known: {', '.join(DEFAULT_CONFIGS)}")
    try:
        root = importlib.resources.files(CONFIG_PACKAGE)
    except ModuleNotFoundError:  # a source checkout: sb3_pmc/ and zoo_configs/ side by side
        root = Path(__file__).resolve().parents[2] / "zoo_configs"
    path = root / DEFAULT_CONFIGS[name]
    if not isinstance(path, Path):  # e.g. a zipped install: the callers need a real file
        raise RuntimeError(f"{CONFIG_PACKAGE} is not on the file system ({path!r}); install sb3-pmc unzipped")
    return path


def load_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """The blocks of a YAML config (``yaml.safe_load``; ``_``-prefixed anchor holders dropped).

    :raises ValueError: not found, not valid YAML, or not a mapping of blocks.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"cannot read the config file {str(path)!r}: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of blocks (env id -> hyperparameters)")
    return {str(k): v for k, v in data.items() if not str(k).startswith("_")}


def select_block(blocks: Mapping[str, Any], name: str, path: str | os.PathLike = "config") -> dict[str, Any]:
    """A deep copy of block ``name``.

    :raises ValueError: no such block (with the closest names).
    """
    if name not in blocks:
        close = difflib.get_close_matches(name, list(blocks), n=3, cutoff=0.5)
        hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        raise ValueError(f"{path}: no block {name!r}{hint}; blocks: {', '.join(blocks)}")
    block = blocks[name]
    if not isinstance(block, dict):
        raise ValueError(f"{path} [{name}]: a block must be a mapping of keys, got {type_name(block)}")
    return copy.deepcopy(block)


def apply_overrides(block: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``block`` with ``overrides`` applied; a dotted key (``policy_kwargs.n_critics``) sets one
    nested entry, a plain key replaces the whole value (the zoo's ``-params``).

    :raises ValueError: a dotted key whose parent is not a mapping.
    """
    out = copy.deepcopy(dict(block))
    for key, value in overrides.items():
        parts = str(key).split(".")
        node = out
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ValueError(f"cannot set {key!r}: {'.'.join(parts[: i + 1])!r} is not a mapping")
            node = child
        node[parts[-1]] = copy.deepcopy(value)
    return out


# -- resolution into MADDPG arguments ---------------------------------------------------------
@dataclass
class ResolvedConfig:
    """What the training loop needs, in SB3's units.

    :param n_envs: env copies.
    :param n_agents: agents per copy.
    :param n_timesteps: env steps of training.
    :param total_timesteps: SB3 ``total_timesteps`` (agent rows).
    :param env_kwargs: the env's arguments.
    :param model_kwargs: keyword arguments of :class:`MADDPG` (without env, seed, device...).
    :param noise_schedule: the exploration-noise scale schedule, if it decays.
    :param noise_decay_fraction: share of training over which it reaches its end value.
    :param filter_checkpoint: the filter checkpoint of a ``filter`` variant, else ``None``.
    """

    n_envs: int
    n_agents: int
    n_timesteps: int
    total_timesteps: int
    env_kwargs: dict[str, Any]
    model_kwargs: dict[str, Any]
    noise_schedule: LinearSchedule | None = None
    noise_decay_fraction: float = 1.0
    filter_checkpoint: str | None = None
    _plain: dict[str, Any] = field(default_factory=dict, repr=False)

    def describe(self) -> dict[str, Any]:
        """The SB3-level arguments as plain YAML types (classes and objects as strings)."""
        return copy.deepcopy(self._plain)


def env_steps_to_sb3(hp: Mapping[str, Any], n_agents: int) -> dict[str, Any]:
    """The unit conversion alone: env-step counts of ``hp`` -> SB3's.

    :param hp: a validated block (:func:`validate_hyperparams`).
    :param n_agents: agents per env copy.
    :return: ``total_timesteps``, ``learning_starts``, ``actor_learning_starts``, ``buffer_size`` (agent rows) and
        ``train_freq`` (VecEnv steps, or ``(k * n_agents, "episode")``).
    """
    n_envs = hp.get("n_envs", HYPERPARAMS["n_envs"].default)
    train_freq = hp.get("train_freq", HYPERPARAMS["train_freq"].default)
    if isinstance(train_freq, list):
        k, unit = train_freq
        # SB3 counts a finished episode per done row: one copy ending = n_agents episodes
        train_freq = (k * n_agents, "episode") if unit == "episode" else (max(1, round(k / n_envs)), "step")
    else:
        train_freq = max(1, round(train_freq / n_envs))
    return {
        "total_timesteps": hp["n_timesteps"] * n_agents,
        "learning_starts": hp.get("learning_starts", HYPERPARAMS["learning_starts"].default) * n_agents,
        "actor_learning_starts": hp.get("actor_learning_starts", 0) * n_agents,
        "buffer_size": hp.get("buffer_size", HYPERPARAMS["buffer_size"].default) * n_agents,
        "train_freq": train_freq,
    }


_SAME = object()  # _Arguments.set: the plain mirror is (a copy of) the value itself


class _Arguments:
    """:class:`MADDPG`'s keyword arguments and their plain mirror (what
    :meth:`ResolvedConfig.describe` shows), each key written once, in the same order."""

    def __init__(self, **plain_head: Any) -> None:
        self.kwargs: dict[str, Any] = {}
        self.plain: dict[str, Any] = dict(plain_head)

    def set(self, key: str, value: Any, plain: Any = _SAME) -> None:
        """``kwargs[key] = value``; ``plain[key]`` = ``plain``, by default a copy of ``value``."""
        self.kwargs[key] = value
        self.plain[key] = copy.deepcopy(value) if plain is _SAME else plain


#: keys of a block passed to MADDPG as they are, when the block has them
_PLAIN_KEYS = (
    "residual_alpha",
    "bc_alpha",
    "batch_size",
    "gradient_steps",
    "gamma",
    "tau",
    "policy_delay",
    "target_policy_noise",
    "target_noise_clip",
    "max_grad_norm",
)


def resolve(
    hp: Mapping[str, Any],
    n_agents: int,
    layout: Any,
    action_dim: int,
    agent_speeds: Sequence[float] | None = None,
) -> ResolvedConfig:
    """Turn a validated block into :class:`MADDPG` arguments in SB3's units.

    :param hp: a block checked by :func:`validate_hyperparams`.
    :param n_agents: agents per env copy (``FugitiveVecEnv.n_agents``).
    :param layout: the env's :class:`ObservationLayout` (for the features extractor).
    :param action_dim: size of one agent's action (for the action noise).
    :param agent_speeds: each agent's top speed, in row order (``possible_agents``), which
        an action of 1 moves it; needed by ``noise_per_agent: speed`` only. The env knows
        them (:func:`sb3_pmc.zoo.experiment.agent_max_speeds`); MADDPG itself does not.
    :raises ValueError: a filter checkpoint that is missing, corrupt or for another layout;
        ``noise_per_agent: speed`` without ``agent_speeds``.
    """
    units = env_steps_to_sb3(hp, n_agents)
    args = _Arguments(total_timesteps=units["total_timesteps"], n_agents=n_agents)
    _set_training_arguments(args, hp, units)
    checkpoint = None
    if hp.get("policy_kwargs"):
        policy_kwargs, plain_pk, checkpoint = _resolve_policy_kwargs(
            hp["policy_kwargs"], layout, agent_speeds
        )
        args.set("policy_kwargs", policy_kwargs, plain_pk)
    schedule, fraction = _set_action_noise(args, hp, n_agents, action_dim, agent_speeds)
    _set_switches(args, hp)
    return ResolvedConfig(
        n_envs=hp.get("n_envs", 1),
        n_agents=n_agents,
        n_timesteps=hp["n_timesteps"],
        total_timesteps=units["total_timesteps"],
        env_kwargs=dict(hp.get("env_kwargs") or {}),
        model_kwargs=args.kwargs,
        noise_schedule=schedule,
        noise_decay_fraction=fraction,
        filter_checkpoint=checkpoint,
        _plain=args.plain,
    )


def _set_training_arguments(args: _Arguments, hp: Mapping[str, Any], units: dict[str, Any]) -> None:
    """The policy, the step counts in SB3's units, and the optimisation settings of the block."""
    args.set("policy", hp.get("policy", "MlpPolicy"))
    args.set("learning_starts", units["learning_starts"])
    args.set("buffer_size", units["buffer_size"])
    train_freq = units["train_freq"]
    args.set("train_freq", train_freq, list(train_freq) if isinstance(train_freq, tuple) else train_freq)
    if hp.get("actor_learning_starts"):
        # only when set: a block without the key builds exactly the model it did before
        args.set("actor_learning_starts", units["actor_learning_starts"])
    for key in ("warmup", "action_rule"):
        if hp.get(key) is not None:  # only when on: a block without it builds the model it did
            args.set(key, hp[key])
    if hp.get("bc_steps"):  # only when set: a block without the key builds the model it did
        args.set("bc_steps", hp["bc_steps"])
    if hp.get("n_steps", 1) > 1:  # likewise
        args.set("n_steps", hp["n_steps"])
    for key in _PLAIN_KEYS:
        if key in hp:
            args.set(key, hp[key])
    if "learning_rate" in hp:
        args.set("learning_rate", parse_schedule(hp["learning_rate"], "learning_rate"), hp["learning_rate"])


def _resolve_policy_kwargs(
    block_pk: Mapping[str, Any], layout: Any, agent_speeds: Sequence[float] | None
) -> tuple[dict[str, Any], dict[str, Any], str | None]:
    """``policy_kwargs`` with its classes imported, its plain mirror, and the filter checkpoint."""
    policy_kwargs: dict[str, Any] = {}
    plain_pk: dict[str, Any] = {}
    checkpoint = None
    for key, value in block_pk.items():
        if key in ("activation_fn", "optimizer_class"):
            policy_kwargs[key] = resolve_class(value, f"policy_kwargs.{key}")
            plain_pk[key] = value
        elif key == "features_extractor":
            cls_path = value.get("class", DEFAULT_EXTRACTORS[value["variant"]])
            checkpoint = value.get("filter_checkpoint")
            fe_kwargs = _features_extractor_kwargs(value, layout, checkpoint, agent_speeds)
            policy_kwargs["features_extractor_class"] = resolve_class(
                cls_path, "policy_kwargs.features_extractor.class"
            )
            policy_kwargs["features_extractor_kwargs"] = fe_kwargs
            plain_pk["features_extractor_class"] = cls_path
            plain_pk["features_extractor_kwargs"] = {
                k: v
                for k, v in fe_kwargs.items()
                if k in ("variant", "filter_checkpoint", "agent_speeds", *FILTER_OPTIONS)
            }
        else:
            policy_kwargs[key] = plain_pk[key] = copy.deepcopy(value)
    return policy_kwargs, plain_pk, checkpoint


def _features_extractor_kwargs(
    value: Mapping[str, Any], layout: Any, checkpoint: str | None, agent_speeds: Sequence[float] | None
) -> dict[str, Any]:
    """The extractor's keyword arguments of a ``features_extractor`` block (its filter loaded)."""
    from sb3_pmc.features.extractors import observation_variant_kwargs
    from sb3_pmc.filters import FilterCheckpointError

    where = "policy_kwargs.features_extractor"
    try:
        options = {k: value[k] for k in FILTER_OPTIONS if k in value}
        if options.get("prior_action") is not None:
            if agent_speeds is None:
                raise ValueError(
                    f"{where}.prior_action needs the agents' max speeds (resolve(..., agent_speeds=...))"
                )
            options["agent_speeds"] = list(agent_speeds)
        return observation_variant_kwargs(value["variant"], layout, checkpoint, **options)
    except FileNotFoundError:
        raise fail(f"{where}.filter_checkpoint", missing_filter_message(checkpoint)) from None
    except FilterCheckpointError as err:
        raise fail(f"{where}.filter_checkpoint", str(err)) from None


def _set_action_noise(
    args: _Arguments,
    hp: Mapping[str, Any],
    n_agents: int,
    action_dim: int,
    agent_speeds: Sequence[float] | None,
) -> tuple[LinearSchedule | None, float]:
    """The exploration noise of a block with a ``noise_type``; its decay schedule and fraction."""
    schedule, fraction = None, 1.0
    if hp.get("noise_type") is None:
        return schedule, fraction
    std = parse_schedule(hp["noise_std"], "noise_std")
    if isinstance(std, LinearSchedule):
        schedule, fraction = std, hp.get("noise_decay_fraction", 1.0)
    noise, text = _action_noise(hp, std, hp.get("n_envs", 1) * n_agents, n_agents, action_dim, agent_speeds)
    if schedule is not None:
        is_ou = noise_class_path(hp["noise_type"]) == NOISE_TYPES["ou-discrete"]
        what = "output scale" if is_ou else "sigma"
        text += f", {what} -> 0 linearly over {fraction:g} of training"
    args.set("action_noise", noise, text)
    return schedule, fraction


def _set_switches(args: _Arguments, hp: Mapping[str, Any]) -> None:
    """Reward normalisation, the online filter and the privileged critic, only when on: a block
    without them builds exactly the model it did before."""
    if hp.get("normalize_rewards"):
        args.set("replay_buffer_kwargs", {"normalize_rewards": True})
    if hp.get("online_filter") is not None:
        args.set("online_filter", dict(hp["online_filter"]))
    if hp.get("privileged_critic"):
        args.set("privileged_critic", True)


def warmup_with_block_filter(hp: Mapping[str, Any]) -> dict[str, Any]:
    """A validated block whose ``warmup`` is a filter-guided team without a checkpoint
    (``highest-prob``, ``filter-search``), with the block's own ``filter_checkpoint`` named
    in it: the warm-up drives with the filter the actors read, wherever a command puts it
    (Table 3's runs override the checkpoint; run this after :func:`locate_filter_checkpoint`).

    :param hp: a block checked by :func:`validate_hyperparams`.
    :return: the block (a copy; ``warmup`` completed where it was bare).
    :raises ValueError: a bare filter-guided ``warmup`` in a block without a filter.
    """
    from sb3_pmc.evaluation.evaluation import FILTER_MODES

    out = dict(hp)
    warmup = hp.get("warmup")
    if warmup not in FILTER_MODES:
        return out
    fe = (hp.get("policy_kwargs") or {}).get("features_extractor") or {}
    checkpoint = fe.get("filter_checkpoint")
    if fe.get("variant") != "filter" or not isinstance(checkpoint, str):
        raise fail(
            "warmup",
            f"{warmup!r} drives the warm-up with the block's own filter, and this block's extractor "
            f"has none: name the checkpoint ({warmup}:CHECKPOINT)",
        )
    out["warmup"] = f"{warmup}:{checkpoint}"
    return out


def check_warmup_checkpoint(hp: Mapping[str, Any]) -> None:
    """Check, before any env is built, that a filter-guided ``warmup``'s checkpoint exists.

    :param hp: a block checked by :func:`validate_hyperparams`.
    :raises ValueError: a missing checkpoint, naming the commands that make it.
    """
    warmup = hp.get("warmup")
    if warmup is None or warmup == "policy" or ":" not in warmup:
        return
    checkpoint = warmup.partition(":")[2]
    if not Path(checkpoint).is_file():
        raise fail("warmup", missing_filter_message(checkpoint))


def build_warmup_team(warmup: str | None, env_kwargs: Mapping[str, Any] | None, seed: int | None) -> Any:
    """The team a validated ``warmup`` names, built for the env of ``env_kwargs`` (MADDPG's
    ``warmup_team``; MADDPG knows no team), or ``None`` for ``null`` / ``policy``.

    :param warmup: the block's ``warmup``.
    :param env_kwargs: the block's ``env_kwargs``.
    :param seed: the team's seed (the run's).
    :raises ValueError: a filter-guided team whose checkpoint is missing or unreadable.
    """
    if warmup is None or warmup == "policy":
        return None
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.evaluation.evaluation import resolve_team

    try:
        return resolve_team(warmup, FugitiveConfig.from_kwargs(**(env_kwargs or {})), seed)[1]
    except (OSError, ValueError) as err:  # a missing or bad filter checkpoint
        raise fail("warmup", str(err)) from None


def _action_noise(
    hp: Mapping[str, Any],
    std: float | LinearSchedule,
    n_rows: int,
    n_agents: int,
    action_dim: int,
    agent_speeds: Sequence[float] | None,
) -> tuple[Any, str]:
    """The exploration noise of a validated block with a ``noise_type``, and its description.

    ``normal`` / ``ornstein-uhlenbeck`` with equal agents: the SB3 noise of one row (SB3's
    ``learn`` copies it per row, as before). ``ou-discrete``, or ``noise_per_agent: speed``:
    a :class:`~sb3_pmc.maddpg.noise.PerAgentActionNoise` of ``n_rows`` rows.

    :param hp: the block.
    :param std: ``noise_std`` parsed (its start value is the initial scale).
    :param n_rows: VecEnv rows (copies x agents).
    :param n_agents: agents per copy.
    :param action_dim: size of one agent's action.
    :param agent_speeds: each agent's top speed in row order (for ``speed``).
    :raises ValueError: ``speed`` without ``agent_speeds`` of ``n_agents`` values.
    """
    from sb3_pmc.maddpg.noise import DiscreteOUActionNoise, PerAgentActionNoise, speed_multipliers

    noise_cls = resolve_class(noise_class_path(hp["noise_type"]), "noise_type")
    scale0 = std(1.0) if isinstance(std, LinearSchedule) else std
    zeros = np.zeros(action_dim)
    per_agent = hp.get("noise_per_agent", HYPERPARAMS["noise_per_agent"].default)
    if noise_cls is DiscreteOUActionNoise:
        theta = hp.get("noise_theta", HYPERPARAMS["noise_theta"].default)
        sigma = hp.get("noise_sigma", HYPERPARAMS["noise_sigma"].default)
        base = DiscreteOUActionNoise(zeros, np.full(action_dim, sigma), theta=theta, scale=scale0)
        text = (
            f"DiscreteOUActionNoise(theta={theta}, sigma={sigma}, dt=1, scale={scale0}): "
            f"x += theta * (0 - x) + sigma * N(0, 1) per env step, x = 0 at each episode start, "
            f"action noise = scale * x (stationary std {float(base.stationary_std[0]):.3g})"
        )
    else:
        base = noise_cls(mean=zeros, sigma=scale0 * np.ones(action_dim))
        text = f"{noise_cls.__name__}(sigma={scale0})"
        if per_agent == "equal":
            return base, text
    if per_agent == "speed":
        if agent_speeds is None or len(agent_speeds) != n_agents:
            raise fail(
                "noise_per_agent",
                f"speed needs the {n_agents} agents' max speeds (resolve(..., agent_speeds=...)), "
                f"got {agent_speeds!r}",
            )
        multipliers = speed_multipliers(agent_speeds)
    else:
        multipliers = np.ones(n_agents)
    noise = PerAgentActionNoise(base, n_rows, multipliers, scale0)
    text += f", one per VecEnv row, x per agent {[round(float(m), 4) for m in multipliers]} ({per_agent})"
    return noise, text


#: The dataset ``python -m sb3_pmc.collect`` makes for a filter (the paper's training split:
#: 300 episodes seeded 0..299, as :mod:`sb3_pmc.paper.filter_tables` collects it).
TRAIN_EPISODES = 300


def make_filter_command(checkpoint: str) -> str:
    """The commands that make a missing filter checkpoint in a clone, on one line: ``collect``
    of its training dataset (left out when that folder exists), then ``fit_filter``.

    A checkpoint named ``{arch}_{policy}.pt`` (what every filter block names,
    ``data/filters/pmc_heuristic.pt``...) gets its architecture and the dataset
    ``data/{policy}_train``; any other name gets ``ARCH`` and ``heuristic`` placeholders.

    :param checkpoint: the checkpoint path the config names.
    """
    m = re.fullmatch(r"(?P<arch>[a-z0-9_]+?)_(?P<policy>heuristic|random)\.pt", Path(checkpoint).name)
    arch, policy = (m["arch"], m["policy"]) if m else ("ARCH", "heuristic")
    data = f"data/{policy}_train"
    fit = f"python -m sb3_pmc.fit_filter --model {arch} --data {data} --out {checkpoint}"
    if Path(data).is_dir():
        return fit
    collect = f"python -m sb3_pmc.collect --policy {policy} --episodes {TRAIN_EPISODES} --seed 0 --out {data}"
    return f"{collect} && {fit}"


# -- the shipped filter -----------------------------------------------------------------------
#: Where ``fit_filter`` writes the filters the YAML blocks name (relative to the working folder).
FILTER_DIR = Path("data/filters")


def shipped_filter() -> Path | None:
    """The filter checkpoint the repository ships: ``pretrained/<filter>`` where ``<filter>``
    is the ``filter`` of ``pretrained/model_card.json`` (``pmc_heuristic.pt``), in the
    repository of this ``sb3_pmc`` package (a source checkout or an editable install; a wheel
    has no ``pretrained/``: ``None``).
    """
    folder = Path(__file__).resolve().parents[2] / "pretrained"
    try:
        name = json.loads((folder / "model_card.json").read_text()).get("filter")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(name, str) or Path(name).name != name or not (folder / name).is_file():
        return None
    return folder / name


def shipped_fallback(checkpoint: str) -> Path | None:
    """The rule of :func:`locate_filter_checkpoint`: the shipped filter stands in for a
    missing ``checkpoint`` that is its default fitting path, ``data/filters/<its name>``
    (``data/filters/pmc_heuristic.pt``, relative to the working folder).

    :param checkpoint: the path the config names.
    :return: the shipped file, or ``None`` (``checkpoint`` exists, is another path, or no
        filter is shipped).
    """
    shipped = shipped_filter()
    path = Path(checkpoint)
    if shipped is None or path.exists() or path.is_absolute():
        return None
    return shipped if Path(os.path.normpath(path)) == FILTER_DIR / shipped.name else None


def locate_filter_checkpoint(hp: Mapping[str, Any]) -> tuple[dict[str, Any], str | None]:
    """Check that the filter checkpoint of a validated block exists, before any env is built.

    The rule for a clone without ``data/``: a missing ``data/filters/pmc_heuristic.pt`` (the
    path every filter block of ``zoo_configs/maddpg.yml`` names) is replaced by the
    repository's shipped ``pretrained/pmc_heuristic.pt`` (:func:`shipped_fallback`), and the
    returned block names the file actually used (absolute), so the run's ``config.yml``
    records it and ``--resume`` reloads exactly that file.

    :param hp: a block checked by :func:`validate_hyperparams`.
    :return: the block (a copy, changed only by the fallback) and a log line saying which
        file stands in (``None``: no change).
    :raises ValueError: a missing checkpoint without a shipped stand-in, naming the
        commands that make it (:func:`make_filter_command`).
    """
    fe = (hp.get("policy_kwargs") or {}).get("features_extractor") or {}
    checkpoint = fe.get("filter_checkpoint")
    if fe.get("variant") != "filter" or not isinstance(checkpoint, str) or Path(checkpoint).is_file():
        return dict(hp), None
    key = "policy_kwargs.features_extractor.filter_checkpoint"
    shipped = shipped_fallback(checkpoint)
    if shipped is None:
        raise fail(key, missing_filter_message(checkpoint))
    out = copy.deepcopy(dict(hp))
    out["policy_kwargs"]["features_extractor"]["filter_checkpoint"] = str(shipped)
    note = (
        f"filter_checkpoint {checkpoint} not found (relative to {os.getcwd()}): using the shipped "
        f"{shipped} (recorded in config.yml; make your own with {make_filter_command(checkpoint)})"
    )
    return out, note


def missing_filter_message(checkpoint: str) -> str:
    """The problem of a missing filter checkpoint, with the commands that make it."""
    return (
        f"no filter checkpoint at {checkpoint!r} (relative paths are from {os.getcwd()}); "
        f"make it with: {make_filter_command(checkpoint)}"
    )


# -- runs that take no update -----------------------------------------------------------------
def update_warnings(hp: Mapping[str, Any]) -> list[str]:
    """What a validated block will not train: its run ends before updates start
    (``n_timesteps <= learning_starts``) or before the actors' start
    (``n_timesteps <= actor_learning_starts``). All in env steps.

    SB3 collects ``train_freq`` env steps per rollout, the last one past ``n_timesteps``,
    and updates after each rollout that ends past ``learning_starts``; the actors update
    from ``actor_learning_starts`` on. So such a run takes no update at all, or only those
    after its last rollout; the line says which.

    :param hp: a block checked by :func:`validate_hyperparams`.
    :return: one line per problem (empty: the run updates critics and actors).
    """
    n = hp["n_timesteps"]
    starts = hp.get("learning_starts", HYPERPARAMS["learning_starts"].default)
    actor_starts = hp.get("actor_learning_starts", 0)
    n_envs = hp.get("n_envs", HYPERPARAMS["n_envs"].default)
    train_freq = hp.get("train_freq", HYPERPARAMS["train_freq"].default)
    last: int | None = None  # where the last rollout ends ([k, episode]: with an episode)
    if not isinstance(train_freq, list):  # rollouts of train_freq VecEnv steps
        rollout = max(1, round(train_freq / n_envs)) * n_envs
        last = -(-n // rollout) * rollout

    def taken(updates: bool, what: str) -> str:
        if last is None:
            return f"no {what} step before its last rollout"
        return (
            f"{what} steps only after its last rollout (at {last} env steps)"
            if updates
            else f"no {what} step"
        )

    warmup = hp.get("warmup")
    acting = (
        "its actions are uniform random"
        if warmup is None
        else "it acts with its policy"
        if warmup == "policy"
        else f"it acts as the {warmup} team"
    )
    if n <= starts:
        return [
            f"n_timesteps {n} <= learning_starts {starts} (env steps): the run ends before updates "
            f"start, so it takes {taken(last is not None and last > starts, 'gradient')} ({acting} "
            f"until {starts} env steps); give -n > {starts} or a smaller learning_starts"
        ]
    if n <= actor_starts:
        return [
            f"n_timesteps {n} <= actor_learning_starts {actor_starts} (env steps): only the critics "
            f"learn, the actors take {taken(last is not None and last >= actor_starts, 'actor')}; give -n > {actor_starts} "
            "or a smaller actor_learning_starts"
        ]
    return []


# -- env names ------------------------------------------------------------------------------
def block_name(env_id: str, variant: str | None) -> str:
    """The block (and log folder) name of an env id and variant: ``FugitiveEscape-v0-BaseObs``."""
    return env_id if not variant else f"{env_id}-{variant}"


def split_env_name(name: str, registered: list[str] | None = None) -> tuple[str, str | None]:
    """``"FugitiveEscape-v0-PMC-Heu"`` -> ``("FugitiveEscape-v0", "PMC-Heu")``.

    :param name: a registered env id, or one followed by ``-<variant>``.
    :param registered: the registered env ids (default: ``fugitive_escape``'s registry).
    :raises ValueError: no registered env id starts ``name``.
    """
    if registered is None:
        import fugitive_escape

        registered = fugitive_escape.registered_ids()
    if name in registered:
        return name, None
    for env_id in sorted(registered, key=len, reverse=True):
        if name.startswith(env_id + "-"):
            return env_id, name[len(env_id) + 1 :]
    close = difflib.get_close_matches(name, registered, n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(f"unknown env id {name!r}{hint}; registered: {', '.join(registered)}")


def run_name(env: str, variant: str | None) -> tuple[str, str | None, str]:
    """``(env id, variant, block name)`` from ``--env`` and ``--variant`` (train and enjoy).

    :raises ValueError: ``--env`` names a variant and ``--variant`` is given too.
    """
    env_id, named = split_env_name(env)
    if variant:
        if named:
            raise ValueError(f"--env {env!r} already names variant {named!r}; drop --variant")
        named = variant
    return env_id, named, block_name(env_id, named)
