"""Evaluating teams (scripted ones and saved models) on fixed episodes, below the zoo.

- :mod:`~sb3_pmc.evaluation.evaluation`: the evaluation loop and its tables;
- :mod:`~sb3_pmc.evaluation.diagnostics` and :mod:`~sb3_pmc.evaluation.diagnosis`: where a
  learned team falls short of the heuristic (probes, and the report ``python -m
  sb3_pmc.diagnose`` prints);
- :mod:`~sb3_pmc.evaluation.single_agent`: one searcher as a Gymnasium env for single-agent SB3.
"""
