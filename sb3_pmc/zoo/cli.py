"""The zoo's command line on top of it: ``python -m sb3_pmc.train`` trains a run
(:class:`~sb3_pmc.zoo.experiment.ExperimentManager`) or, with ``--optimize``, runs a worker of a
hyperparameter search (:func:`~sb3_pmc.zoo.optimize.optimize`). The parser is
:func:`sb3_pmc.zoo.experiment.build_parser` (the manager parses its argv with it).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

from sb3_pmc.zoo.experiment import ConfigError, ExperimentManager, build_parser


def main(argv: Sequence[str] | None = None, callbacks: Sequence[BaseCallback] | None = None) -> Path:
    """Train as the command line says; return the run folder (with ``--optimize``: the
    study's report folder, see :mod:`sb3_pmc.zoo.optimize`).

    :param argv: the arguments (default ``sys.argv[1:]``).
    :param callbacks: extra SB3 callbacks, run after the built-in ones.
    :raises ValueError: a bad config (key, type, class path, block), flag or seed, at start-up.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if build_parser().parse_args(argv).optimize:
        from sb3_pmc.zoo.optimize import optimize  # local: optuna is imported lazily

        return optimize(argv, callbacks)
    return ExperimentManager(argv, callbacks).run()


def cli(argv: Sequence[str] | None = None) -> None:
    """``main`` for the command line: a config error is one line and exit status 2."""
    try:
        main(argv)
    except ConfigError as err:
        build_parser().exit(2, f"error: {err}\n")
