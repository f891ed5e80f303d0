"""The leaves every layer of sb3-pmc may use: they import no other subpackage of sb3_pmc.

- :mod:`~sb3_pmc.common.vec_env`: PettingZoo ParallelEnv copies as one SB3 VecEnv (one row
  per agent, through SuperSuit);
- :mod:`~sb3_pmc.common.schedules`: the linear schedule ``lin_<start>`` builds;
- :mod:`~sb3_pmc.common.model_card`: shipped files checked against their ``model_card.json``;
- :mod:`~sb3_pmc.common.env_match`: the env kwargs a model was trained with;
- :mod:`~sb3_pmc.common.privileged`: the evader's true state as privileged critics read it;
- :mod:`~sb3_pmc.common.provenance`: where a result came from, and atomic writes;
- :mod:`~sb3_pmc.common.records`: the studies' JSON records, reused while their key matches
  (file sha256, payload key, read / write);
- :mod:`~sb3_pmc.common.report`: the studies' markdown (provenance header, tables, mean ± std);
- :mod:`~sb3_pmc.common.schema`: the value rules of every YAML config (training and filters);
- :mod:`~sb3_pmc.common.cli`: helpers the command lines share;
- :mod:`~sb3_pmc.common.actions`: what the env makes of an action (the unit-disc rule), for
  MADDPG's ``action_rule``.

What built on the layers above moved up (old paths kept by :mod:`sb3_pmc._legacy`): the
extractors to :mod:`sb3_pmc.features`, evaluation / diagnostics / single-agent env to
:mod:`sb3_pmc.evaluation`, the safe loader to :mod:`sb3_pmc.maddpg`.
"""
