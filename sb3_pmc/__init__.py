"""sb3-pmc: PMC-MADDPG on Stable-Baselines3 for the Fugitive Escape domain.

``sb3_pmc.MADDPG`` (a TD3 subclass with centralised critics) and
``sb3_pmc.FilterFeaturesExtractor`` (a frozen pretrained filter inside any SB3 policy) are
imported on first use, so the torch-free tools (collection, scripted teams) start fast.
"""

from sb3_pmc import _legacy
from sb3_pmc.version import __version__

_legacy.install()  # modules that moved keep their old import paths (pickled in model zips)

__all__ = ["MADDPG", "FilterFeaturesExtractor", "__version__"]

_LAZY = {"MADDPG": "sb3_pmc.maddpg", "FilterFeaturesExtractor": "sb3_pmc.features.extractors"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sb3_pmc' has no attribute {name!r}")
