"""An SB3 model zip's ``data`` JSON, read without unpickling anything; what MADDPG.load and the
safe loader (:mod:`sb3_pmc.maddpg.safe_load`) both read first.
"""

from __future__ import annotations

import io
import json
import os
import re
import zipfile
from pathlib import Path
from typing import Any


# ---------------------------------------------------------------------------- the zip's JSON
def read_bytes(path: str | os.PathLike | io.BufferedIOBase) -> tuple[bytes, Path | None]:
    """The zip's bytes and its path (``None`` for a file object); ``x`` finds ``x.zip`` as SB3 does."""
    if isinstance(path, (str, os.PathLike)):
        p = Path(path)
        if not p.is_file() and p.suffix != ".zip" and Path(f"{p}.zip").is_file():
            p = Path(f"{p}.zip")
        if not p.is_file():
            raise FileNotFoundError(f"no model at {path}")
        return p.read_bytes(), p
    start = path.tell()
    content = path.read()
    path.seek(start)
    return content, None


def read_data(path: str | os.PathLike | io.BufferedIOBase | bytes) -> dict[str, Any]:
    """The ``data`` JSON of an SB3 model zip, as JSON (pickled fields stay base64 strings).

    :param path: the zip, a binary file object (read, then rewound) or its bytes.
    :raises FileNotFoundError: no such file.
    :raises ValueError: not a zip, or no ``data`` entry.
    """
    content = path if isinstance(path, bytes) else read_bytes(path)[0]
    name = "the model" if isinstance(path, (bytes, io.IOBase)) else str(path)
    try:
        with zipfile.ZipFile(io.BytesIO(content)) as archive:
            text = archive.read("data")
        data = json.loads(text)
    except zipfile.BadZipFile:
        raise ValueError(f"{name} is not a zip file (an SB3 model is one)") from None
    except KeyError:
        raise ValueError(f"{name} has no 'data' entry: not an SB3 model zip") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{name}: its 'data' entry is not JSON ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{name}: its 'data' entry is not a JSON object")
    return data


def is_pickled(item: Any) -> bool:
    """Whether ``item`` is a field SB3 cloudpickled (a dict with ``":serialized:"``)."""
    return isinstance(item, dict) and ":serialized:" in item


def refuse_other_algorithms(data: dict[str, Any], name: str) -> None:
    """Refuse the ``data`` of a model that is not a MADDPG one, naming its algorithm.

    :param data: the zip's ``data`` JSON (:func:`read_data`).
    :param name: the file, for the message.
    :raises ValueError: no ``n_agents`` field (e.g. a plain SB3 ``TD3`` zip).
    """
    if "n_agents" in data:
        return
    module = data.get("policy_class", {}).get("__module__") if is_pickled(data.get("policy_class")) else None
    m = re.fullmatch(r"stable_baselines3\.(\w+)\.policies", str(module))
    if m:
        algo = m.group(1).upper()
        raise ValueError(
            f"{name} is a {algo} model, not a MADDPG one (no n_agents field); "
            f"load it with stable_baselines3.{algo}.load"
        )
    raise ValueError(
        f"{name} is not a MADDPG model (no n_agents field; its policy is from {module or 'an unknown module'}); "
        "load it with the class that saved it"
    )
