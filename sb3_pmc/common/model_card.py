"""Shipped files checked against their folder's ``model_card.json`` (a leaf: stdlib and common/).

A shipped folder (``pretrained/``, written by ``python -m sb3_pmc.reproduce --ship DIR``)
holds a ``model_card.json`` whose ``"sha256"`` maps the name of every shipped file (the model
zips, the filter checkpoints) to its hash. Every loader of such a file checks it here first:
:func:`sb3_pmc.maddpg.safe_load.load_maddpg` for the zips and
:func:`sb3_pmc.filters.load_filter` for the filter checkpoints, so every command that loads
them (``evaluate``, ``enjoy``, ``diagnose``, ``train``'s ``filter_checkpoint`` and ``-i``, the
demo) refuses a changed or damaged file with one line naming the file, both hashes and the
card. A file no card lists (``data/filters/...``, a run folder's zips) is not checked.

It catches a damaged or swapped file; it is no defence against someone who can also rewrite
the card (the safe loader is, for the zips). ``python -m sb3_pmc.reproduce --rehash-shipped
DIR`` re-records the hashes after a deliberate change.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from sb3_pmc.common.records import file_sha256

#: the model card in a shipped folder; its ``"sha256"`` maps file names to hashes
CARD_NAME = "model_card.json"


class ShippedFileMismatch(ValueError):
    """A shipped file whose sha256 is not the one its folder's model card records."""


def sha256_of(path: str | os.PathLike) -> str:
    """The hex sha256 of a file (:func:`sb3_pmc.common.records.file_sha256`)."""
    return file_sha256(path)


def record_hashes(folder: str | os.PathLike, names: list[str]) -> dict[str, str]:
    """``{name: sha256}`` of the files ``names`` of ``folder`` (what a model card records).

    :raises FileNotFoundError: one of them is not there.
    """
    folder = Path(folder)
    return {name: sha256_of(folder / name) for name in sorted(names)}


def recorded_hash(path: str | os.PathLike) -> str | None:
    """The sha256 that the ``model_card.json`` beside ``path`` records for it (``None``: no
    card, or the card does not list the file).

    :raises ShippedFileMismatch: the card is not readable JSON with a ``sha256`` mapping.
    """
    path = Path(path)
    card = path.parent / CARD_NAME
    if not card.is_file():
        return None
    try:
        hashes = json.loads(card.read_text()).get("sha256") or {}
        if not isinstance(hashes, dict):
            raise TypeError(f'"sha256" is a {type(hashes).__name__}, not a mapping')
    except (ValueError, TypeError, AttributeError) as err:
        raise ShippedFileMismatch(f"the model card {card} is not readable ({err}); restore it") from None
    expected = hashes.get(path.name)
    return None if expected is None else str(expected)


def verify_shipped(
    path: str | os.PathLike,
    content: bytes | None = None,
    error: type[ShippedFileMismatch] = ShippedFileMismatch,
) -> str | None:
    """Check ``path`` against the sha256 its folder's ``model_card.json`` records.

    :param path: a shipped file (e.g. ``pretrained/FugitiveEscape-v0.zip``).
    :param content: the file's bytes, when already read (so the bytes checked are the bytes
        used).
    :param error: the exception raised on a mismatch (a subclass, so a loader's callers can
        catch it with that loader's own errors).
    :return: the hash checked, or ``None`` when no card in the folder lists the file.
    :raises ShippedFileMismatch: the hash differs (the message names the file, both hashes,
        the card and what to do).
    """
    expected = recorded_hash(path)
    if expected is None:
        return None
    actual = hashlib.sha256(content).hexdigest() if content is not None else sha256_of(path)
    if actual != expected:
        folder = Path(path).parent
        raise error(
            f"{path} is not the file its model card {folder / CARD_NAME} lists: sha256 expected "
            f"{expected}, got {actual}. It was changed or damaged after it was shipped: restore it "
            f"(e.g. git checkout -- {path}) or ship again (python -m sb3_pmc.reproduce --ship {folder}); "
            f"if you changed it on purpose, re-record the hashes: "
            f"python -m sb3_pmc.reproduce --rehash-shipped {folder}"
        )
    return actual
