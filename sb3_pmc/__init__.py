"""sb3-pmc: PMC-MADDPG on Stable-Baselines3 for the Fugitive Escape domain."""

from sb3_pmc.version import __version__

__all__ = ["__version__"]
