"""Load a MADDPG zip without running code from it, and check shipped files against their card.

**Why.** SB3 stores every field of a model that JSON cannot hold (``policy_class``,
``policy_kwargs``, the spaces, ``lr_schedule``, ``action_noise``, ``train_freq``,
``_last_obs``, the episode buffers ...) in the zip's ``data`` JSON as base64 cloudpickle, and
``MADDPG.load`` / ``TD3.load`` unpickle them: loading a zip someone tampered with runs
whatever code they put there, as with any pickle. :func:`load_maddpg` never unpickles a
field. It reads the ``data`` JSON, rebuilds every ``":serialized:"`` field from the plain
values SB3 writes next to the pickle (through allow-lists: a policy, extractor, activation,
optimiser or noise class it does not know is refused, never imported), and hands the
rebuilt values to SB3's ``load`` as ``custom_objects`` — SB3 does not deserialise a key
present there. The weights (``*.pth``) are read by SB3 with ``torch.load(weights_only=True)``
(tensors and plain containers only). A pickled field this module does not know is refused
with an error naming it; there is no fallback to unpickling.

Three fields keep their value only inside the pickle: ``policy_class``,
``replay_buffer_class`` (classes, pickled by reference) and ``train_freq`` (a named tuple).
For those the pickle's opcodes are *read* with :func:`pickletools.genops` (a disassembler:
it decodes bytes, it calls nothing) and only the exact shapes written by SB3 for allowed
classes are accepted.

**What a safely loaded model can do.** Everything a ``MADDPG.load``-ed one can:
``predict``, evaluation, saving, and ``learn`` — ``train_freq``, the learning-rate schedule
and the action noise are rebuilt, the replay buffer starts empty (as after any SB3 load; load
a saved one with ``load_replay_buffer``). What is not restored: ``_last_obs`` (the env is
reset on the next ``learn``, as SB3 does when an env is passed to ``load``), the episode-info
buffers (start empty), for an Ornstein-Uhlenbeck noise kept per env copy, ``theta`` and
``dt`` (SB3's JSON keeps only ``mu`` and ``sigma``: the defaults are used, with a warning),
and the state of a noise process (SB3 resets the noise at the start of every ``learn``
anyway). sb3_pmc's own noises (:mod:`sb3_pmc.maddpg.noise`: the discrete OU noise, the
per-agent noise with its multipliers and current scale) are rebuilt from their JSON values
and exact reprs, like SB3's; any other noise class is refused.

**Shipped files.** :func:`~sb3_pmc.common.model_card.verify_shipped` checks a file against
the sha256 recorded in the ``model_card.json`` of its folder (``python -m sb3_pmc.reproduce
--ship`` writes them; ``--rehash-shipped DIR`` re-records them); :func:`load_maddpg` does it
before loading (as :func:`sb3_pmc.filters.load_filter` does for filter checkpoints). It
catches a damaged or swapped file; it is no defence against someone who can also rewrite the
card — the safe loader is. The hash helpers live in :mod:`sb3_pmc.common.model_card` and are
importable from here as before.
"""

from __future__ import annotations

import base64
import binascii
import io
import os
import pickle
import pickletools
import re
import warnings
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_pmc.common.env_match import check_env_kwargs, env_kwargs_of, trained_env_kwargs
from sb3_pmc.common.model_card import (  # noqa: F401  (importable from here, as before)
    CARD_NAME,
    ShippedFileMismatch,
    record_hashes,
    recorded_hash,
    sha256_of,
    verify_shipped,
)
from sb3_pmc.maddpg.zip_data import is_pickled as _pickled
from sb3_pmc.maddpg.zip_data import read_bytes as _read_bytes
from sb3_pmc.maddpg.zip_data import (
    read_data,
    refuse_other_algorithms,
)

if TYPE_CHECKING:
    import torch as th
    from stable_baselines3.common.type_aliases import GymEnv

    from sb3_pmc.maddpg import MADDPG

#: largest pickle whose opcodes are read (the ones read are ~100 bytes)
_MAX_PICKLE_BYTES = 1 << 16

