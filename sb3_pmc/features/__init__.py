"""SB3 features extractors, one per observation variant (base, detections, filter: the frozen
filter of :mod:`sb3_pmc.filters`); the layer between the filters and what builds policies
(:mod:`sb3_pmc.maddpg`, :mod:`sb3_pmc.zoo`).

- :mod:`~sb3_pmc.features.extractors`: the extractor classes and the ``variant`` key's table.
"""
