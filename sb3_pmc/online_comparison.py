"""A filter that learns during MARL, against the frozen one and none:
``python -m sb3_pmc.online_comparison --heuristic-test data/heuristic_test``.

The command line only; the rows, measurements and outputs are documented in
:mod:`sb3_pmc.paper.online_comparison`. Train the runs first with
``python -m sb3_pmc.learning_ablation --configs default online_refine online_scratch baseobs``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sb3_pmc.common.cli import (
    add_num_threads_argument,
    check_output_folder,
    exit_interrupted,
    set_num_threads,
    write_errors_exit,
)
from sb3_pmc.evaluation.evaluation import EVAL_SEED
from sb3_pmc.paper.learning_ablation import DEFAULT_SEEDS, FILTER
from sb3_pmc.paper.online_comparison import ROWS, measure_all, write_outputs

PROG = "python -m sb3_pmc.online_comparison"
#: outside results/, so a trial run never replaces the committed tables
DEFAULT_OUT = Path("runs/tables")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS), help="training seeds")
    p.add_argument(
        "-n", "--episodes", type=int, default=50, help="evaluation episodes per run (Table 3's 50)"
    )
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="first episode seed (Table 3's)")
    p.add_argument(
        "--work", type=Path, default=Path("runs/learning_ablation"), help="the ablation's run folders"
    )
    p.add_argument(
        "--ablation-records",
        type=Path,
        default=Path("results/learning_ablation"),
        help="the ablation's records",
    )
    p.add_argument(
        "--records", type=Path, default=Path("results/online_filter"), help="this comparison's records"
    )
    p.add_argument("--reference", type=Path, default=Path(FILTER), help="the frozen pretrained filter")
    p.add_argument("--heuristic-test", type=Path, default=None, help="a heuristic dataset folder (optional)")
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help="the folder of the table and figure (default: %(default)s; the committed ones: --out results)",
    )
    p.add_argument("--no-progress", action="store_true")
    add_num_threads_argument(p)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if not args.reference.is_file():
        p.error(f"--reference: no filter checkpoint at {args.reference}")
    if args.heuristic_test is not None and not (args.heuristic_test / "metadata.json").is_file():
        p.error(f"--heuristic-test: {args.heuristic_test} is not a dataset folder (no metadata.json)")
    try:
        set_num_threads(args.num_threads)
        # every folder it writes in, before the work, not after it
        check_output_folder(args.out)
        check_output_folder(args.out / "figures", "--out")
        check_output_folder(args.records, "--records")
    except ValueError as err:
        p.error(str(err))
    try:
        by_config = measure_all(
            args.work, args.records, args.ablation_records, args.seeds, args.reference,
            args.episodes, args.seed, args.heuristic_test, progress=not args.no_progress,
        )  # fmt: skip
    except KeyboardInterrupt:
        exit_interrupted(f"the measured runs' records are kept in {args.records}; the same command resumes")
    if not by_config:
        p.error(f"no finished run of {', '.join(ROWS)} in {args.work}; train them with python -m "
                "sb3_pmc.learning_ablation --configs " + " ".join(ROWS))  # fmt: skip
    reference = None
    try:  # the heuristic on the ablation's validation episodes, for the figure
        ref = json.loads((args.ablation_records / "heuristic_validation.json").read_text())
        reference = {f"Heuristic ({ref['episodes']} validation episodes)": float(ref["detection_rate"])}
    except (OSError, ValueError, KeyError):
        pass
    with write_errors_exit(PROG):
        for path in write_outputs(by_config, args.out, len(args.seeds), args.heuristic_test, reference):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