# The classes a safely loaded policy may use, by the string SB3's JSON records for them
# (``str(cls)``). The zoo's configs can name exactly these (sb3_pmc.zoo.config.ALLOWED_CLASSES,
# checked by the tests) plus SB3's default extractor.
_ALLOWED_POLICY_CLASSES: dict[str, dict[str, str]] = {
    "activation_fn": {
        "torch.nn.modules.activation.ReLU": "torch.nn.ReLU",
        "torch.nn.modules.activation.Tanh": "torch.nn.Tanh",
        "torch.nn.modules.activation.ELU": "torch.nn.ELU",
        "torch.nn.modules.activation.LeakyReLU": "torch.nn.LeakyReLU",
        "torch.nn.modules.activation.SiLU": "torch.nn.SiLU",
        "torch.nn.modules.activation.GELU": "torch.nn.GELU",
    },
    "optimizer_class": {
        "torch.optim.adam.Adam": "torch.optim.Adam",
        "torch.optim.adamw.AdamW": "torch.optim.AdamW",
        "torch.optim.rmsprop.RMSprop": "torch.optim.RMSprop",
        "torch.optim.sgd.SGD": "torch.optim.SGD",
    },
    "features_extractor_class": {
        "sb3_pmc.features.extractors.FilterFeaturesExtractor": "sb3_pmc.features.extractors.FilterFeaturesExtractor",
        "sb3_pmc.features.extractors.BaseObsFeaturesExtractor": "sb3_pmc.features.extractors.BaseObsFeaturesExtractor",
        "sb3_pmc.features.extractors.DetectionsFeaturesExtractor": (
            "sb3_pmc.features.extractors.DetectionsFeaturesExtractor"
        ),
        # zips saved while the module was sb3_pmc.common.extractors (before sb3_pmc.features)
        "sb3_pmc.common.extractors.FilterFeaturesExtractor": "sb3_pmc.features.extractors.FilterFeaturesExtractor",
        "sb3_pmc.common.extractors.BaseObsFeaturesExtractor": "sb3_pmc.features.extractors.BaseObsFeaturesExtractor",
        "sb3_pmc.common.extractors.DetectionsFeaturesExtractor": (
            "sb3_pmc.features.extractors.DetectionsFeaturesExtractor"
        ),
        # zips saved before the module moved into sb3_pmc.common
        "sb3_pmc.extractor.FilterFeaturesExtractor": "sb3_pmc.features.extractors.FilterFeaturesExtractor",
        "stable_baselines3.common.torch_layers.FlattenExtractor": (
            "stable_baselines3.common.torch_layers.FlattenExtractor"
        ),
    },
}
# The other policy_kwargs MADDPGPolicy takes, and the JSON types they must have
_POLICY_KWARG_TYPES: dict[str, tuple[type, ...]] = {
    "net_arch": (list, dict),
    "features_extractor_kwargs": (dict,),
    "optimizer_kwargs": (dict,),
    "normalize_images": (bool,),
    "n_critics": (int,),
    "share_features_extractor": (bool,),
    "n_agents": (int,),
    "layout": (dict,),
    "share_parameters": (bool,),
    "identity": (list,),
    "privileged_dim": (int,),
}
_POLICY_CLASSES = {("sb3_pmc.maddpg.policies", "MADDPGPolicy")}
_REPLAY_BUFFER_CLASSES = {("sb3_pmc.maddpg.buffers", "JointReplayBuffer")}
_TYPE_ALIASES = "stable_baselines3.common.type_aliases"
_NOISES = ("NormalActionNoise", "OrnsteinUhlenbeckActionNoise")
# sb3_pmc's own noises (sb3_pmc.maddpg.noise), rebuilt from their JSON values and reprs
_OUR_NOISE_MODULE = "sb3_pmc.maddpg.noise."
_OUR_NOISES = ("DiscreteOUActionNoise", "PerAgentActionNoise")
_DTYPE = re.compile(r"^(u?int(8|16|32|64)|float(16|32|64))$")
_NUMBER = r"[-+]?(?:inf|nan|(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?)"


class UnsafeModelError(ValueError):
    """A model zip the safe loader will not load: a field it could only get by unpickling."""


# ---------------------------------------------------------------------------- pickle opcodes
class _Undecodable(Exception):
    pass


