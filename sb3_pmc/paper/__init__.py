"""The paper's pipelines: its numbers, Tables 1-3, the studies beside them, benchmarks, figures.

- :mod:`~sb3_pmc.paper.numbers`: the paper's published figures;
- :mod:`~sb3_pmc.paper.table3` and :mod:`~sb3_pmc.paper.table3_records`: Table 3 from
  scratch (``python -m sb3_pmc.reproduce``) and its per-run records;
- :mod:`~sb3_pmc.paper.filter_tables` and :mod:`~sb3_pmc.paper.filter_fits`: Tables 1-2 (the
  filters), their fits and records; :mod:`~sb3_pmc.paper.filter_ahead`: the one-step-ahead
  filter study;
- :mod:`~sb3_pmc.paper.learning_ablation`: which training change helps the learned team;
- :mod:`~sb3_pmc.paper.bench_env`, :mod:`~sb3_pmc.paper.train_bench`,
  :mod:`~sb3_pmc.paper.thread_bench`: the benchmarks behind ``python -m sb3_pmc.bench``;
- :mod:`~sb3_pmc.paper.figures` and :mod:`~sb3_pmc.paper.demo`: curves, bars, replays and the
  README's demo.
"""
