"""Watch a trained team: ``python -m sb3_pmc.enjoy --algo maddpg --env FugitiveEscape-v0 -f logs/``.

Finds the run folder the way rl-baselines3-zoo does (``<folder>/<algo>/<name>_<exp id>``,
the newest run without ``--exp-id``; or a folder that holds ``<name>.zip`` directly, such as
``pretrained/``), loads the model with :func:`sb3_pmc.maddpg.safe_load.load_maddpg` (no code from
the zip runs; a zip listed in its folder's ``model_card.json`` must have the sha256 recorded
there), with the env arguments of the run's ``<name>/config.yml``, then ``--env-kwargs`` (a
model trained under other values of the kwargs that define what an observation means is
refused unless ``--allow-env-mismatch``: :func:`load_model`);
plays ``--episodes`` episodes seeded ``--seed + k`` (by default sb3_pmc.evaluate's first test
seeds) with deterministic actions, prints each episode's metrics and writes a GIF of the
first one: ``--gif PATH``, by default ``<output folder>/<run folder name>/<model>_seed<seed>.gif``
with ``-o/--output-folder`` (default ``videos``, under the working directory: never into the
folder the model is loaded from); none with ``--no-render``.

``<name>`` is the config block name: ``--env FugitiveEscape-v0 --variant BaseObs`` or
``--env FugitiveEscape-v0-BaseObs``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_pmc.zoo.experiment import get_latest_run_id

#: frames in a GIF of a whole episode, about (a full 4320-step episode draws every 15th step)
GIF_FRAMES = 300


def find_run(folder: str | Path, algo: str, name: str, exp_id: int = 0) -> Path:
    """The run folder: ``folder`` itself if it holds ``<name>.zip``, else
    ``folder/<algo>/<name>_<exp_id>`` (the newest when ``exp_id`` is 0).

    :raises FileNotFoundError: no such run.
    """
    folder = Path(folder)
    if (folder / f"{name}.zip").is_file() and not exp_id:
        return folder
    log_path = folder / algo
    if exp_id == 0:
        exp_id = get_latest_run_id(log_path, name)
        if exp_id == 0:
            raise FileNotFoundError(f"no run of {name} in {log_path} and no {name}.zip in {folder}")
    run = log_path / f"{name}_{exp_id}"
    if not run.is_dir():
        raise FileNotFoundError(f"the run folder {run} does not exist")
    return run


def model_file(
    run: Path,
    name: str,
    load_best: bool = False,
    checkpoint: int | None = None,
    last_checkpoint: bool = False,
) -> Path:
    """Which zip of the run to load (the final ``<name>.zip`` by default).

    :raises FileNotFoundError: it is not there (the message lists what is).
    """
    if load_best:
        path = run / "best_model.zip"
    elif checkpoint is not None:
        path = run / f"rl_model_{checkpoint}_steps.zip"
    elif last_checkpoint:
        found = sorted(run.glob("rl_model_*_steps.zip"), key=lambda p: int(p.name.split("_")[2]))
        if not found:
            raise FileNotFoundError(f"no rl_model_*_steps.zip checkpoint in {run}")
        path = found[-1]
    else:
        path = run / f"{name}.zip"
    if not path.is_file():
        there = ", ".join(sorted(p.name for p in run.glob("*.zip"))) or "none"
        raise FileNotFoundError(f"{path} does not exist; models in {run}: {there}")
    return path


def gif_path(gif: str | None, output_folder: str | Path, run: Path, model: Path, seed: int) -> Path:
    """Where the GIF goes: ``gif`` if given, else ``<output_folder>/<run name>/<model>_seed<seed>.gif``
    (the run's name keeps the GIFs of ``pretrained/`` and of ``logs/.../<name>_1`` apart).

    :param gif: the ``--gif`` path, or ``None``.
    :param output_folder: ``-o/--output-folder`` (relative paths are under the working directory).
    :param run: the run folder the model is loaded from (only its name is used).
    :param model: the model zip.
    :param seed: the episode's seed.
    """
    if gif:
        return Path(gif)
    return Path(output_folder) / (run.resolve().name or "run") / f"{model.stem}_seed{seed}.gif"


def saved_env_kwargs(run: Path, name: str) -> dict[str, Any]:
    """The ``env_kwargs`` of the run's ``<name>/config.yml`` (``{}`` without one)."""
    config = run / name / "config.yml"
    if not config.is_file():
        return {}
    return dict((yaml.safe_load(config.read_text()) or {}).get("env_kwargs") or {})


def load_model(
    path: str | Path, env_kwargs: dict[str, Any], device: str = "auto", allow_env_mismatch: bool = False
):
    """The model at ``path``, loaded with :func:`sb3_pmc.maddpg.safe_load.load_maddpg`, for
    the env of ``env_kwargs``: refused when it was trained under other values of the kwargs
    that define what an observation means (:mod:`sb3_pmc.common.env_match`), unless
    ``allow_env_mismatch``.

    :param path: the model zip.
    :param env_kwargs: the arguments of the env it will play.
    :param device: torch device.
    :param allow_env_mismatch: play it under such other values anyway (with a warning).
    :raises sb3_pmc.common.env_match.EnvMismatchError: such a mismatch (both values named).
    :raises ValueError: bad env kwargs; a file the safe loader refuses.
    """
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.common.env_match import check_env_kwargs, plain_env_kwargs, trained_env_kwargs
    from sb3_pmc.maddpg.safe_load import load_maddpg

    config = FugitiveConfig.from_kwargs(**env_kwargs)
    model = load_maddpg(path, device=device)
    check_env_kwargs(
        trained_env_kwargs(model), plain_env_kwargs(config), str(path), allow_env_mismatch=allow_env_mismatch
    )
    return model


def play_episode(
    model, env, seed: int, max_steps: int | None = None, render_every: int | None = None
) -> tuple[dict[str, Any] | None, list[np.ndarray], int]:
    """One episode on the raw ParallelEnv, every agent acting through ``model.predict`` on
    the stacked observations (rows in ``possible_agents`` order, as in the VecEnv).

    :param model: the trained model.
    :param env: a Fugitive Escape ParallelEnv (``render_mode="rgb_array"`` to draw frames).
    :param seed: the episode's seed.
    :param max_steps: stop after this many steps.
    :param render_every: draw every N-th step (and the first and last); ``None``: no frames.
    :return: the episode metrics (``None`` if stopped before the end), the frames, the steps.
    """
    from fugitive_escape.render import play_episode as play
    from fugitive_escape.render import with_legend
    from sb3_pmc.teams import dict_policy

    frames: list[np.ndarray] = []
    draw = (lambda *_: frames.append(with_legend(env.render()))) if render_every else None
    metrics, steps = play(
        env, dict_policy(model, env.possible_agents), seed, max_steps, render_every or 1, draw
    )
    return metrics or None, frames, steps


def format_metrics(m: dict[str, Any]) -> str:
    """One line of episode metrics."""
    return (
        f"detection rate {m['detection_rate']:.3f}, closest distance {m['closest_distance']:.3f}, "
        f"team reward {m['reward']:.3f}, length {m['length']}, "
        f"reached hideout {'yes' if m['reached_hideout'] else 'no'}"
    )