_MARK = object()


def _describe_pickle(b64: str) -> Any:
    """What a small pickle builds, *without building it*: the opcodes are read with
    :func:`pickletools.genops` and replayed on a stack of plain values, where a global is
    ``("global", module, name)``, a call ``("call", f, args)`` and ``NEWOBJ`` ``("new", cls, args)``.
    Nothing is imported or called.

    :raises _Undecodable: not base64, too long, or an opcode outside this small set.
    """
    try:
        raw = base64.b64decode(b64.encode(), validate=True)
    except (binascii.Error, AttributeError, ValueError):
        raise _Undecodable("not base64") from None
    if len(raw) > _MAX_PICKLE_BYTES:
        raise _Undecodable(f"{len(raw)} bytes")
    stack: list[Any] = []
    memo: dict[int, Any] = {}
    try:
        for op, arg, _ in pickletools.genops(raw):
            name = op.name
            if name in ("PROTO", "FRAME"):
                continue
            if name == "MEMOIZE":
                memo[len(memo)] = stack[-1]
            elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[arg] = stack[-1]
            elif name in ("GET", "BINGET", "LONG_BINGET"):
                stack.append(memo[arg])
            elif name in ("SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE"):
                stack.append(str(arg))
            elif name in ("BININT", "BININT1", "BININT2", "LONG1", "LONG4", "INT", "LONG"):
                stack.append(arg)
            elif name in ("BINFLOAT", "FLOAT"):
                stack.append(float(arg))
            elif name == "NONE":
                stack.append(None)
            elif name in ("NEWTRUE", "NEWFALSE"):
                stack.append(name == "NEWTRUE")
            elif name == "EMPTY_TUPLE":
                stack.append(())
            elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
                n = int(name[-1])
                items = tuple(stack[-n:])
                del stack[-n:]
                stack.append(items)
            elif name == "MARK":
                stack.append(_MARK)
            elif name == "TUPLE":
                k = len(stack) - 1 - stack[::-1].index(_MARK)
                items = tuple(stack[k + 1 :])
                del stack[k:]
                stack.append(items)
            elif name == "STACK_GLOBAL":
                qualname, module = stack.pop(), stack.pop()
                if not (isinstance(module, str) and isinstance(qualname, str)):
                    raise _Undecodable("STACK_GLOBAL of non-strings")
                stack.append(("global", module, qualname))
            elif name == "GLOBAL":
                module, _, qualname = str(arg).partition(" ")
                stack.append(("global", module, qualname))
            elif name == "REDUCE":
                args = stack.pop()
                stack.append(("call", stack.pop(), args))
            elif name == "NEWOBJ":
                args = stack.pop()
                stack.append(("new", stack.pop(), args))
            elif name == "STOP":
                if len(stack) != 1:
                    raise _Undecodable("stack not empty at STOP")
                return stack[0]
            else:
                raise _Undecodable(f"opcode {name}")
    except _Undecodable:
        raise
    except Exception as err:  # a malformed pickle: genops or the stack replay failed
        raise _Undecodable(f"{type(err).__name__}: {err}") from None
    raise _Undecodable("no STOP")


def _pickled_global(item: dict[str, Any]) -> tuple[str, str] | None:
    """``(module, name)`` of a class pickled by reference (``None``: anything else)."""
    try:
        tree = _describe_pickle(item[":serialized:"])
    except _Undecodable:
        return None
    if isinstance(tree, tuple) and len(tree) == 3 and tree[0] == "global":
        return tree[1], tree[2]
    return None


# ---------------------------------------------------------------------------- the fields
def _refuse(name: str, key: str, why: str, fix: str | None = None) -> UnsafeModelError:
    """The error for field ``key`` (``"policy_kwargs['net_arch']"``, ``"action_space.low"``: a part of one)."""
    field = re.match(r"\w+", key).group(0)
    fix = fix or f"pass a value of your own for it: load_maddpg(..., custom_objects={{{field!r}: ...}})"
    shown = key if key != field else repr(key)
    return UnsafeModelError(
        f"{name}: not loaded: the field {shown} {why}, and this loader never unpickles a field; {fix}"
    )


