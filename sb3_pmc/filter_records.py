"""The filter-fit records: which ones ``bench filters`` would reuse, and moving records of
older keys on: ``python -m sb3_pmc.filter_records [--migrate [--code-at REV ...]]``.

Without ``--migrate`` it fits and writes nothing: for every record under ``--records`` it
says whether the planner would reuse it (its job's key, and a behaviour that matches
today's code's up to rounding) or not (that fit would run again). With ``--migrate`` every
record of an older key that today's code would accept gets today's key and behaviour
summary, written atomically, nothing else changed (``--dry-run``: only say so): a
``behaviour-1`` record whose key this machine's code gives, or a record of the code-text key
whose code is today's or that of a ``--code-at`` revision whose fit behaves as today's on
the record's probe. The others are left alone and listed.
The library behind it is :mod:`sb3_pmc.paper.filter_fit_keys`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

PROG = "python -m sb3_pmc.filter_records"


def _data_dirs(data: Path, datasets: list[str]) -> dict[str, tuple[Path, Path]]:
    """dataset -> (training folder, test folder) under ``data``, the present ones only."""
    dirs = {d: (data / f"{d}_train", data / f"{d}_test") for d in datasets}
    return {d: pair for d, pair in dirs.items() if all((p / "metadata.json").is_file() for p in pair)}


def _print(outcomes: dict[str, list[str]], what: dict[str, str]) -> None:
    for outcome, names in outcomes.items():
        if names:
            print(f"{len(names)} {what[outcome]}: {', '.join(names)}")


def main(argv: list[str] | None = None) -> None:
    from sb3_pmc.common.cli import set_num_threads
    from sb3_pmc.paper.filter_fit_keys import migrate_keys, plan_records

    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--records", type=Path, default=Path("results/filter_fits"), help="the fit records")
    p.add_argument("--data", type=Path, default=Path("data"), help="folder of <dataset>_{train,test}")
    p.add_argument("--datasets", nargs="+", default=None, help="default: the records' folders")
    p.add_argument("--migrate", action="store_true", help="give records of an older key today's key")
    p.add_argument(
        "--code-at", nargs="+", default=[], metavar="REV", help="git revisions that may have fitted records"
    )
    p.add_argument(
        "--dry-run", action="store_true", help="with --migrate: say what would change, write nothing"
    )
    args = p.parse_args(argv)
    if not args.records.is_dir():
        p.error(f"--records {args.records} is not a folder")
    if (args.code_at or args.dry_run) and not args.migrate:
        p.error("--code-at and --dry-run go with --migrate")
    datasets = args.datasets or sorted(d.name for d in args.records.iterdir() if d.is_dir())
    dirs = _data_dirs(args.data, datasets)
    if not dirs:
        p.error(f"no dataset of {', '.join(datasets)} under --data {args.data} (<dataset>_train and _test)")
    set_num_threads(1)
    try:
        if not args.migrate:
            _print(plan_records(args.records, dirs), PLAN_WORDS)
            return
        outcomes = migrate_keys(args.records, dirs, args.code_at, args.dry_run)
    except (ValueError, RuntimeError) as err:
        p.error(str(err))
    _print(
        outcomes,
        {
            **MIGRATE_WORDS,
            "migrated": "would be given today's key" if args.dry_run else MIGRATE_WORDS["migrated"],
        },
    )


PLAN_WORDS = {
    "reused": "reused (their job's key, a behaviour that today's code matches)",
    "refit": "would be fitted again (another key or behaviour)",
    "no_data": "of datasets not under --data (not checked)",
    "unreadable": "unreadable (not a record: fitted over)",
}
MIGRATE_WORDS = {
    "migrated": "given today's key",
    "current": "already of today's key",
    "stale": "left alone (an older key of no accepted code or this machine's rounding, or that code fits otherwise)",
    "no_data": "of datasets not under --data (left alone)",
    "unreadable": "unreadable (left alone)",
}

if __name__ == "__main__":
    main()
