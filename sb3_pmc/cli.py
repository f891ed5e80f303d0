"""Small command-line helpers shared by the ``python -m sb3_pmc.*`` entry points."""

from __future__ import annotations

import argparse
from typing import Any

import yaml


def parse_kwargs(items: list[str] | None) -> dict[str, Any]:
    """``["max_timesteps:100", "detection_factor:7.0"]`` -> dict, rl-zoo's ``key:value`` style.

    Values are read with ``yaml.safe_load`` (numbers, booleans, lists, strings), never
    ``eval()``.

    :raises argparse.ArgumentTypeError: an item without ``:`` or with an unreadable value.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"expected key:value, got {item!r}")
        try:
            out[key] = yaml.safe_load(value)
        except yaml.YAMLError as err:
            raise argparse.ArgumentTypeError(f"cannot read the value of {key!r}: {err}") from None
    return out
