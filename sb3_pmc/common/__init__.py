"""What every part of sb3-pmc builds on, with no knowledge of the paper's pipelines.

- :mod:`~sb3_pmc.common.vec_env`: PettingZoo ParallelEnv copies as one SB3 VecEnv (one row
  per agent, through SuperSuit);
- :mod:`~sb3_pmc.common.extractors`: the observation variants as SB3 features extractors,
  with the frozen filter;
- :mod:`~sb3_pmc.common.evaluation`: the evaluation loop (scripted teams and saved models on
  fixed episodes) and its tables;
- :mod:`~sb3_pmc.common.diagnostics` and :mod:`~sb3_pmc.common.diagnosis`: where a learned
  team falls short of the heuristic (probes, and the report ``python -m sb3_pmc.diagnose``
  prints);
- :mod:`~sb3_pmc.common.safe_load`: loading model zips without unpickling;
- :mod:`~sb3_pmc.common.single_agent`: one searcher as a Gymnasium env for single-agent SB3;
- :mod:`~sb3_pmc.common.provenance`: where a result came from, and atomic writes;
- :mod:`~sb3_pmc.common.cli`: helpers the command lines share;
- :mod:`~sb3_pmc.common.actions`: what the env makes of an action (the unit-disc rule), for
  MADDPG's ``action_rule``.
"""
