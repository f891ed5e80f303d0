"""Digests of the filter features extractor's outputs with one evader, to show that
``n_evaders=1`` builds the extractor of before evaders could be several.

Each case is a set of the ``"filter"`` variant's options; for each, the extractor is built
on the env's layout with a seeded, untrained PMC filter, and the record holds: its features
of fixed random observations and of real env observations (``forward`` and
``forward_joint``), its compact critic input and the prior actions, as arrays; sha256
digests of its feature names and its saved keyword arguments (the checkpoint path left
out); its state dict's keys and the sizes.

The arrays are compared to float rounding, not bit for bit: two CPU kinds of this
workplace (with and without AVX-512) round the same torch code differently in the last
bits (byte digests of them, which this reference held first, failed on the other kind).

``tests/data/extractor_one_evader_reference.{json,npz}`` were written by running this file
against the code from before the extractor read several evaders (commit 1da5335)::

    PYTHONPATH=<that checkout>:<that checkout>/envs python tests/extractor_one_evader_reference.py \\
        tests/data/extractor_one_evader_reference

``tests/test_extractor_multi_evader.py`` computes the same on today's code.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from typing import Any

import numpy as np
import torch

#: (name, options of the "filter" variant); "bounded" is the PMC-Heu-Bounded block's
CASES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("paper", {}),
    ("bounded", {"append_last_detection": True, "offset_unit": 50.0, "prior_action": "top_gaussian"}),
    ("radial", {"append_last_detection": True, "offset_unit": 50.0, "offset_squash": "radial"}),
    ("units_prior", {"offset_unit": 20.0, "prior_action": "top_gaussian"}),
)
ENV_KWARGS = {"max_timesteps": 30}


def _observations(layout) -> tuple[torch.Tensor, torch.Tensor]:
    """``(64, D)`` random observations within the layout's bounds, and ``(4, 6, D)`` joint
    observations of two env copies (reset and three random steps' worth)."""
    from sb3_pmc.common.vec_env import make_parallel_vec_env

    rng = np.random.default_rng(0)
    random = rng.uniform(layout.low, layout.high, size=(64, layout.size)).astype(np.float32)
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=ENV_KWARGS, seed=0)
    try:
        steps = [venv.reset()]
        n = venv.n_agents
        for _ in range(6):
            obs, *_ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
            steps.append(obs)
    finally:
        venv.close()
    joint = np.concatenate(steps).reshape(-1, n, layout.size)
    return torch.as_tensor(random), torch.as_tensor(joint)


def case_record(
    fx: Any, kwargs: dict[str, Any], random: torch.Tensor, joint: torch.Tensor
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(exact, arrays)`` of one extractor (see the module docstring): what must be equal,
    and the float outputs, compared to rounding."""
    b, a, d = joint.shape
    with torch.no_grad():
        features = fx(random)
        env_features = fx(joint.reshape(b * a, d))
        joint_features = fx.forward_joint(joint)
        critic = fx.critic_input(joint)
    exact = {
        "features_dim": fx.features_dim,
        "critic_input_dim": fx.critic_input_dim(a),
        "feature_names": hashlib.sha256(json.dumps(fx.feature_names).encode()).hexdigest(),
        "kwargs": hashlib.sha256(
            json.dumps({k: v for k, v in kwargs.items() if k != "filter_checkpoint"}, sort_keys=True).encode()
        ).hexdigest(),
        "state_dict_keys": sorted(fx.state_dict()),
    }
    arrays = {"features": features, "env_features": env_features, "joint_features": joint_features,
              "critic_input": critic}  # fmt: skip
    if fx.prior_action is not None:
        arrays["prior_actions"] = fx.prior_actions(env_features)
    return exact, {k: np.asarray(v, dtype=np.float32) for k, v in arrays.items()}


def build(layout, options: dict[str, Any], checkpoint: str):
    """The extractor of ``options`` on ``layout`` with ``checkpoint``, and its kwargs."""
    import gymnasium

    from sb3_pmc.features.extractors import FilterFeaturesExtractor, observation_variant_kwargs
    from sb3_pmc.zoo.experiment import agent_max_speeds

    options = dict(options)
    if options.get("prior_action"):
        from sb3_pmc.common.vec_env import make_parallel_vec_env

        venv = make_parallel_vec_env(n_copies=1, env_kwargs=ENV_KWARGS, seed=0)
        options["agent_speeds"] = agent_max_speeds(ENV_KWARGS, venv.possible_agents)
        venv.close()
    kwargs = observation_variant_kwargs("filter", layout, checkpoint, **options)
    space = gymnasium.spaces.Box(layout.low, layout.high, dtype=np.float32)
    return FilterFeaturesExtractor(space, **kwargs), kwargs


def reference(folder: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Every case's ``(exact, arrays)`` (:func:`case_record`), the filter saved under
    ``folder``: ``({case: exact}, {"<case>/<output>": array})``."""
    from fugitive_escape import FugitiveConfig, ObservationLayout
    from sb3_pmc.filters import PMCFilter

    torch.set_num_threads(1)
    layout = ObservationLayout.for_config(FugitiveConfig(**ENV_KWARGS))
    checkpoint = os.path.join(folder, "pmc.pt")
    torch.manual_seed(0)
    PMCFilter(layout, hidden=8).save(checkpoint)
    random, joint = _observations(layout)
    exact, arrays = {}, {}
    for name, options in CASES:
        fx, kwargs = build(layout, options, checkpoint)
        exact[name], outputs = case_record(fx, kwargs, random, joint)
        arrays.update({f"{name}/{k}": v for k, v in outputs.items()})
    return exact, arrays


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python tests/extractor_one_evader_reference.py OUT (writes OUT.json and OUT.npz)")
    with tempfile.TemporaryDirectory() as tmp:
        exact, arrays = reference(tmp)
    with open(sys.argv[1] + ".json", "w") as f:
        f.write(json.dumps({"commit": "1da5335", "cases": exact}, indent=1, sort_keys=True) + "\n")
    np.savez_compressed(sys.argv[1] + ".npz", **arrays)