def _class_string(value: Any) -> str | None:
    """``"a.b.C"`` of SB3's ``"<class 'a.b.C'>"`` (``None``: not such a string)."""
    m = re.fullmatch(r"<class '([\w.]+)'>", value) if isinstance(value, str) else None
    return m.group(1) if m else None


def _import_allowed(dotted: str) -> Any:
    import importlib

    module, _, attr = dotted.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def _array(
    value: Any, what: str, name: str, dtype: str = "float64", shape: tuple | None = None
) -> np.ndarray:
    """An array from SB3's JSON: a number, a list, or ``str(ndarray)``; never a shortened repr."""
    if isinstance(value, (int, float, list)) and not isinstance(value, bool):
        try:
            arr = np.asarray(value, dtype=dtype)
        except (ValueError, TypeError):
            raise _refuse(name, what, f"is {str(value)[:80]!r}, not numbers") from None
    elif isinstance(value, str):
        if "..." in value:
            fix = "pass env= (the spaces are then taken from the env) or custom_objects"
            raise _refuse(name, what, "is stored as a shortened repr ('...'), its values are lost", fix)
        tokens = re.findall(_NUMBER, value, re.I)
        if re.sub(_NUMBER, "", value, flags=re.I).strip("[]\n ,") or not tokens:
            raise _refuse(name, what, f"is stored as {value[:80]!r}, not as numbers")
        arr = np.array([float(t) for t in tokens], dtype=dtype)
    else:
        raise _refuse(name, what, f"is stored as a {type(value).__name__}, not as numbers")
    if shape is not None:
        if arr.size == int(np.prod(shape)):
            arr = arr.reshape(shape)
        elif arr.size == 1:
            arr = np.full(shape, arr.reshape(-1)[0], dtype=arr.dtype)
        else:
            raise _refuse(name, what, f"has {arr.size} values for the shape {shape}")
    return arr


def _space(item: dict[str, Any], key: str, name: str):
    """A ``Box`` from the attributes SB3's JSON keeps beside the pickle."""
    from gymnasium import spaces

    kind = item.get(":type:")
    if kind not in ("<class 'gymnasium.spaces.box.Box'>", "<class 'gym.spaces.box.Box'>"):
        raise _refuse(
            name, key, f"is a {kind}; only Box spaces are rebuilt", "pass env= with the right spaces"
        )
    dtype = item.get("dtype")
    shape = item.get("_shape")
    if not (isinstance(dtype, str) and _DTYPE.match(dtype)):
        raise _refuse(name, key, f"has the dtype {dtype!r}, not a numeric one")
    if not (isinstance(shape, list) and all(isinstance(n, int) and n >= 0 for n in shape)):
        raise _refuse(name, key, f"has the shape {shape!r}")
    shape = tuple(shape)
    low = _array(item.get("low"), f"{key}.low", name, dtype, shape)
    high = _array(item.get("high"), f"{key}.high", name, dtype, shape)
    return spaces.Box(low=low, high=high, shape=shape, dtype=np.dtype(dtype))


def _discrete_ou_from_repr(text: str, key: str, name: str):
    """A :class:`~sb3_pmc.maddpg.noise.DiscreteOUActionNoise` from its repr (every value
    written exactly), or ``None`` when ``text`` is not one."""
    from sb3_pmc.maddpg.noise import DiscreteOUActionNoise

    m = re.fullmatch(
        rf"DiscreteOUActionNoise\(mu=(\[[^\]]*\]), sigma=(\[[^\]]*\]), theta=({_NUMBER}), "
        rf"dt=({_NUMBER}), scale=({_NUMBER})\)",
        text,
        re.I,
    )
    if not m:
        return None
    mu = _array(m.group(1), f"{key}.mu", name)
    sigma = _array(m.group(2), f"{key}.sigma", name, shape=mu.shape)
    theta, dt, scale = (float(m.group(i)) for i in (3, 4, 5))
    try:
        return DiscreteOUActionNoise(mu, sigma, theta=theta, dt=dt, scale=scale)
    except ValueError as err:
        raise _refuse(name, key, f"holds a DiscreteOUActionNoise that is not valid ({err})") from None


