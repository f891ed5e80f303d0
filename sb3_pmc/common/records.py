"""Small JSON records of finished work, reused while their key matches (a leaf: stdlib only).

Every study that can stop and go on later (Table 3's runs, the learning ablation, the filter
fits, the online-filter comparison) keeps one JSON record per finished unit of work under a
*key*: a sha256 over everything that defines the result. A later run computes the key again
and reuses the record when the keys are equal; another key means other settings, and the
work is done again. This module is what they share:

- :func:`file_sha256`: a file's hash (a model, a filter checkpoint: the same file under
  another path is the same input);
- :func:`payload_key` / :func:`text_key`: the key of a JSON payload (sorted keys) or of a text;
- :func:`read_record`: the record at a path if it has the key; a corrupt file reads as no
  record, or, for studies that must not guess, is refused with one line naming the file;
- :func:`write_record`: an atomic write (a reader sees the old record or the new one).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_pmc.common.provenance import write_json


def file_sha256(path: str | os.PathLike) -> str:
    """The hex sha256 of a file's bytes (read in 1 MiB blocks).

    :param path: the file.
    :raises OSError: it cannot be read.
    """
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def payload_key(payload: Any) -> str:
    """The hex sha256 of ``payload`` as JSON with sorted keys (values JSON cannot hold, such as
    paths, count as their ``str``): equal payloads, equal keys, whatever the dict order.

    :param payload: plain JSON values (dicts, lists, strings, numbers, booleans, ``None``).
    """
    return text_key(json.dumps(payload, sort_keys=True, default=str))


def text_key(text: str) -> str:
    """The hex sha256 of ``text`` (UTF-8)."""
    return hashlib.sha256(text.encode()).hexdigest()


def read_record(
    path: str | os.PathLike,
    key: str | None = None,
    *,
    refuse_as: str | None = None,
    redo: str = "do that work again",
    fields: Sequence[str] = (),
) -> dict[str, Any] | None:
    """The record at ``path`` if there is one and (when ``key`` is given) it has this key.

    :param path: the record's JSON file.
    :param key: the key it must hold under ``"key"``; ``None``: any record.
    :param refuse_as: ``None``: a file that is not a JSON object (or lacks one of ``fields``)
        reads as no record, so the work is done again over it. Else what the record is
        (e.g. ``"Table 3 run record"``): such a file is refused with a ValueError of one
        line, ``<refuse_as> <path> is corrupt ...; delete it to <redo>``.
    :param redo: what deleting a refused record does (the end of that message).
    :param fields: fields every record holds; a file without one of them is corrupt.
    :return: the record, or ``None`` (no file, another key, or a corrupt file not refused).
    :raises ValueError: a corrupt file, when ``refuse_as`` is given.
    """
    path = Path(path)
    if refuse_as is None:
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(record, dict) or any(f not in record for f in fields):
            return None
        return record if key is None or record.get("key") == key else None
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except ValueError as err:
        raise ValueError(f"{refuse_as} {path} is corrupt ({err}); delete it to {redo}") from None
    if not isinstance(record, dict):
        raise ValueError(
            f"{refuse_as} {path} is corrupt: expected a JSON object, got {type(record).__name__}"
        )
    missing = [f for f in fields if f not in record]
    if missing:
        raise ValueError(f"{refuse_as} {path} lacks {', '.join(missing)}; delete it to {redo}")
    return record if key is None or record.get("key") == key else None


def write_record(path: str | os.PathLike, record: dict[str, Any]) -> Path:
    """Write ``record`` to ``path`` as indented JSON, atomically (temp file and rename).

    :param path: the record's file (its folder is made if missing).
    :param record: the record (its ``"key"`` included).
    :return: ``path``.
    """
    return write_json(path, record)
