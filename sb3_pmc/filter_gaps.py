"""Why a filter loses the evader after long gaps since the last detection: ``python -m sb3_pmc.filter_gaps``.

The command line only; the library behind it is :mod:`sb3_pmc.paper.filter_gaps`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

#: where the report goes unless --out says otherwise: never the committed results/
DEFAULT_OUT = Path("runs/tables")


def _pair(text: str) -> tuple[str, Path]:
    label, sep, path = text.partition("=")
    if not sep or not label or not path:
        raise argparse.ArgumentTypeError(
            f"expected LABEL=PATH (LABEL@DATASET=PATH for one dataset), got {text!r}"
        )
    return label, Path(path)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m sb3_pmc.filter_gaps", description=__doc__.split("\n")[0])
    p.add_argument(
        "--filter", type=_pair, action="append", required=True, metavar="LABEL[@DATASET]=PATH",
        help="a fitted detections filter (PMC, FC); with @DATASET only on that dataset (repeat)",
    )  # fmt: skip
    p.add_argument(
        "--datasets", nargs="+", default=["heuristic", "random"], help="test splits <data>/<name>_test"
    )
    p.add_argument("--data", type=Path, default=Path("data"), help="folder of <dataset>_test")
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help=f"report folder (default {DEFAULT_OUT}; committed: results)",
    )
    args = p.parse_args(argv)
    for _, path in args.filter:
        if not path.is_file():
            p.error(f"--filter {path}: no such file")
    datasets = [(d, args.data / f"{d}_test") for d in args.datasets]
    for name, folder in datasets:
        if not (folder / "metadata.json").is_file():
            p.error(f"no dataset {folder}: run python -m sb3_pmc.bench filters first (it collects {name})")
    from sb3_pmc.paper.filter_gaps import run

    try:
        written = run(args.filter, datasets, args.out)
    except ValueError as err:
        p.error(str(err))
    for path in written:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
