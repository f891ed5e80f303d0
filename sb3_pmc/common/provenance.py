"""Where a result came from (command, git revision, machine) and atomic file writes.

Every file under ``results/`` is written through :func:`write_json` / :func:`write_text`
with the :func:`provenance` of the run, so a number can always be traced to the committed
command that produced it.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO


def git_revision(cwd: str | Path | None = None) -> str:
    """The current git commit (with ``-dirty`` if the tree has uncommitted changes)."""
    cwd = cwd or Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("-dirty" if dirty else "")


def machine() -> str:
    """A one-line description of this machine (CPU model, cores, OS, Python)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"


def command_line() -> str:
    """The command that is running, as a user would type it (``python -m module args``)."""
    argv = list(sys.argv)
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name:
        name = spec.name.removesuffix(".__main__")
        return shlex.join(["python", "-m", name, *argv[1:]])
    return shlex.join(["python", *argv])


def provenance(command: str | None = None) -> dict[str, str]:
    """Command, git revision, machine and UTC time of this run."""
    return {
        "command": command or command_line(),
        "git_revision": git_revision(),
        "machine": machine(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
    }


def comment_header(prov: dict[str, str]) -> str:
    """The ``# command:``, ``# git:`` and ``# machine:`` lines a CSV file starts with."""
    return f"# command: {prov['command']}\n# git: {prov['git_revision']}\n# machine: {prov['machine']}\n"


def _staged(path: Path, write: Callable[[BinaryIO], object]) -> str:
    """``write(file)`` on a new temp file in ``path``'s folder, flushed to disk: its name (the
    caller renames it into place). Nothing is left behind if it fails.

    :raises OSError: the write failed; its ``filename`` is ``path`` (a failed ``write()``
        names no file).
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise OSError(err.errno, err.strerror, str(path)) from err
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _default_file_mode())  # mkstemp makes 0600 files
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError) and err.errno is not None:
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise
    return tmp


def atomic_write(path: str | Path, write: Callable[[BinaryIO], object]) -> Path:
    """Call ``write(file)`` on a temp file in ``path``'s folder, then rename it to ``path``:
    a reader sees the old file or the whole new one, never half of it.

    :param path: destination.
    :param write: writes the content to the binary file it is given.
    :raises OSError: the write failed (e.g. no space left); its ``filename`` is ``path`` (a
        failed ``write()`` names no file), and ``path`` is as it was.
    """
    return atomic_write_all({Path(path): write})[0]


def atomic_write_all(files: Mapping[Path, bytes | Callable[[BinaryIO], object]]) -> list[Path]:
    """Write several files as one: every content goes to a temp file beside its path first,
    and only when all are written are they renamed into place. A failed write (a full disk)
    leaves every path as it was, not a new table beside an old CSV.

    :param files: path -> content (bytes, or a function writing it to the binary file it is
        given), written in this order.
    :raises OSError: a write failed; its ``filename`` is the path it was for.
    """
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            path = Path(path)
            write = data if callable(data) else (lambda f, data=data: f.write(data))
            staged.append((_staged(path, write), path))
        for tmp, path in staged:
            try:
                os.replace(tmp, path)
            except OSError as err:
                raise OSError(err.errno, err.strerror, str(path)) from err
    finally:
        for tmp, _ in staged:
            Path(tmp).unlink(missing_ok=True)  # renamed ones are gone already
    return [path for _, path in staged]


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temp file in the same folder and a rename."""
    return atomic_write(path, lambda f: f.write(data))


def _default_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def write_text(path: str | Path, text: str) -> Path:
    """Atomically write a text file."""
    return atomic_write_bytes(path, text.encode())


def json_bytes(data: Any) -> bytes:
    """``data`` as the indented JSON :func:`write_json` writes."""
    return (json.dumps(data, indent=2, default=_to_builtin) + "\n").encode()


def write_json(path: str | Path, data: Any) -> Path:
    """Atomically write ``data`` as indented JSON."""
    return atomic_write_bytes(path, json_bytes(data))


def write_table_files(
    out: str | Path, stem: str, markdown: str, rows: list[dict[str, Any]], payload: dict[str, Any],
    prov: dict[str, str],
) -> list[Path]:  # fmt: skip
    """``<out>/<stem>.md`` (``markdown``), ``.csv`` (``rows``, a provenance header first) and
    ``.json`` (``{"provenance": prov, **payload}``), each written atomically.

    :param out: the folder (made if missing).
    :param stem: the files' name without suffix.
    :param markdown: the table's markdown.
    :param rows: one dict per CSV line, the first one's keys as the header.
    :param payload: the JSON's fields beside ``provenance``.
    :param prov: :func:`provenance` of the command.
    """
    import csv
    import io

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_all(
        {
            out / f"{stem}.md": markdown.encode(),
            out / f"{stem}.csv": (comment_header(prov) + buf.getvalue()).encode(),
            out / f"{stem}.json": json_bytes({"provenance": prov, **payload}),
        }
    )


def _to_builtin(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__}")
