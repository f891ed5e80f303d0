"""Every command in one place: ``python -m sb3_pmc <command> [flags]`` (or ``sb3-pmc <command>``).

Each command is also a module of its own (``python -m sb3_pmc.train ...``); both forms take
the same flags. ``python -m sb3_pmc`` alone lists the commands.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

#: command -> (module, one line on what it does)
COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("sb3_pmc.train", "train MADDPG / MATD3 from the YAML config (rl-zoo flags)"),
    "enjoy": ("sb3_pmc.enjoy", "watch a trained team (GIF) and print its metrics"),
    "evaluate": ("sb3_pmc.evaluate", "evaluate scripted teams and saved models on fixed episodes"),
    "paired": ("sb3_pmc.paired", "an evaluation's teams against a reference team, episode by episode"),
    "diagnose": ("sb3_pmc.diagnose", "where a learned team falls short of the heuristic"),
    "gaussian-coverage": (
        "sb3_pmc.gaussian_coverage",
        "on the rule's rollouts: is the evader near the filter's 1st, 2nd/3rd or no Gaussian",
    ),
    "collect": ("sb3_pmc.collect", "collect a filter dataset with a scripted team"),
    "shift-dataset": ("sb3_pmc.shift_dataset", "a dataset whose targets are the evader some steps ahead"),
    "fit-filter": ("sb3_pmc.fit_filter", "fit a filter (PMC, FC, LSTM, GNN, VRNN, VRNN-GNN) on a dataset"),
    "score-filter": ("sb3_pmc.score_filter", "a filter's LL, ADE and CTP on a dataset (--by-evader)"),
    "reproduce": ("sb3_pmc.reproduce", "the paper's Table 3 from scratch"),
    "learning-ablation": ("sb3_pmc.learning_ablation", "which training change helps the learned team"),
    "filter-records": (
        "sb3_pmc.filter_records",
        "which filter-fit records bench filters reuses; --migrate: to the behaviour key",
    ),
    "filter-ahead": ("sb3_pmc.filter_ahead", "filters fitted one step ahead, with Tables 1-2's metrics"),
    "filter-gaps": ("sb3_pmc.filter_gaps", "why a filter loses the evader after long gaps since a detection"),
    "online-comparison": (
        "sb3_pmc.online_comparison",
        "the filter frozen, refined online, from scratch, none",
    ),
    "generalisation": ("sb3_pmc.generalisation", "teams on maps and conditions they were not trained on"),
    "multi-evader": ("sb3_pmc.multi_evader", "several evaders: every team per evader count, the split"),
    "bench": ("sb3_pmc.bench", "benchmarks: env, filters, train, threads"),
    "demo": ("sb3_pmc.demo", "the pretrained team beside the heuristic, as a GIF"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: python -m sb3_pmc <command> [flags]   (or: sb3-pmc <command> [flags])", "", "commands:"]
    lines += [f"  {name:<{width}}  {what}" for name, (_, what) in COMMANDS.items()]
    lines += ["", "python -m sb3_pmc <command> --help: that command's flags"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Run ``argv[0]`` with the rest of ``argv`` as its flags.

    :param argv: the command and its flags (default ``sys.argv[1:]``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    name = argv[0].replace("_", "-")
    if name not in COMMANDS:
        sys.exit(f"unknown command {argv[0]!r}\n\n{usage()}")
    module = importlib.import_module(COMMANDS[name][0])
    sys.argv = [f"python -m sb3_pmc {name}", *argv[1:]]
    entry = getattr(module, "cli", None) or module.main  # cli: main plus its exit codes
    entry(argv[1:])


if __name__ == "__main__":
    main()