def _noise_from_repr(text: Any, key: str, name: str):
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    if isinstance(text, str) and (ou := _discrete_ou_from_repr(text, key, name)) is not None:
        return ou
    m = re.fullmatch(r"(\w+)\(mu=(.*?), sigma=(.*)\)", text, re.S) if isinstance(text, str) else None
    if not m or m.group(1) not in _NOISES:
        raise _refuse(
            name,
            key,
            f"holds the noise {str(text)[:80]!r}, not a Normal, Ornstein-Uhlenbeck or DiscreteOU one",
        )
    mu = _array(m.group(2), f"{key}.mu", name)
    sigma = _array(m.group(3), f"{key}.sigma", name, shape=mu.shape)
    if m.group(1) == "NormalActionNoise":
        return NormalActionNoise(mean=mu, sigma=sigma)
    warnings.warn(
        f"{name}: {key} is an Ornstein-Uhlenbeck noise per env copy, whose theta and dt SB3's JSON "
        "does not keep: SB3's defaults are used (set model.action_noise to change them)",
        stacklevel=4,
    )
    return OrnsteinUhlenbeckActionNoise(mean=mu, sigma=sigma)


def _noise(item: dict[str, Any], key: str, name: str):
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    kind = _class_string(item.get(":type:")) or ""
    cls = kind.rpartition(".")[2]
    if kind.startswith(_OUR_NOISE_MODULE) and cls in _OUR_NOISES:
        return _our_noise(item, cls, key, name)
    if not kind.startswith("stable_baselines3.common.noise."):
        raise _refuse(name, key, f"is a {item.get(':type:')}, not one of SB3's action noises")
    if cls == "VectorizedActionNoise":
        # one copy per env: SB3's learn() copies the base noise again for the env it gets
        return _noise_from_repr(item.get("_base_noise"), key, name)
    if cls not in _NOISES:
        raise _refuse(name, key, f"is a {cls}, not a Normal or Ornstein-Uhlenbeck noise")
    dtype = _class_string(item.get("_dtype")) or str(item.get("_dtype", "float32"))
    dtype = dtype.removeprefix("numpy.")
    if not _DTYPE.match(dtype):
        raise _refuse(name, key, f"has the dtype {item.get('_dtype')!r}")
    mu = _array(item.get("_mu"), f"{key}._mu", name)
    sigma = _array(item.get("_sigma"), f"{key}._sigma", name, shape=mu.shape)
    if cls == "NormalActionNoise":
        return NormalActionNoise(mean=mu, sigma=sigma, dtype=dtype)
    theta, dt = item.get("_theta"), item.get("_dt")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (theta, dt)):
        raise _refuse(name, key, f"has theta {theta!r} and dt {dt!r}, not numbers")
    initial = item.get("initial_noise")
    initial = None if initial is None else _array(initial, f"{key}.initial_noise", name, shape=mu.shape)
    return OrnsteinUhlenbeckActionNoise(
        mean=mu, sigma=sigma, theta=float(theta), dt=float(dt), initial_noise=initial, dtype=dtype
    )


def _our_noise(item: dict[str, Any], cls: str, key: str, name: str):
    """sb3_pmc's noises, from the JSON values SB3 writes beside the pickle: a
    ``DiscreteOUActionNoise``'s attributes; a ``PerAgentActionNoise``'s base noise (its
    repr), rows, multipliers and scale. The processes' states are not kept (SB3 resets the
    noise at the start of every ``learn``)."""
    from sb3_pmc.maddpg.noise import DiscreteOUActionNoise, PerAgentActionNoise

    def number(attr: str) -> float:
        v = item.get(attr)
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise _refuse(name, key, f"has {attr} = {v!r}, not a number")
        return float(v)

    if cls == "DiscreteOUActionNoise":
        mu = _array(item.get("_mu"), f"{key}._mu", name)
        sigma = _array(item.get("_sigma"), f"{key}._sigma", name, shape=mu.shape)
        try:
            return DiscreteOUActionNoise(
                mu, sigma, theta=number("_theta"), dt=number("_dt"), scale=number("scale")
            )
        except ValueError as err:
            raise _refuse(name, key, f"is not a valid DiscreteOUActionNoise ({err})") from None
    n_envs, multipliers = item.get("n_envs"), item.get("multipliers")
    if not isinstance(n_envs, int) or isinstance(n_envs, bool) or n_envs < 1:
        raise _refuse(name, key, f"has n_envs = {n_envs!r}, not an int >= 1")
    if not isinstance(multipliers, list):
        raise _refuse(name, key, f"has multipliers = {str(multipliers)[:80]!r}, not a list of numbers")
    base = _noise_from_repr(item.get("_base_noise"), f"{key}._base_noise", name)
    try:
        return PerAgentActionNoise(
            base, n_envs, _array(multipliers, f"{key}.multipliers", name), number("scale")
        )
    except ValueError as err:
        raise _refuse(name, key, f"is not a valid PerAgentActionNoise ({err})") from None


