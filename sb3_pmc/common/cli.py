"""Small command-line helpers shared by the ``python -m sb3_pmc.*`` entry points."""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path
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
