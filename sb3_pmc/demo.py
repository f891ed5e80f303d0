"""The README's main job on its small embedded default: one episode of the heuristic team.

``python -m sb3_pmc.demo`` simulates one Fugitive Escape episode with the scripted
heuristic search team, writes an animated GIF of the map and prints the episode metrics
(detection rate, closest distance, reward, length, whether the evader reached a hideout).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import fugitive_escape
from sb3_pmc.teams import dict_policy, make_team


def run_demo(
    out: str | Path = "demo_output",
    seed: int = 0,
    team: str = "heuristic",
    max_steps: int = 300,
    every: int = 2,
) -> dict:
    """Simulate one episode, save ``<out>/episode_<team>_seed<seed>.gif``, return its metrics.

    :param out: output folder.
    :param seed: episode seed (map, spawn, hideouts, detections) and team seed.
    :param team: scripted team name (``random``, ``heuristic``, ``eed``).
    :param max_steps: stop after this many steps even if the episode goes on.
    :param every: render every ``every``-th step into the GIF.
    """
    from fugitive_escape.render import record_episode

    env = fugitive_escape.parallel_env(render_mode="rgb_array")
    policy = dict_policy(make_team(team, env.config, seed=seed), env.possible_agents)
    path = Path(out) / f"episode_{team}_seed{seed}.gif"
    metrics = record_episode(env, policy, path, seed=seed, max_steps=max_steps, every=every)
    if not metrics:  # cut at max_steps: the metrics so far
        metrics = env.world.metrics.summary(reached_hideout=False)
    return dict(metrics, gif=str(path))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_pmc.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="demo_output", help="folder for the GIF")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--team", default="heuristic", choices=["random", "heuristic", "eed"])
    parser.add_argument("--max-steps", type=int, default=300)
    args = parser.parse_args(argv)
    if args.max_steps < 1:
        parser.error("--max-steps must be >= 1")
    m = run_demo(args.out, args.seed, args.team, args.max_steps)
    print(f"\nEpisode metrics ({args.team} team, seed {args.seed}):")
    print(f"  detection rate   : {m['detection_rate']:.3f}  (search parties / helicopter)")
    print(f"  closest distance : {m['closest_distance']:.4f}  (/ map size)")
    print(f"  reward           : {m['reward']:.3f}  (team total per step)")
    print(f"  length           : {m['length']} steps")
    print(f"  reached hideout  : {m['reached_hideout']}")
    print(f"GIF of the map: {m['gif']}")


if __name__ == "__main__":
    main()