def _schedule_from_repr(text: Any, key: str, name: str):
    from stable_baselines3.common.utils import ConstantSchedule
    from stable_baselines3.common.utils import LinearSchedule as SB3Linear

    from sb3_pmc.common.schedules import LinearSchedule

    s = text if isinstance(text, str) else ""
    if m := re.fullmatch(rf"ConstantSchedule\(val=({_NUMBER})\)", s, re.I):
        return ConstantSchedule(float(m.group(1)))
    if m := re.fullmatch(
        rf"LinearSchedule\(start=({_NUMBER}), end=({_NUMBER}), end_fraction=({_NUMBER})\)", s
    ):
        return SB3Linear(float(m.group(1)), float(m.group(2)), float(m.group(3)))
    if m := re.fullmatch(rf"LinearSchedule\(start=({_NUMBER}), end=({_NUMBER})\)", s):
        return LinearSchedule(float(m.group(1)), float(m.group(2)))
    raise _refuse(name, key, f"holds the schedule {s[:80]!r}, not a constant or linear one")


def _schedule(item: Any, key: str, name: str):
    """A learning-rate value: a number, or a schedule rebuilt from its JSON attributes."""
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule
    from stable_baselines3.common.utils import LinearSchedule as SB3Linear

    from sb3_pmc.common.schedules import LinearSchedule

    if isinstance(item, (int, float)) and not isinstance(item, bool):
        return float(item)
    if not _pickled(item):
        raise _refuse(name, key, f"is {item!r}, not a number or a schedule")
    kind = _class_string(item.get(":type:"))

    def number(attr: str) -> float:
        v = item.get(attr)
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise _refuse(name, key, f"has {attr} = {v!r}, not a number")
        return float(v)

    if kind in (
        "sb3_pmc.common.schedules.LinearSchedule",
        "sb3_pmc.zoo.config.LinearSchedule",
    ):  # new, old home
        return LinearSchedule(number("start"), number("end"))
    if kind == "stable_baselines3.common.utils.LinearSchedule":
        return SB3Linear(number("start"), number("end"), number("end_fraction"))
    if kind == "stable_baselines3.common.utils.ConstantSchedule":
        return ConstantSchedule(number("val"))
    if kind == "stable_baselines3.common.utils.FloatSchedule":
        return FloatSchedule(_schedule_from_repr(item.get("value_schedule"), key, name))
    raise _refuse(name, key, f"is a {item.get(':type:')}, not a schedule this loader rebuilds")


def _train_freq(item: dict[str, Any], key: str, name: str):
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

    fix = "pass train_freq= (e.g. train_freq=(8, 'step')) to load_maddpg"
    try:
        tree = _describe_pickle(item[":serialized:"])
    except _Undecodable as err:
        raise _refuse(name, key, f"is a pickle this loader does not read ({err})", fix) from None
    unit_call = ("call", ("global", _TYPE_ALIASES, "TrainFrequencyUnit"))
    ok = (
        isinstance(tree, tuple)
        and len(tree) == 3
        and tree[0] in ("new", "call")
        and tree[1] == ("global", _TYPE_ALIASES, "TrainFreq")
        and isinstance(tree[2], tuple)
        and len(tree[2]) == 2
    )
    freq, unit = tree[2] if ok else (None, None)
    ok = ok and isinstance(freq, int) and not isinstance(freq, bool) and freq >= 1
    ok = ok and isinstance(unit, tuple) and len(unit) == 3 and unit[:2] == unit_call
    ok = ok and unit[2] in (("step",), ("episode",))
    if not ok:
        raise _refuse(name, key, "is not a pickled TrainFreq(int, 'step' | 'episode')", fix)
    return TrainFreq(freq, TrainFrequencyUnit(unit[2][0]))


