"""Watch a trained team: ``python -m sb3_pmc.enjoy --algo maddpg --env FugitiveEscape-v0 -f logs/``.

The command line only; the library behind it is :mod:`sb3_pmc.zoo.playback`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from typing import Any

from sb3_pmc.common.cli import add_num_threads_argument, check_output_file, parse_kwargs, set_num_threads
from sb3_pmc.common.env_match import ALLOW_FLAG
from sb3_pmc.evaluate import EVAL_SEED
from sb3_pmc.zoo.config import ALGO_PRESETS, run_name
from sb3_pmc.zoo.playback import (
    GIF_FRAMES,
    find_run,
    format_metrics,
    gif_path,
    load_model,
    model_file,
    play_episode,
    saved_env_kwargs,
)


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
    p.add_argument(
        ALLOW_FLAG,
        action="store_true",
        help="play a model under env kwargs it was not trained with that change what its observations "
        "mean (max_timesteps, team size, map size, known hideouts, evader top speed)",
    )
    add_num_threads_argument(p)
    return p


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Play the episodes; return each one's metrics (``None`` for one cut short by ``-n``).

    :raises FileNotFoundError: no such run or model.
    :raises ValueError: bad flags; a model whose hash is not its model card's, or with a field
        that could only be had by unpickling (:mod:`sb3_pmc.maddpg.safe_load`), or trained under
        env kwargs that give its observations another meaning (:mod:`sb3_pmc.common.env_match`).
    """
    import fugitive_escape
    from fugitive_escape.render import save_gif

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
    model = load_model(path, env_kwargs, args.device, args.allow_env_mismatch)
    print(f"Loaded {path} ({model.num_timesteps // model.n_agents} env steps of training)")

    gif = None if args.no_render else gif_path(args.gif, args.output_folder, run, path, args.seed)
    if gif is not None:  # before the episodes, not after them
        check_output_file(gif, "--gif" if args.gif else "--output-folder")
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
