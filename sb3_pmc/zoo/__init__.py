"""Training the rl-baselines3-zoo way: YAML hyperparameters, zoo flags, zoo log layout.

- :mod:`sb3_pmc.zoo.config`: the schema of ``zoo_configs/maddpg.yml`` (allowed keys and
  types, class paths from an allow-list, ``lin_`` schedules) and the conversion of its
  env-step counts into SB3's units;
- the value rules it shares with the filter-fitting config (numbers, integers, numbers
  written as strings) are :mod:`sb3_pmc.common.schema`'s (``sb3_pmc.zoo.schema`` still
  imports, as an old path);
- :mod:`sb3_pmc.zoo.callbacks`: evaluation (``best_model.zip``, ``evaluations.npz``,
  ``eval/*`` scalars), atomic checkpoints, per-episode team reward (``rollout/*`` and
  ``progress_episodes.csv``), exploration-noise decay and the progress bar;
- :mod:`sb3_pmc.zoo.experiment`: the training loop behind ``python -m sb3_pmc.train``.

**Units.** Every step count a user writes (YAML ``n_timesteps``, ``learning_starts``,
``buffer_size``, ``train_freq``; flags ``-n``, ``--eval-freq``, ``--save-freq``) is in *env
steps* (one step of one env copy, all agents together). SB3 counts agent rows, so the
loader multiplies ``n_timesteps``, ``learning_starts`` and ``buffer_size`` by ``n_agents``,
and turns ``train_freq`` into VecEnv steps: ``max(1, round(train_freq / n_envs))``.
"""

from sb3_pmc.zoo.config import ALLOWED_CLASSES, HYPERPARAMS, LinearSchedule, ResolvedConfig

__all__ = ["ALLOWED_CLASSES", "HYPERPARAMS", "LinearSchedule", "ResolvedConfig"]
