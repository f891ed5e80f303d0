"""Benchmarks: ``python -m sb3_pmc.bench env``, ``... filters``, ``... train`` and ``... threads``.

The command line only; the library behind it is :mod:`sb3_pmc.paper.bench_env`.
"""

from __future__ import annotations

import argparse
import time

from sb3_pmc.common.cli import check_output_file, check_output_folder
from sb3_pmc.common.provenance import provenance, write_json
from sb3_pmc.paper.bench_env import (
    bench_env,
    bench_evaders,
    print_env,
    print_evaders,
)


def build_parser() -> argparse.ArgumentParser:
    """The command line: one sub-command per benchmark."""
    parser = argparse.ArgumentParser(prog="python -m sb3_pmc.bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    _add_env(sub)
    _add_filters(sub)
    _add_filters_rt(sub)
    _add_train(sub)
    _add_threads(sub)
    return parser


def _add_env(sub) -> None:
    p_env = sub.add_parser("env", help="env steps per second and map construction time")
    p_env.add_argument("--steps", type=int, default=20_000)
    p_env.add_argument("--copies", type=int, default=8)
    p_env.add_argument("--repeats", type=int, default=3)
    p_env.add_argument("--seed", type=int, default=0)
    p_env.add_argument("--out", help="also write the numbers as JSON here")
    p_env.add_argument(
        "--evaders", type=int, nargs="+", default=None,
        help="also time the raw env with these evader counts in paired rounds (e.g. 1 2 3)",
    )  # fmt: skip
    p_env.add_argument("--rounds", type=int, default=20, help="paired rounds of --evaders")


def _add_filters(sub) -> None:
    p_f = sub.add_parser("filters", help="train all filters, write Tables 1 and 2 (RT, LL, ADE, CTP)")
    p_f.add_argument("--data-dir", default="data", help="datasets (collected here if absent)")
    p_f.add_argument("--ckpt-dir", default=None, help="fitted checkpoints (default DATA_DIR/filters)")
    p_f.add_argument("--out-dir", default="results")
    p_f.add_argument("--models", nargs="+", default=None, help="default: all six, in table order")
    p_f.add_argument(
        "--policies", nargs="+", default=["random", "heuristic"], choices=["random", "heuristic"]
    )
    p_f.add_argument("--budget", type=float, default=1.0, help="scales every model's epochs")
    p_f.add_argument("--train-episodes", type=int, default=300)
    p_f.add_argument("--test-episodes", type=int, default=100)
    p_f.add_argument("--workers", type=int, default=1, help="processes for dataset collection")
    p_f.add_argument("--conf", default=None, help="filters YAML (default zoo_configs/filters.yml)")
    p_f.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="fitting seeds")
    p_f.add_argument("--seq-seeds", type=int, default=1, help="how many seeds the sequence models get")
    p_f.add_argument(
        "--ablation", nargs="*", default=["heuristic"], help="datasets of the PMC ablation table"
    )
    p_f.add_argument("--records", default=None, help="fit records (default OUT_DIR/filter_fits)")
    p_f.add_argument("--jobs", type=int, default=2, help="fits at a time (one torch thread each)")
    p_f.add_argument("--time-limit", type=float, default=None, help="minutes; start no fit after")
    p_f.add_argument(
        "--downstream-episodes", type=int, default=50,
        help="Table 3's episodes the Highest-Prob rule plays with each PMC / FC row's filter (0: no column)",
    )  # fmt: skip


def _add_filters_rt(sub) -> None:
    p_rt = sub.add_parser("filters-rt", help="re-time every fitted filter (RT) in one quiet process")
    p_rt.add_argument("--data-dir", default="data")
    p_rt.add_argument("--ckpt-dir", default=None, help="default DATA_DIR/filters")
    p_rt.add_argument("--out-dir", default="results")
    p_rt.add_argument("--repeats", type=int, default=200)


def _add_train(sub) -> None:
    p_t = sub.add_parser("train", help="MADDPG training throughput (env steps/s with updates)")
    p_t.add_argument("--env-steps", type=int, default=20_000, help="env steps of the timed learn()")
    p_t.add_argument("--threads", type=int, default=2, help="torch threads (2: this 2-core CPU, idle)")
    p_t.add_argument("--block", default="FugitiveEscape-v0", help="zoo_configs/maddpg.yml block")
    p_t.add_argument(
        "--filter", default=None, help="PMC checkpoint of a filter block (default: an untrained PMC)"
    )
    p_t.add_argument("--seed", type=int, default=0)
    p_t.add_argument("--out", help="also write the numbers as JSON here")


def _add_threads(sub) -> None:
    p_th = sub.add_parser("threads", help="small workloads at 1 vs 2 torch threads, idle and busy")
    p_th.add_argument("--workloads", nargs="+", default=None, help="sac, maddpg, predict (default all)")
    p_th.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    p_th.add_argument("--repeats", type=int, default=3)
    p_th.add_argument(
        "--busy", choices=["no", "yes", "both"], default="both", help="an extra process spinning on a core"
    )
    p_th.add_argument("--out", help="also write the numbers as JSON here")


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:  # before the work, not after it
        if getattr(args, "out", None):
            check_output_file(args.out)
        if getattr(args, "out_dir", None):
            check_output_folder(args.out_dir, "--out-dir")
    except ValueError as err:
        parser.error(str(err))
    run = {
        "threads": _run_threads,
        "filters-rt": _run_filters_rt,
        "train": _run_train,
        "filters": _run_filters,
        "env": _run_env,
    }[args.what]
    run(parser, args)


