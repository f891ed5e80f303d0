"""A filter of where the evader will be when detection is checked: ``python -m sb3_pmc.filter_ahead``.

The command line only; the library behind it is :mod:`sb3_pmc.paper.filter_ahead`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_pmc.paper.filter_ahead import (
    run,
)

#: where the tables go unless --out says otherwise: never the committed results/
#: (``--out results`` replaces ``results/filter_ahead<k>.{md,json}``)
DEFAULT_OUT = Path("runs/tables")


def main(argv: list[str] | None = None) -> None:
    from sb3_pmc.fit_filter import DEFAULT_CONF

    p = argparse.ArgumentParser(prog="python -m sb3_pmc.filter_ahead", description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=1, help="steps ahead, >= 1")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="fitting seeds")
    p.add_argument("--jobs", type=int, default=2, help="fits at a time (one torch thread each)")
    p.add_argument("--data", type=Path, default=Path("data"), help="folder of heuristic_{train,test}")
    p.add_argument("--records", type=Path, default=Path("results/filter_fits"), help="fit records")
    p.add_argument("--checkpoints", type=Path, default=Path("data/filters"), help="checkpoints")
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help=f"tables (default {DEFAULT_OUT}; the committed ones: --out results)",
    )
    p.add_argument(
        "--reference", type=Path, default=Path("pretrained/pmc_heuristic.pt"), help="current-position PMC"
    )
    p.add_argument("--conf", type=Path, default=DEFAULT_CONF, help="filters YAML")
    p.add_argument("--budget", type=float, default=1.0, help="scales the YAML's epochs (at least 1)")
    args = p.parse_args(argv)
    if args.steps < 1 or args.jobs < 1 or not args.seeds or not args.budget > 0:
        p.error("--steps and --jobs must be >= 1, --budget > 0, and at least one --seeds")
    for split in ("train", "test"):
        if not (args.data / f"heuristic_{split}" / "metadata.json").is_file():
            p.error(
                f"no dataset {args.data / f'heuristic_{split}'}: run python -m sb3_pmc.bench filters first"
            )
    for path in run(args.steps, args.seeds, args.jobs, args.data, args.records, args.checkpoints, args.out,
                    args.reference, args.conf, args.budget):  # fmt: skip
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