def _policy_kwargs(item: Any, name: str) -> dict[str, Any]:
    """``policy_kwargs`` from the JSON: plain values type-checked, classes through the allow-list."""
    if not isinstance(item, dict) or (_pickled(item) and item.get(":type:") != "<class 'dict'>"):
        raise _refuse(name, "policy_kwargs", f"is {str(item)[:80]!r}, not a dict")
    out: dict[str, Any] = {}
    for k, v in item.items():
        if k in (":type:", ":serialized:"):
            continue
        where = f"policy_kwargs[{k!r}]"
        if k in _ALLOWED_POLICY_CLASSES:
            allowed = _ALLOWED_POLICY_CLASSES[k]
            dotted = _class_string(v)
            if dotted not in allowed:
                allowed_names = ", ".join(allowed.values())
                raise _refuse(
                    name,
                    where,
                    f"is {v!r}, not one of the allowed classes ({allowed_names})",
                    "pass policy_kwargs of your own (custom_objects={'policy_kwargs': ...}), "
                    "or use MADDPG.load if you trust the file",
                )
            out[k] = _import_allowed(allowed[dotted])
        elif k in _POLICY_KWARG_TYPES:
            want = _POLICY_KWARG_TYPES[k]
            if (v is not None and not isinstance(v, want)) or (bool not in want and isinstance(v, bool)):
                # SB3 keeps a value JSON cannot hold only as its str(): refuse, do not guess
                raise _refuse(
                    name,
                    where,
                    f"is stored as {str(v)[:80]!r}, not as a {' or '.join(t.__name__ for t in want)}",
                )
            out[k] = v
        elif isinstance(v, str) and re.fullmatch(r"<.*>", v, re.S):
            raise _refuse(name, where, f"is stored only as the repr {v[:80]!r}")
        else:
            out[k] = v  # MADDPGPolicy refuses a keyword it does not take
    return out


