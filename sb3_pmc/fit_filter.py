"""Fit a filter: ``python -m sb3_pmc.fit_filter --model pmc --data DIR --out PATH``.

Reads the model's block of ``zoo_configs/filters.yml`` (or ``--conf``), applies
``--params key:value`` overrides (``lr:5e-4``, ``hparams.hidden:24``, ``epochs:20``), trains
on the dataset folder ``--data`` with a validation split by whole episodes, keeps the best
checkpoint by validation NLL at ``--out`` and prints a summary. ``--tensorboard-log DIR``
writes TensorBoard scalars to ``DIR/<model>_<n>``.

An existing ``--out`` file is refused unless ``--overwrite`` (it is then replaced at the
first validated epoch). The checkpoint says whether the fit finished: a run killed midway
leaves one marked unfinished, which ``load_filter`` refuses (see
:mod:`sb3_pmc.filters.base`).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from sb3_pmc.common.cli import check_output_file, check_output_folder, parse_kwargs
from sb3_pmc.zoo.config import default_config_path

#: the shipped filter config (package data: found from a wheel as from the repository)
DEFAULT_CONF = default_config_path("filters")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; ``--model`` choices are the registered architectures."""
    from sb3_pmc.filters import FILTERS

    parser = argparse.ArgumentParser(prog="python -m sb3_pmc.fit_filter", description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, choices=sorted(FILTERS))
    parser.add_argument("--data", required=True, help="training dataset folder")
    parser.add_argument("--out", required=True, help="checkpoint file for the best model (.pt)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    parser.add_argument("--conf", default=None, help=f"filter config (default: {DEFAULT_CONF})")
    parser.add_argument(
        "--params", nargs="*", default=[], metavar="KEY:VALUE", help="config overrides, e.g. lr:5e-4"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tensorboard-log", default=None, help="TensorBoard log folder")
    parser.add_argument("--max-rows", type=int, default=None, help="subsample the training rows")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default: 1 for the detection filters, whose ops are too small to "
        "split; torch's default for the sequence filters)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def summary(model: str, result, config: dict) -> str:
    """A few lines on how the fit went and where the checkpoint is."""
    lines = [
        f"{model}: {result.epochs_run}/{config['epochs']} epochs, {result.seconds_per_epoch:.2f} s/epoch"
    ]
    if result.stopped_reason:
        lines.append(f"  stopped: {result.stopped_reason}")
    if result.path is None:
        lines.append("  no checkpoint written")
    else:
        best = result.history[result.best_epoch - 1]
        lines.append(
            f"  best epoch {result.best_epoch}: val NLL {result.best_val_nll:.4f} "
            f"(LL {best['val_ll']:.4f}, ADE {best['val_ade']:.4f}, CTP {best['val_ctp']:.4f})"
        )
        lines.append(f"  checkpoint: {result.path}")
    if result.tensorboard_dir is not None:
        lines.append(f"  TensorBoard: {result.tensorboard_dir}")
    return "\n".join(lines)


def main(argv: list[str] | None = None):
    """Parse the command line, fit, print the summary; returns the :class:`FitResult`."""
    from sb3_pmc.data.dataset import DatasetError, load_dataset
    from sb3_pmc.filters.fit import fit_filter, load_filter_config

    parser = build_parser()
    args = parser.parse_args(argv)
    conf = Path(args.conf) if args.conf else DEFAULT_CONF
    if not conf.is_file():
        parser.error(f"filter config {conf} not found; pass --conf PATH")
    if args.max_rows is not None and args.max_rows < 1:
        parser.error("--max-rows must be >= 1")
    if args.threads is not None and args.threads < 1:
        parser.error("--threads must be >= 1")
    from sb3_pmc.filters import FILTERS

    threads = args.threads
    if threads is None and FILTERS[args.model].input_kind == "detections":
        threads = 1
    try:
        overrides = parse_kwargs(args.params)
    except argparse.ArgumentTypeError as err:
        parser.error(f"--params: {err}")
    try:
        config = load_filter_config(conf, args.model, overrides)
    except ValueError as err:
        parser.error(str(err))
    out = Path(args.out)
    if out.is_dir():
        parser.error(f"--out {out} is a folder; give the checkpoint file (.pt)")
    if out.exists() and not args.overwrite:
        parser.error(f"--out {out} exists; pass --overwrite to replace it")
    try:  # before the fit, not after it
        check_output_file(out)
        if args.tensorboard_log:
            check_output_folder(args.tensorboard_log, "--tensorboard-log")
    except ValueError as err:
        parser.error(str(err))
    try:
        dataset = load_dataset(args.data)
    except (DatasetError, FileNotFoundError) as err:
        parser.error(f"--data: {err}")

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    result = fit_filter(
        args.model,
        dataset,
        args.out,
        config["hparams"],
        epochs=config["epochs"],
        batch_size=config["batch_size"],
        lr=config["lr"],
        weight_decay=config["weight_decay"],
        patience=config["patience"],
        val_fraction=config["val_fraction"],
        seed=args.seed,
        tensorboard_log=args.tensorboard_log,
        progress=not args.no_progress,
        max_rows=args.max_rows,
        num_threads=threads,
    )
    print(summary(args.model, result, config))
    if result.path is None:
        sys.exit(1)
    return result


if __name__ == "__main__":
    main()
