"""Search spaces of ``python -m sb3_pmc.train --optimize`` (rl-baselines3-zoo's hyperparams_opt).

A sampler takes an Optuna trial and returns config overrides: dotted keys of the YAML block
(as ``-params`` takes them) and their values, in the YAML's units (env steps). The trial's
parameter names are those keys too (``net_arch`` excepted: a preset's name, since Optuna's
categorical values must be scalars), so a trial's ``params`` read as the config they set.

MADDPG and MATD3 share one space, the knobs of TD3 (rl-zoo's ``sample_td3_params``) that
matter for the Fugitive Escape team:

============================ ======================================= =====================
key                          values                                  the YAML default
============================ ======================================= =====================
``learning_rate``            log-uniform 1e-4 .. 3e-3                5e-4
``batch_size``               128, 256, 512                           256
``gamma``                    0.95, 0.97, 0.99                        0.97
``tau``                      0.005, 0.01, 0.02, 0.05                 0.01
``train_freq``               32, 64, 128 (env steps)                 64
``gradient_steps``           1, 2, 4 (per ``train_freq``)            2
``noise_std``                uniform 0.05 .. 0.4                     0.1
``net_arch``                 small (pi 64x2, qf 64x3),               small
                             medium (pi 128x2, qf 128x3)
``normalize_rewards``        false, true                             false
============================ ======================================= =====================
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

#: ``net_arch`` presets (Optuna's categorical values must be scalars)
NET_ARCHS: dict[str, dict[str, list[int]]] = {
    "small": {"pi": [64, 64], "qf": [64, 64, 64]},
    "medium": {"pi": [128, 128], "qf": [128, 128, 128]},
}


def sample_maddpg_params(trial: Any) -> dict[str, Any]:
    """Config overrides for MADDPG / MATD3 (see the module docstring).

    :param trial: an ``optuna.Trial`` (or anything with its ``suggest_*`` methods).
    :return: dotted YAML keys and values, e.g. ``{"learning_rate": 4e-4, ...}``.
    """
    net_arch = trial.suggest_categorical("net_arch", list(NET_ARCHS))
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [128, 256, 512]),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.97, 0.99]),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02, 0.05]),
        "train_freq": trial.suggest_categorical("train_freq", [32, 64, 128]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [1, 2, 4]),
        "noise_std": trial.suggest_float("noise_std", 0.05, 0.4),
        "policy_kwargs.net_arch": NET_ARCHS[net_arch],
        "normalize_rewards": trial.suggest_categorical("normalize_rewards", [False, True]),
    }


#: the search space of each ``--algo``
HYPERPARAMS_SAMPLER: dict[str, Callable[[Any], dict[str, Any]]] = {
    "maddpg": sample_maddpg_params,
    "matd3": sample_maddpg_params,
}
