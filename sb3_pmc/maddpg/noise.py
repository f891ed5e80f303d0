"""Exploration noise the way the authors' MADDPG adds it, one process per VecEnv row.

The authors' ``OUNoise`` is a discrete-time Ornstein-Uhlenbeck process, one step per env
step: ``x += theta * (mu - x) + sigma * N(0, 1)``, output ``scale * x``, ``x = mu`` at each
episode start, with theta 0.15, sigma 15 and the output scale decayed linearly from 0.1 to
0 over the first 75 % of training. Its stationary std is
``scale * sigma / sqrt(1 - (1 - theta)^2)`` ~ 2.85 at the start: an action in ``[-1, 1]``
plus this noise, clipped, is mostly +-1, held for ~7 steps (the lag-k autocorrelation is
``(1 - theta)^k``). SB3's :class:`~stable_baselines3.common.noise.OrnsteinUhlenbeckActionNoise`
is another process (``dt = 1e-2`` by default) and has no output scale: decaying its sigma
is not the same schedule. :class:`DiscreteOUActionNoise` is the authors' process.

:class:`PerAgentActionNoise` keeps one independent noise per row of the agents-as-envs
VecEnv (row ``r`` is agent ``r % n_agents`` of copy ``r // n_agents``), each with its
agent's multiplier (e.g. :func:`speed_multipliers`: the same noise in cells per step for
every agent). It is a :class:`~stable_baselines3.common.noise.VectorizedActionNoise`, so
SB3's ``learn`` does not wrap it again and resets each row when its episode ends.

Every draw uses numpy's global generator, as SB3's noises do, so a model's ``seed`` fixes it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import DTypeLike
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, VectorizedActionNoise

#: the authors' OU values (their ``OUNoise``: theta 0.15, sigma 15, output scale 0.1)
AUTHORS_THETA = 0.15
AUTHORS_SIGMA = 15.0
AUTHORS_SCALE = 0.1


def _floats(values: np.ndarray) -> str:
    """``[0.0, 15.0]``: exact values (``str(ndarray)`` rounds to 8 digits), for the repr
    that :mod:`sb3_pmc.maddpg.safe_load` reads back."""
    return repr(np.asarray(values, dtype=float).tolist())


class DiscreteOUActionNoise(ActionNoise):
    """The authors' discrete-time Ornstein-Uhlenbeck noise, scaled at the output.

    Each call: ``x <- x + theta * (mean - x) * dt + sigma * sqrt(dt) * N(0, 1)``, then
    ``scale * x``; :meth:`reset` sets ``x = mean``. With ``dt = 1`` (the default) this is
    the authors' ``OUNoise`` exactly. A decay schedule changes :attr:`scale` only, so the
    process itself (its correlation over steps) stays the same while its output shrinks.

    :param mean: long-run mean ``mu`` (also the state after :meth:`reset`), one per action
        dimension.
    :param sigma: the process's noise scale, per dimension (the authors': 15).
    :param theta: mean reversion per step, ``0 < theta * dt < 2`` (the authors': 0.15).
    :param dt: time step (1: one env step).
    :param scale: output multiplier (the authors': 0.1, decayed to 0).
    :param dtype: dtype of the output (the state is float64).
    """

    def __init__(
        self,
        mean: np.ndarray,
        sigma: np.ndarray,
        theta: float = AUTHORS_THETA,
        dt: float = 1.0,
        scale: float = 1.0,
        dtype: DTypeLike = np.float32,
    ) -> None:
        self._mu = np.asarray(mean, dtype=float)
        self._sigma = np.broadcast_to(np.asarray(sigma, dtype=float), self._mu.shape).copy()
        if not 0.0 < theta * dt < 2.0:
            # |1 - theta dt| >= 1: the process does not settle (no stationary std)
            raise ValueError(f"theta * dt must be in (0, 2), got theta={theta}, dt={dt}")
        self._theta = float(theta)
        self._dt = float(dt)
        self.scale = float(scale)
        self._dtype = dtype
        self.state = self._mu.copy()
        super().__init__()

    @property
    def stationary_std(self) -> np.ndarray:
        """Std of the output once the process has settled, per dimension:
        ``scale * sigma * sqrt(dt) / sqrt(1 - (1 - theta dt)^2)`` (the exact discrete-time
        value, not the continuous ``sigma / sqrt(2 theta)``)."""
        a = 1.0 - self._theta * self._dt
        return np.abs(self.scale) * self._sigma * np.sqrt(self._dt) / np.sqrt(1.0 - a * a)

    def __call__(self) -> np.ndarray:
        self.state = (
            self.state
            + self._theta * (self._mu - self.state) * self._dt
            + self._sigma * np.sqrt(self._dt) * np.random.normal(size=self._mu.shape)
        )
        return (self.scale * self.state).astype(self._dtype)

    def reset(self) -> None:
        """Start again from ``mean`` (the authors reset at each episode start)."""
        self.state = self._mu.copy()

    def __repr__(self) -> str:
        return (
            f"DiscreteOUActionNoise(mu={_floats(self._mu)}, sigma={_floats(self._sigma)}, "
            f"theta={self._theta!r}, dt={self._dt!r}, scale={self.scale!r})"
        )


def speed_multipliers(max_speeds: Sequence[float]) -> np.ndarray:
    """Per-agent noise multipliers ``min(max_speeds) / max_speeds[i]``.

    An action is a velocity command times the agent's top speed, so the same noise in
    action units moves a fast agent further: a helicopter (127 cells per step) would
    wander far wider than its detection range (7-25 cells) while a search party (20)
    barely moves. With these multipliers every agent's noise is the same in cells per step,
    that of the slowest agent.

    :param max_speeds: each agent's top speed (any unit), in row order.
    :raises ValueError: an empty list, or a speed that is not a finite number > 0.
    """
    speeds = np.asarray(max_speeds, dtype=float)
    if speeds.ndim != 1 or speeds.size == 0 or not np.all(np.isfinite(speeds) & (speeds > 0)):
        raise ValueError(f"max speeds must be finite numbers > 0, one per agent, got {list(max_speeds)}")
    return speeds.min() / speeds


class PerAgentActionNoise(VectorizedActionNoise):
    """One independent copy of ``base_noise`` per VecEnv row, with a multiplier per agent.

    Row ``r`` is agent ``r % n_agents`` of env copy ``r // n_agents`` (the layout of
    :func:`sb3_pmc.common.vec_env.make_parallel_vec_env`); its noise is ``multipliers[agent] * scale`` in
    amplitude: the std of a :class:`~stable_baselines3.common.noise.NormalActionNoise`
    (its ``sigma``), the output scale of a :class:`DiscreteOUActionNoise`. :meth:`set_scale`
    changes ``scale`` on every row (a decay schedule). SB3 resets the rows of finished
    episodes with ``reset(indices=[row])``.

    :param base_noise: a ``NormalActionNoise`` (its ``sigma`` must be the same in every
        dimension unless ``scale`` is given) or a ``DiscreteOUActionNoise``.
    :param n_envs: VecEnv rows (copies x agents).
    :param multipliers: one per agent of a copy (``None``: all 1).
    :param scale: the amplitude before the multipliers (``None``: the base noise's own,
        its ``sigma`` or its ``scale``).
    :raises ValueError: another noise class, ``n_envs`` not a whole number of copies, or a
        multiplier that is not a finite number >= 0.
    """

    def __init__(
        self,
        base_noise: ActionNoise,
        n_envs: int,
        multipliers: Sequence[float] | None = None,
        scale: float | None = None,
    ) -> None:
        if not isinstance(base_noise, NormalActionNoise | DiscreteOUActionNoise):
            # SB3's OU takes a new sigma only into its state, step by step: no output scale
            raise ValueError(
                f"PerAgentActionNoise takes a NormalActionNoise or a DiscreteOUActionNoise, "
                f"not {type(base_noise).__name__}"
            )
        mult = np.ones(1) if multipliers is None else np.asarray(multipliers, dtype=float)
        if mult.ndim != 1 or mult.size == 0 or not np.all(np.isfinite(mult) & (mult >= 0)):
            raise ValueError(f"multipliers must be finite numbers >= 0, one per agent, got {multipliers}")
        if int(n_envs) % mult.size:
            raise ValueError(f"n_envs={n_envs} rows is not a whole number of copies of {mult.size} agents")
        if scale is None:
            scale = self._own_scale(base_noise)
        super().__init__(base_noise, n_envs)
        self.n_agents = int(mult.size)
        # plain floats: SB3's JSON keeps them as numbers, which sb3_pmc.maddpg.safe_load reads back
        self.multipliers = [float(m) for m in mult]
        self.scale = float(scale)
        self.set_scale(self.scale)

    @staticmethod
    def _own_scale(noise: ActionNoise) -> float:
        if isinstance(noise, DiscreteOUActionNoise):
            return noise.scale
        sigma = np.asarray(noise._sigma, dtype=float)
        if sigma.size and not np.all(sigma == sigma.flat[0]):
            raise ValueError(f"a NormalActionNoise with sigma {sigma} has no single scale: pass scale=")
        return float(sigma.flat[0]) if sigma.size else 0.0

    def row_multipliers(self) -> np.ndarray:
        """The multiplier of each row, ``(n_envs,)``."""
        return np.asarray(self.multipliers)[np.arange(self.n_envs) % self.n_agents]

    def set_scale(self, scale: float) -> None:
        """Set every row's amplitude to its multiplier times ``scale``.

        :param scale: the schedule's current value (a Normal noise's std, a
            :class:`DiscreteOUActionNoise`'s output scale).
        """
        self.scale = float(scale)
        for noise, mult in zip(self.noises, self.row_multipliers(), strict=True):
            if isinstance(noise, DiscreteOUActionNoise):
                noise.scale = float(mult) * self.scale  # the process runs on; only its output shrinks
            else:
                noise._sigma = np.full(np.shape(noise._mu), float(mult) * self.scale)

    def __repr__(self) -> str:
        return (
            f"PerAgentActionNoise(base_noise={self.base_noise!r}, n_envs={self.n_envs}, "
            f"multipliers={self.multipliers!r}, scale={self.scale!r})"
        )


def set_noise_scale(noise: ActionNoise | None, scale: float) -> None:
    """Set the amplitude of any of these noises to ``scale`` (what a decay schedule does).

    :class:`PerAgentActionNoise`: :meth:`~PerAgentActionNoise.set_scale` (times each
    agent's multiplier). :class:`DiscreteOUActionNoise`: its output scale. SB3's Normal and
    Ornstein-Uhlenbeck noises: their ``sigma``. A ``VectorizedActionNoise``: each row.

    :param noise: the model's ``action_noise`` (``None``: nothing to do).
    :param scale: the new amplitude.
    """
    if noise is None:
        return
    if isinstance(noise, PerAgentActionNoise):
        noise.set_scale(scale)
        return
    rows = noise.noises if isinstance(noise, VectorizedActionNoise) else [noise]
    for row in rows:
        if isinstance(row, DiscreteOUActionNoise):
            row.scale = float(scale)
        else:  # SB3's Normal and OU noises both keep _sigma
            row._sigma = np.full_like(np.asarray(row._sigma, dtype=float), scale)