def _write_out(args: argparse.Namespace, key: str, result) -> None:
    """``--out``: the numbers with their provenance as JSON."""
    if args.out:
        write_json(args.out, {"provenance": provenance(), key: result})
        print(f"wrote {args.out}")


def _run_threads(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from sb3_pmc.paper.thread_bench import WORKLOADS, bench_threads, print_threads

    runs = {"no": [False], "yes": [True], "both": [False, True]}[args.busy]
    try:
        results = [
            bench_threads(args.workloads or WORKLOADS, args.threads, args.repeats, busy) for busy in runs
        ]
    except ValueError as err:
        parser.error(str(err))
    for r in results:
        print_threads(r)
    _write_out(args, "threads", results)


def _run_filters_rt(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from sb3_pmc.paper.filter_tables import time_checkpoints

    ckpt = args.ckpt_dir or f"{args.data_dir}/filters"
    for r in time_checkpoints(ckpt, args.data_dir, args.out_dir, repeats=args.repeats):
        print(f"{r['policy']:<10}{r['label']:<10}{r['rt_s']:.2e} s")
    print(f"wrote {args.out_dir}/filters_rt.md")


def _run_train(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from sb3_pmc.paper.train_bench import bench_train, block_takes_filter, print_train

    if args.env_steps < 1 or args.threads < 1:
        parser.error("--env-steps and --threads must be >= 1")
    try:
        takes_filter = block_takes_filter(args.block)
    except ValueError as err:  # no such block
        parser.error(str(err))
    if args.filter is not None and not takes_filter:
        parser.error(f"--filter {args.filter}: block {args.block} has no filter (its variant is not filter)")
    result = bench_train(args.env_steps, args.threads, args.seed, args.filter, args.block)
    print_train(result)
    _write_out(args, "train", result)


def _run_filters(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from sb3_pmc.paper.filter_tables import MODELS, build_tables

    if args.budget <= 0 or args.train_episodes < 2 or args.test_episodes < 1:
        parser.error("--budget must be > 0, --train-episodes >= 2, --test-episodes >= 1")
    if (
        args.jobs < 1
        or (args.time_limit is not None and args.time_limit <= 0)
        or args.downstream_episodes < 0
    ):
        parser.error("--jobs must be >= 1, --time-limit > 0 and --downstream-episodes >= 0")
    models = tuple(args.models or MODELS)
    unknown = [m for m in models if m not in MODELS]
    if unknown:
        parser.error(f"--models: unknown {unknown}; choose from {list(MODELS)}")
    t0 = time.perf_counter()
    try:
        results = build_tables(
            args.data_dir, args.ckpt_dir, args.out_dir, models, tuple(args.policies), args.budget,
            args.train_episodes, args.test_episodes, args.conf, args.workers, tuple(args.seeds),
            args.seq_seeds, tuple(args.ablation), args.records, args.jobs,
            None if args.time_limit is None else 60 * args.time_limit,
            downstream_episodes=args.downstream_episodes,
        )  # fmt: skip
    except ValueError as err:
        parser.error(str(err))
    fits = results["fits"]
    print(
        f"fits: {fits['fitted']} fitted now, {fits['reused']} reused from their records, {fits['left']} left"
    )
    if not results["complete"]:
        print(f"stopped at the time limit; run the same command again for the {fits['left']} fits left")
        return
    _print_filter_tables(results, args.policies)
    print(f"\nwrote the tables under {args.out_dir}/ in {time.perf_counter() - t0:.0f} s")


def _print_filter_tables(results: dict, policies: list[str]) -> None:
    for policy in policies:
        print(f"\n{policy} dataset (test split, mean over seeds):")
        print(f"{'filter':<10}{'seeds':>6}{'RT (s)':>11}{'LL':>9}{'ADE':>9}{'CTP':>8}")
        for r in results[policy]:
            print(
                f"{r['label']:<10}{r['n_seeds']:>6}{r['rt_s']:>11.2e}{r['ll']:>9.3f}{r['ade']:>9.4f}"
                f"{r['ctp']:>8.3f}"
            )


def _run_env(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.steps < args.copies or args.repeats < 1:
        parser.error("--steps must be >= --copies and --repeats >= 1")
    if args.evaders is not None and (min(args.evaders) < 1 or args.rounds < 1):
        parser.error("--evaders must be evader counts >= 1 and --rounds >= 1")
    result = bench_env(args.steps, args.copies, args.repeats, args.seed)
    print_env(result)
    if args.evaders is not None:
        result["evaders"] = bench_evaders(args.evaders, args.steps // 10, args.rounds, args.seed)
        print_evaders(result["evaders"])
    _write_out(args, "env", result)


if __name__ == "__main__":
    main()
