"""A dataset whose targets are the evader's position some steps ahead: ``python -m
sb3_pmc.shift_dataset --data data/heuristic_train --out data/heuristic_train_ahead1 [--steps 1]``.

The command line only; the library behind it is :mod:`sb3_pmc.data.ahead`.
"""

from __future__ import annotations

import argparse

from sb3_pmc.common.cli import check_output_folder
from sb3_pmc.data.ahead import write_shifted

PROG = "python -m sb3_pmc.shift_dataset"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="the collected dataset folder")
    p.add_argument("--out", required=True, help="the new dataset folder")
    p.add_argument("--steps", type=int, default=1, help="steps ahead, >= 1")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = p.parse_args(argv)
    try:
        check_output_folder(args.out)
        path = write_shifted(args.data, args.out, args.steps, args.overwrite)
    except (ValueError, FileExistsError, FileNotFoundError) as err:
        p.error(str(err))
    except OSError as err:  # e.g. the disk filled up: the dataset's writes are atomic
        raise SystemExit(f"{PROG}: error: {err.filename}: {err.strerror}") from None
    print(f"wrote {path} (targets {args.steps} step(s) ahead)")


if __name__ == "__main__":
    main()
