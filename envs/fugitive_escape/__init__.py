"""Fugitive Escape: adversarial search and tracking with sparse detections, as a PettingZoo env.

``parallel_env(**kwargs)`` gives the native ParallelEnv, ``env(**kwargs)`` its AEC version;
``make("FugitiveEscape-v0", **kwargs)`` builds it by id. Details of spaces, arguments,
rewards and versions are in :mod:`fugitive_escape.fugitive_escape_v0`.
"""

from fugitive_escape import fugitive_escape_v0
from fugitive_escape.config import FugitiveConfig
from fugitive_escape.fugitive_escape_v0 import ENV_ID, env, parallel_env, raw_env
from fugitive_escape.observation import OBSERVATION_VERSION, OBSERVATION_VERSION_MULTI, ObservationLayout
from fugitive_escape.registry import make, register, registered_ids

register(ENV_ID, parallel_env)

__version__ = "0.1.0"
__all__ = [
    "ENV_ID",
    "OBSERVATION_VERSION",
    "OBSERVATION_VERSION_MULTI",
    "FugitiveConfig",
    "ObservationLayout",
    "env",
    "fugitive_escape_v0",
    "make",
    "parallel_env",
    "raw_env",
    "register",
    "registered_ids",
]
