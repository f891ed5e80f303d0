"""The value rules shared by every YAML config of the package: one checker per value type.

Both the training config (:mod:`sb3_pmc.zoo.config`, ``zoo_configs/maddpg.yml``) and the
filter-fitting config (:func:`sb3_pmc.filters.fit.load_filter_config`,
``zoo_configs/filters.yml``) check their keys with these checkers, so a value is taken or
refused the same way by both, with the same message. The files are read with
``yaml.safe_load`` and nothing in them is ever passed to ``eval()``.

A checker is ``check(value, key) -> normalised value``; it raises a :class:`ValueError`
``"'<key>': <problem>"`` naming the key (the callers prefix the file and block). A key of a
config is a :class:`Param`: its checker, its default and one line of documentation.

Types:

- **numbers** (:func:`number`, :func:`real`): an int or a float, finite; booleans are not
  numbers (``true`` is not 1).
- **integers** (:func:`integer`): an int, or a number with a whole value (``!!float 3e5``,
  ``3.0e5`` and ``"3e5"`` are 300000: rl-baselines3-zoo writes step counts that way).
- **numbers written as strings.** PyYAML implements YAML 1.1, whose floats need a dot:
  ``1e-3`` loads as the *string* ``"1e-3"`` (YAML 1.2 reads it as 0.001), and so does a
  ``key:value`` override on the command line (``--params lr:5e-4``,
  :func:`sb3_pmc.common.cli.parse_kwargs` reads values with ``yaml.safe_load``). The rule: where a
  number is expected, a string that is a plain decimal number -- :data:`NUMBER_STRING`,
  YAML 1.2's float syntax without ``.inf`` / ``.nan``: ``1e-3``, ``-2.5E+4``, ``.5``,
  ``3e5`` -- is that number. Nothing else is converted: not ``"nan"``, ``"inf"``,
  ``"1_000"``, ``"0x10"``, ``" 1e-3"``, ``"1e-3x"`` or an expression. The same rule reads
  the ``<number>`` of a ``lin_<number>`` schedule. Why accept them rather than refuse them:
  the writer means 0.001, refusing forces every user to learn a PyYAML quirk, and the
  zoo's remedy (``!!float 1e-3``) cannot be typed in a ``key:value`` flag without
  quoting; why not any string ``float()`` takes: it also takes ``"nan"``, ``"infinity"``
  and ``"1_0"``. ``!!float 1e-3`` and ``1.0e-3`` keep working.
- **booleans** (:func:`boolean`): ``true`` / ``false`` only (not ``"yes"``, not 1).
- **strings** (:func:`string`, :func:`choice`): a string where a string is expected stays
  the string it is.
- **lists** (:func:`int_list`): a YAML list, each item checked and named ``key[i]``.
- **mappings** (:func:`mapping`, :func:`check_keys`): a YAML mapping; an unknown key is
  refused naming the closest allowed one.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

#: A checker: ``(value, key) -> normalised value``, or a ValueError naming ``key``.
Checker = Callable[[Any, str], Any]

#: The strings read as numbers where a number is expected (YAML 1.2's float syntax, no
#: ``.inf`` / ``.nan``, no ``_`` separators, no surrounding spaces).
NUMBER_STRING = re.compile(r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?")


@dataclass(frozen=True)
class Param:
    """One allowed key of a config block.

    :param check: ``check(value, key)`` -> normalised value; raises ``ValueError``.
    :param default: used when the block omits the key (``None``: the consumer's own default).
    :param doc: one line for the documentation.
    """

    check: Checker
    default: Any = None
    doc: str = ""


def fail(key: str, problem: str) -> ValueError:
    """The error of a bad value: ``"'<key>': <problem>"``."""
    return ValueError(f"{key!r}: {problem}")


def type_name(value: Any) -> str:
    """The YAML-ish name of ``value``'s type, for messages (``None`` is ``null``)."""
    return "null" if value is None else type(value).__name__


def described(value: Any) -> str:
    """``value`` with its type, for messages: ``str 'fast'``, ``float 2.5``, ``null``."""
    return "null" if value is None else f"{type_name(value)} {value!r}"


def number_from_string(text: str) -> float | None:
    """The number a string stands for under the rule of this module, else ``None``.

    :param text: e.g. ``"1e-3"`` (-> 0.001); ``"nan"``, ``"1_000"``, ``" 1"`` -> ``None``.
    """
    return float(text) if NUMBER_STRING.fullmatch(text) else None


def number(value: Any, key: str) -> float:
    """A finite number (an int, a float, or a number string, see the module docstring).

    :raises ValueError: anything else, naming ``key``.
    """
    if isinstance(value, str):
        parsed = number_from_string(value)
        if parsed is None:
            raise fail(key, f"expected a number, got {described(value)}")
        value = parsed
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise fail(key, f"expected a number, got {described(value)}")
    if not math.isfinite(value):
        raise fail(key, f"expected a finite number, got {value!r}")
    return float(value)


def integer(minimum: int | None = None) -> Checker:
    """Checker of an integer ``>= minimum``; whole numbers (``3e5``, ``"3e5"``) count."""

    def check(value: Any, key: str) -> int:
        given = value
        if isinstance(value, str) and (parsed := number_from_string(value)) is not None:
            value = parsed
        # !!float 3e5 is a float: accept whole numbers written that way (zoo style)
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail(key, f"expected an integer, got {described(given)}")
        if minimum is not None and value < minimum:
            raise fail(key, f"must be >= {minimum}, got {value}")
        return value

    return check


def real(
    lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False, hi_open: bool = False
) -> Checker:
    """Checker of a number in ``[lo, hi]`` (``lo_open`` / ``hi_open``: that end excluded)."""

    def check(value: Any, key: str) -> float:
        x = number(value, key)
        if x < lo or (lo_open and x == lo) or x > hi or (hi_open and x == hi):
            bounds = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
            raise fail(key, f"must be in {bounds}, got {x}")
        return x

    return check


def optional(inner: Checker) -> Checker:
    """Checker of ``null`` or what ``inner`` takes."""

    def check(value: Any, key: str) -> Any:
        return None if value is None else inner(value, key)

    return check


def boolean(value: Any, key: str) -> bool:
    """``true`` or ``false``.

    :raises ValueError: anything else (``"yes"``, 1), naming ``key``.
    """
    if not isinstance(value, bool):
        raise fail(key, f"expected true or false, got {described(value)}")
    return value


def string(value: Any, key: str) -> str:
    """A string.

    :raises ValueError: anything else, naming ``key``.
    """
    if not isinstance(value, str):
        raise fail(key, f"expected a string, got {described(value)}")
    return value


def choice(*choices: Any) -> Checker:
    """Checker of one of ``choices``."""

    def check(value: Any, key: str) -> Any:
        if value not in choices:
            raise fail(key, f"expected one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    return check


def int_list(value: Any, key: str, minimum: int = 1) -> list[int]:
    """A list of integers ``>= minimum`` (layer sizes); item ``i`` is named ``key[i]``."""
    if not isinstance(value, list):
        raise fail(key, f"expected a list of layer sizes, got {described(value)}")
    return [integer(minimum)(v, f"{key}[{i}]") for i, v in enumerate(value)]


def mapping(value: Any, key: str) -> dict[Any, Any]:
    """A YAML mapping (a shallow copy).

    :raises ValueError: anything else, naming ``key``.
    """
    if not isinstance(value, dict):
        raise fail(key, f"expected a mapping, got {described(value)}")
    return dict(value)


def check_keys(block: Mapping, allowed: set[str] | Mapping[str, Any], where: str) -> None:
    """Refuse a key of ``block`` outside ``allowed``, suggesting the closest allowed one.

    :param block: the mapping to check.
    :param allowed: the allowed keys.
    :param where: the dotted name of ``block`` (``""`` at the top), prefixed to the key.
    :raises ValueError: ``unknown key '<where>.<key>' (did you mean ...?); allowed keys: ...``.
    """
    allowed = sorted(allowed)
    for key in block:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            name = f"{where}.{key}" if where else str(key)
            raise ValueError(f"unknown key {name!r}{hint}; allowed keys: {', '.join(allowed)}")


def checker_for_default(default: Any) -> Checker | None:
    """The checker of an argument whose default is ``default`` (its type is the argument's).

    Used for constructor arguments (a filter's ``hparams``): a bool, int, float or str
    default gives :func:`boolean`, :func:`integer`, :func:`number` or :func:`string`;
    anything else (``None``, a tuple) gives ``None``: the value passes as is.
    """
    if isinstance(default, bool):  # before int: bool is an int subclass
        return boolean
    if isinstance(default, int):
        return integer()
    if isinstance(default, float):
        return number
    if isinstance(default, str):
        return string
    return None