def safe_custom_objects(
    data: dict[str, Any],
    name: str = "the model",
    env: GymEnv | None = None,
    supplied: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A safe value for every pickled field of a MADDPG zip's ``data`` (SB3's
    ``custom_objects``: a key there is not deserialised).

    :param data: the zip's ``data`` JSON (:func:`read_data`).
    :param name: the file, for messages.
    :param env: when given, its spaces stand in for spaces the JSON cannot rebuild.
    :param supplied: values the caller gives for fields (returned as given, the zip's
        version of those fields is not read).
    :raises UnsafeModelError: a field this loader cannot rebuild without unpickling (the
        message names it).
    """
    from sb3_pmc.maddpg.buffers import JointReplayBuffer
    from sb3_pmc.maddpg.policies import MADDPGPolicy

    supplied = supplied or {}
    out: dict[str, Any] = {k: v for k, v in supplied.items() if k in data}
    if "env" in data:
        out["env"] = None  # a plain env id here would make SB3 build (and import) it
    if "policy_kwargs" in data and "policy_kwargs" not in out:
        out["policy_kwargs"] = _policy_kwargs(data["policy_kwargs"], name)
    if "learning_rate" in data and "learning_rate" not in out:
        out["learning_rate"] = _schedule(data["learning_rate"], "learning_rate", name)
    for key, item in data.items():
        if not _pickled(item) or key in out:
            continue
        if key == "policy_class":
            found = _pickled_global(item)
            if found not in _POLICY_CLASSES:
                raise _refuse(name, key, f"is {found or item.get('__module__')}, not MADDPGPolicy")
            out[key] = MADDPGPolicy
        elif key == "replay_buffer_class":
            found = _pickled_global(item)
            if found not in _REPLAY_BUFFER_CLASSES:
                raise _refuse(name, key, f"is {found or item.get('__module__')}, not JointReplayBuffer")
            out[key] = JointReplayBuffer
        elif key in ("observation_space", "action_space"):
            try:
                out[key] = _space(item, key, name)
            except UnsafeModelError:
                if env is None:
                    raise
                out[key] = getattr(env, key)
        elif key == "lr_schedule":
            from stable_baselines3.common.utils import FloatSchedule

            # SB3 rebuilds it from learning_rate in _setup_model anyway
            lr = out.get("learning_rate", data.get("learning_rate"))
            out[key] = FloatSchedule(lr) if isinstance(lr, (int, float)) or callable(lr) else None
        elif key == "action_noise":
            out[key] = _noise(item, key, name)
        elif key == "train_freq":
            out[key] = _train_freq(item, key, name)
        elif key in (
            "_last_obs",
            "_last_episode_starts",
            "_last_original_obs",
            "_last_privileged",
            "tensorboard_log",
        ):
            out[key] = None  # the env is reset on the next learn(); the log dir is not needed
        elif key in ("ep_info_buffer", "ep_success_buffer"):
            window = data.get("_stats_window_size", 100)
            out[key] = deque(maxlen=window if isinstance(window, int) and window > 0 else 100)
        else:
            raise _refuse(name, key, f"({item.get(':type:')}) is a pickled field this loader does not know")
    return out


# ---------------------------------------------------------------------------- loading
def load_maddpg(
    path: str | os.PathLike | io.BufferedIOBase,
    env: GymEnv | None = None,
    device: th.device | str = "auto",
    *,
    verify: bool = True,
    custom_objects: dict[str, Any] | None = None,
    allow_env_mismatch: bool = False,
    **kwargs: Any,
) -> MADDPG:
    """``MADDPG.load`` that runs no code from the file (see the module docstring).

    :param path: the model zip (``x`` finds ``x.zip``), or a binary file object.
    :param env: the env to run or train it on (as ``MADDPG.load``'s; its spaces are checked).
    :param device: torch device.
    :param verify: check the file against the sha256 in its folder's ``model_card.json``
        first, when the card lists it.
    :param custom_objects: values of your own for fields of the zip (used as given, and the
        zip's pickle of that field is ignored).
    :param allow_env_mismatch: load it on an ``env`` whose observations mean something else
        than the one it was trained on (see :meth:`sb3_pmc.maddpg.MADDPG.load`), with a warning.
    :param kwargs: attributes set on the model after loading (as ``MADDPG.load``'s).
    :return: the model.
    :raises FileNotFoundError: no such file.
    :raises ShippedFileMismatch: its hash is not the one its model card records.
    :raises UnsafeModelError: a field that could only be had by unpickling, or weights that
        are not plain tensors.
    :raises sb3_pmc.common.env_match.EnvMismatchError: ``env`` has another value of a kwarg
        that defines what an observation means than the model was trained with.
    :raises ValueError: not a zip, or not a MADDPG model (e.g. a TD3 one).
    """
    from sb3_pmc.maddpg import MADDPG

    content, file = _read_bytes(path)
    name = str(file) if file is not None else "the model"
    if verify and file is not None:
        verify_shipped(file, content)
    data = read_data(content)
    refuse_other_algorithms(data, name)
    # checked here, where the file has a name (MADDPG.load gets the bytes); warned once
    mismatch = env is not None and check_env_kwargs(
        trained_env_kwargs(data), env_kwargs_of(env), name, allow_env_mismatch=allow_env_mismatch
    )
    # a value the caller gives (kwargs are set after loading, as in SB3) is not rebuilt
    objects = safe_custom_objects(data, name, env, supplied={**kwargs, **(custom_objects or {})})
    try:
        with warnings.catch_warnings():
            if mismatch:
                warnings.simplefilter("ignore", UserWarning)
            return MADDPG.load(
                io.BytesIO(content),
                env=env,
                device=device,
                custom_objects=objects,
                allow_env_mismatch=bool(mismatch),
                **kwargs,
            )
    except pickle.UnpicklingError as err:  # torch.load(weights_only=True) met a non-tensor
        raise UnsafeModelError(f"{name}: a weights file (*.pth) holds more than tensors: {err}") from err
