"""Watch a trained team: ``python -m sb3_pmc.enjoy --algo maddpg --env FugitiveEscape-v0 -f logs/``.

Finds the run folder the way rl-baselines3-zoo does (``<folder>/<algo>/<name>_<exp id>``,
the newest run without ``--exp-id``; or a folder that holds ``<name>.zip`` directly, such as
``pretrained/``), loads the model with :func:`sb3_pmc.safe_load.load_maddpg` (no code from
the zip runs; a zip listed in its folder's ``model_card.json`` must have the sha256 recorded
there), with the env arguments of the run's ``<name>/config.yml``, then ``--env-kwargs``;
plays ``--episodes`` episodes seeded ``--seed + k`` (by default sb3_pmc.evaluate's first test
seeds) with deterministic actions, prints each episode's metrics and writes a GIF of the
first one: ``--gif PATH``, by default ``<output folder>/<run folder name>/<model>_seed<seed>.gif``
with ``-o/--output-folder`` (default ``videos``, under the working directory: never into the
folder the model is loaded from); none with ``--no-render``.

``<name>`` is the config block name: ``--env FugitiveEscape-v0 --variant BaseObs`` or
``--env FugitiveEscape-v0-BaseObs``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_pmc.cli import add_num_threads_argument, parse_kwargs, set_num_threads
from sb3_pmc.evaluate import EVAL_SEED
from sb3_pmc.zoo.config import ALGO_PRESETS, run_name
from sb3_pmc.zoo.train import get_latest_run_id

#: frames in a GIF of a whole episode, about (a full 4320-step episode draws every 15th step)
GIF_FRAMES = 300


def build_parser() -> argparse.ArgumentParser:
    """The zoo's enjoy flags."""
    p = argparse.ArgumentParser(prog="python -m sb3_pmc.enjoy", description=__doc__.splitlines()[0])
    p.add_argument("--algo", default="maddpg", choices=sorted(ALGO_PRESETS))
    p.add_argument("--env", default="FugitiveEscape-v0", help="env id, or env id + '-<variant>'")
    p.add_argument("--variant", default=None, help="config block <env>-<variant>, e.g. BaseObs")
    p.add_argument("-f", "--folder", default="logs", help="log folder, or a folder holding <name>.zip")
    p.add_argument("--exp-id", type=int, default=0, help="run number (0: the newest)")
    p.add_argument("--load-best", action="store_true", help="best_model.zip instead of the final model")
    p.add_argument(
        "--load-checkpoint", type=int, default=None, metavar="STEPS", help="rl_model_<STEPS>_steps.zip"
    )
    p.add_argument("--load-last-checkpoint", action="store_true", help="the newest rl_model_*_steps.zip")
    p.add_argument(
        "-n", "--n-timesteps", type=int, default=-1, help="stop after N env steps in all (-1: no limit)"
    )
    p.add_argument("--episodes", type=int, default=1, help="episodes to play")
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="seed of the first episode")
    p.add_argument("--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE", help="env arguments")
    p.add_argument(
        "-o", "--output-folder", default="videos", help="where the GIF goes (default: videos/ here)"
    )
    p.add_argument("--gif", default=None, help="GIF of the first episode (default in --output-folder)")
    p.add_argument(
        "--gif-every", type=int, default=None, help=f"draw every N-th step (default: ~{GIF_FRAMES} frames)"
    )
    p.add_argument("--no-render", action="store_true", help="no GIF")
    p.add_argument("--device", default="auto", help="torch device")
    add_num_threads_argument(p)
    return p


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


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Play the episodes; return each one's metrics (``None`` for one cut short by ``-n``).

    :raises FileNotFoundError: no such run or model.
    :raises ValueError: bad flags; a model whose hash is not its model card's, or with a field
        that could only be had by unpickling (:mod:`sb3_pmc.safe_load`).
    """
    import fugitive_escape
    from fugitive_escape.render import save_gif
    from sb3_pmc.safe_load import load_maddpg

    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    set_num_threads(args.num_threads)
    env_id, _, name = run_name(args.env, args.variant)
    run = find_run(args.folder, args.algo, name, args.exp_id)
    path = model_file(run, name, args.load_best, args.load_checkpoint, args.load_last_checkpoint)
    try:
        env_kwargs = {**saved_env_kwargs(run, name), **parse_kwargs(args.env_kwargs)}
    except argparse.ArgumentTypeError as err:
        raise ValueError(f"--env-kwargs: {err}") from None
    model = load_maddpg(path, device=args.device)
    print(f"Loaded {path} ({model.num_timesteps // model.n_agents} env steps of training)")

    gif = None if args.no_render else gif_path(args.gif, args.output_folder, run, path, args.seed)
    budget = args.n_timesteps if args.n_timesteps > 0 else None
    results: list[dict[str, Any] | None] = []
    for k in range(args.episodes):
        if budget is not None and budget <= 0:
            break
        render = gif is not None and k == 0
        env = fugitive_escape.make(env_id, render_mode="rgb_array" if render else None, **env_kwargs)
        try:
            every = args.gif_every or max(1, math.ceil(env.unwrapped.config.max_timesteps / GIF_FRAMES))
            metrics, frames, steps = play_episode(
                model, env, args.seed + k, budget, every if render else None
            )
            fps = env.metadata.get("render_fps", 10)
        finally:
            env.close()
        if budget is not None:
            budget -= steps
        if metrics is None:
            print(f"episode {k} (seed {args.seed + k}): stopped after {steps} steps (-n), not finished")
        else:
            print(f"episode {k} (seed {args.seed + k}): {format_metrics(metrics)}")
        if render:
            print(f"GIF of episode {k}: {save_gif(frames, gif, fps=fps)}")
        results.append(metrics)
    return results


def cli(argv: Sequence[str] | None = None) -> None:
    """``main`` for the command line: a missing run or a bad flag is one line, exit status 2."""
    try:
        main(argv)
    except (FileNotFoundError, ValueError) as err:
        build_parser().exit(2, f"error: {err}\n")


if __name__ == "__main__":
    cli(sys.argv[1:])
