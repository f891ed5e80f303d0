"""Small command-line helpers shared by the ``python -m sb3_pmc.*`` entry points."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn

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


#: torch threads of every ``python -m sb3_pmc.*`` command unless ``--num-threads`` says
#: otherwise. The networks here are small: on an idle 2-core machine two threads took
#: 0.84x-1.12x the time of one, and 2x-6x as long when another process held a core
#: (``python -m sb3_pmc.bench threads``, ``results/bench_threads.json``).
DEFAULT_NUM_THREADS = 1


def add_num_threads_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--num-threads`` (default :data:`DEFAULT_NUM_THREADS`; ``-1``: torch's default)."""
    parser.add_argument(
        "--num-threads",
        type=int,
        default=DEFAULT_NUM_THREADS,
        help=f"torch threads (default {DEFAULT_NUM_THREADS}: fastest for these small networks; "
        "-1: torch's default, one per core)",
    )


def set_num_threads(n: int) -> None:
    """Apply ``--num-threads``: ``n >= 1`` threads, ``-1`` leaves torch's default.

    :raises ValueError: ``n`` is 0 or below -1.
    """
    if n == -1:
        return
    if n < 1:
        raise ValueError(f"--num-threads must be >= 1 or -1 (torch's default), got {n}")
    import torch

    torch.set_num_threads(n)


def run_logged(cmd: list[str], log: Path, what: str) -> float:
    """Run ``cmd`` with one BLAS/OpenMP thread, its output appended to ``log`` (after the
    command line); return its wall time in seconds.

    :param cmd: the command line.
    :param log: the log file (its folder is made).
    :param what: what the command is, for the error (e.g. ``"training PMC-Heu seed 7"``).
    :raises RuntimeError: a non-zero exit, with the log's last lines.
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "a") as f:
        f.write(f"$ {' '.join(cmd)}\n")
        f.flush()
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, check=False)
    if proc.returncode != 0:
        tail = "".join(log.read_text().splitlines(keepends=True)[-15:])
        raise RuntimeError(f"{what} failed (exit {proc.returncode}); {log}:\n{tail}")
    return time.perf_counter() - t0


#: the exit status of a command ended by Ctrl-C (128 + SIGINT), as shells report it
INTERRUPTED_EXIT = 130


def make_writable_folder(folder: str | Path, keep_made: bool = False) -> None:
    """Make ``folder``'s missing folders and write (and remove) a probe file there: whether
    the command's files can be written, checked before its work.

    :param folder: the folder the command will write in.
    :param keep_made: keep the folders made here (training: removing its log folder again
        could pull it from a second sweep worker starting at the same moment); otherwise
        they are removed again, so a refused run leaves nothing behind.
    :raises OSError: a folder cannot be made or written in (permission, a file in the way,
        no space left...).
    """
    folder = Path(folder)
    made: list[Path] = []
    try:
        missing = [p for p in (folder, *folder.parents) if not p.exists()]
        for p in reversed(missing):
            p.mkdir()
            made.append(p)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".sb3_pmc_probe_")
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    finally:
        for p in [] if keep_made else reversed(made):
            with contextlib.suppress(OSError):
                p.rmdir()


def check_output_folder(folder: str | Path, what: str = "--out") -> None:
    """:func:`make_writable_folder` (the folders it made removed again) as a one-line error.

    :param folder: the folder the command will write in.
    :param what: the option that named it, for the message.
    :raises ValueError: one line naming ``what``, the folder and the reason (not a folder,
        permission denied, no space left...).
    """
    folder = Path(folder)
    try:
        make_writable_folder(folder)
    except OSError as err:
        reason = "not a folder" if folder.exists() and not folder.is_dir() else err.strerror or str(err)
        raise ValueError(f"{what}: cannot write in {folder}: {reason}") from None


def check_output_file(path: str | Path, what: str = "--out") -> None:
    """:func:`check_output_folder` on ``path``'s folder, and ``path`` is not a folder.

    :param path: a file the command will write.
    :param what: the option that named it, for the message.
    :raises ValueError: one line naming ``what``, the path and the reason.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what}: {path} is a folder, not a file")
    check_output_folder(path.parent, what)


@contextlib.contextmanager
def write_errors_exit(prog: str) -> Iterator[None]:
    """Turn an ``OSError`` of the writes inside (a full disk, a folder made read-only meanwhile)
    into a one-line exit naming the file; the writes are atomic, so no file is half-written.

    :param prog: the command's name, the message's prefix.
    """
    try:
        yield
    except OSError as err:
        if err.errno is None:  # e.g. FileNotFoundError("no model at ..."): not a write error
            raise
        where = f" {err.filename}" if err.filename else ""
        raise SystemExit(f"{prog}: error: cannot write{where}: {err.strerror or err}") from None


def exit_interrupted(message: str) -> NoReturn:
    """End a command stopped by Ctrl-C with one line on stderr and exit status 130.

    :param message: what was kept (e.g. ``"wrote the 3 finished teams to ..."``).
    """
    print(f"interrupted: {message}", file=sys.stderr, flush=True)
    raise SystemExit(INTERRUPTED_EXIT)


def ignore_sigint() -> None:
    """A worker process's initializer: Ctrl-C reaches the whole process group, and only the
    parent acts on it (it ends the workers), so the workers print no traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ctrl-C is ignored inside (e.g. while the finished work of an interrupted command is
    written), and handled as before after."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """A Ctrl-C inside is acted on when the block is left, e.g. around the start of worker
    processes: a ``KeyboardInterrupt`` raised while Python forks would be swallowed by its
    fork hooks ("Exception ignored in ...") and the command would carry on. (Blocking the
    signal would not do: another thread of the process may take it.) Outside the main
    thread, where no handler can be set, the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught and callable(previous):
        previous(signal.SIGINT, None)  # Python's default raises KeyboardInterrupt
