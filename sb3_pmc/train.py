"""Train MADDPG / MATD3 the rl-baselines3-zoo way: ``python -m sb3_pmc.train --algo maddpg
--env FugitiveEscape-v0 --variant BaseObs``.

A thin entry point; the flags, the config schema and the log layout are documented in
:mod:`sb3_pmc.zoo.experiment` and :mod:`sb3_pmc.zoo.config`.
"""

from __future__ import annotations

from sb3_pmc.zoo.cli import ConfigError, build_parser, cli, main

__all__ = ["ConfigError", "build_parser", "cli", "main"]

if __name__ == "__main__":
    cli()
