"""What an env makes of an action: the rules :class:`~sb3_pmc.maddpg.MADDPG` can apply so that
its critics learn on the action the env executes (``action_rule``).

A leaf: numpy and torch only, so ``maddpg/`` uses it without knowing the env. Each rule is
written out as the env applies it; ``tests/test_executed_actions.py`` checks it against the
env's own step.

- ``"unit_disc"``: Fugitive Escape's (``fugitive_escape.world.World.step``): each component
  clipped to [-1, 1], then a vector longer than 1 scaled to norm 1; the velocity is that
  times the searcher's top speed. The policy's square [-1, 1]^2 thus moves a searcher at
  most at its top speed, and every action with norm above 1 is executed as its direction.
"""

from __future__ import annotations

import numpy as np
import torch as th

#: the rules ``action_rule`` may name
ACTION_RULES: tuple[str, ...] = ("unit_disc",)


def check_action_rule(rule: str | None) -> str | None:
    """``rule`` if it is ``None`` or one of :data:`ACTION_RULES`.

    :raises ValueError: anything else (the message lists the rules).
    """
    if rule is not None and rule not in ACTION_RULES:
        raise ValueError(f"action_rule must be None or one of {', '.join(ACTION_RULES)}, got {rule!r}")
    return rule


def executed_actions(actions: np.ndarray, rule: str | None) -> np.ndarray:
    """The actions ``(..., d)`` as the env executes them under ``rule``, same dtype.

    :param actions: actions, the last axis one agent's action.
    :param rule: ``None`` (returned as given) or ``"unit_disc"`` (see the module docstring).
    """
    if rule is None:
        return actions
    check_action_rule(rule)
    a = np.minimum(np.maximum(actions, -1.0), 1.0)
    norm = np.sqrt((a * a).sum(axis=-1, keepdims=True))
    return (a / np.maximum(norm, 1.0)).astype(np.asarray(actions).dtype, copy=False)


def executed_actions_torch(actions: th.Tensor, rule: str | None) -> th.Tensor:
    """:func:`executed_actions` on a tensor, differentiable (inside the disc the identity;
    outside it, the gradient of the direction: no gradient along the radius).

    :param actions: ``(..., d)`` actions.
    :param rule: ``None`` (returned as given) or ``"unit_disc"``.
    """
    if rule is None:
        return actions
    check_action_rule(rule)
    a = actions.clamp(-1.0, 1.0)
    # clamp before sqrt: no sqrt'(0) at a zero action (the gradient there is that of a / 1)
    return a / a.pow(2).sum(dim=-1, keepdim=True).clamp(min=1.0).sqrt()
