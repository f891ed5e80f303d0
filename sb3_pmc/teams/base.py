"""What every scripted search team shares: the SB3-style ``predict`` interface and the
decoding of the searchers' observations (steering on the map is
:mod:`sb3_pmc.teams.steering`).

A scripted team is evaluated by exactly the code that evaluates a learned one, so it answers
``predict(observation, state, episode_start, deterministic) -> (actions, state)`` like an
SB3 policy. ``observation`` is a VecEnv batch of shape ``(n_copies * n_agents, obs_dim)``,
rows copy-major and agent-minor (row ``i`` is copy ``i // n_agents``, agent
``i % n_agents`` in ``possible_agents`` order); a single copy's ``(n_agents, obs_dim)`` is
the special case ``n_copies = 1``. The team keeps its memory (detection history, spiral
progress, targets) per env copy, sized lazily on the first call and reset for the copies
whose episode starts.

Teams read the observation only, by field name through
:class:`fugitive_escape.ObservationLayout`; ``predict`` has no access to ``infos`` or to the
world. The one exception is a reference team that declares ``needs_true_state = True``
(:class:`sb3_pmc.teams.oracle.OracleTeam`): the evaluation harness then hands it the
evader's true position through ``observe_true_state`` before every ``predict``, and never
to any other team. Randomness comes from one seeded generator per env copy, so what copy ``c`` does
depends only on its own observations, whatever the batch holds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import ObservationLayout, record_exists, record_time
from fugitive_escape.world import helicopters_grounded
from sb3_pmc.teams.steering import Steering, clip_unit


@dataclass
class TeamObservation:
    """One call's observations, decoded into cells and steps (``C`` copies, ``N`` agents).

    Team-wide fields (time, the detection record) are read from each copy's first row: the
    env gives every row of a copy the same values.
    """

    t: np.ndarray  # (C,) current step
    position: np.ndarray  # (C, N, 2) own position, cells
    others: np.ndarray  # (C, N, N - 1, 2) every other searcher relative to self, cells
    detected_now: np.ndarray  # (C, N) this searcher detects the evader now
    evader_start: np.ndarray  # (C, 2) cells
    last: np.ndarray  # (C, 5) latest team detection (t, x, y, vx, vy), steps / cells
    previous: np.ndarray  # (C, 5) the detection before it
    has_last: np.ndarray  # (C,) the latest record exists
    has_previous: np.ndarray  # (C,) the previous record exists

    @property
    def age(self) -> np.ndarray:
        """``(C,)`` steps since the latest detection (``inf`` without one)."""
        return np.where(self.has_last, self.t - record_time(self.last), np.inf)


def observation_batch(observation: np.ndarray, size: int, n_agents: int) -> np.ndarray:
    """``observation`` as a float64 ``(n_copies * n_agents, size)`` batch, or a ValueError
    naming the shape it must have (what every scripted team's ``predict`` takes).

    :param observation: the batch handed to ``predict``.
    :param size: the observation layout's size.
    :param n_agents: searchers per env copy.
    """
    obs = np.asarray(observation, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != size or obs.shape[0] % n_agents:
        raise ValueError(f"observation must have shape (n_copies * {n_agents}, {size}), got {obs.shape}")
    return obs


class ScriptedTeam:
    """Base class of the scripted search teams.

    :param config: the env's configuration (speeds, map, mountains, agent counts).
    :param seed: seed of the team's generators (one per env copy, derived from it);
        ``None`` draws fresh entropy.
    """

    name = "scripted"
    #: False for every observation-only team. True: the team reads the evader's true position
    #: (a reference row, not a search team); the evaluation harness then calls
    #: ``observe_true_state(evader_position)`` with each copy's ``(n_copies, 2)`` position in
    #: cells before every ``predict`` (:func:`sb3_pmc.evaluation.evaluation.evaluate_policy_episodes`)
    needs_true_state: bool = False

    def __init__(self, config: FugitiveConfig, seed: int | None = None) -> None:
        self.config = c = config
        self.layout = ObservationLayout.for_config(config)
        self.n_agents = n = c.n_searchers
        # the first n_search_parties identities are search parties, the rest helicopters
        self.is_helicopter = np.arange(n) >= c.n_search_parties
        self.max_speed = np.where(self.is_helicopter, c.helicopter_speed, c.search_party_speed)
        self.seed = seed
        self._seed_sequence = np.random.SeedSequence(seed)
        self.steering = Steering(c)
        self.n_copies = 0
        self.rngs: list[np.random.Generator] = []
        self._last_time = np.zeros(0)
        self._identity = self.layout["identity"]

    # -- interface -----------------------------------------------------------------------
    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for a batch of searcher observations.

        :param observation: ``(n_copies * n_agents, obs_dim)`` (or one copy's
            ``(n_agents, obs_dim)``), rows copy-major, agent-minor.
        :param state: ignored and returned unchanged (the team keeps its own memory per copy).
        :param episode_start: ``(n_copies,)`` or ``(n_copies * n_agents,)`` booleans; the
            memory of a copy is reset where it is true (for a per-row mask: any of its rows).
            A copy whose clock goes backwards is reset too.
        :param deterministic: ignored; a scripted team is a fixed function of its
            observations and its seeded generators.
        :return: ``(actions, state)``, actions ``(n_rows, 2)`` float32 in [-1, 1].
        """
        obs = observation_batch(observation, self.layout.size, self.n_agents)
        if not np.isfinite(obs).all():
            raise ValueError("observation contains NaN or inf")
        n_copies = obs.shape[0] // self.n_agents
        if n_copies != self.n_copies:
            self._allocate(n_copies)
        obs3 = obs.reshape(n_copies, self.n_agents, -1)
        start = self._episode_starts(episode_start, n_copies)
        t = np.rint(self.layout.scalar(obs3[:, 0], "time") * self.config.max_timesteps)
        start |= t < self._last_time
        self._last_time = t
        if start.any():
            self._reset_copies(np.flatnonzero(start))

        # Each row's identity one-hot says which agent it is; rows are put in identity order
        # so that the per-copy memory is indexed by agent (a no-op for env-ordered batches).
        ids = np.argmax(obs3[:, :, self._identity], axis=2)
        canonical = np.arange(self.n_agents)
        order = None if (ids == canonical).all() else np.argsort(ids, axis=1, kind="stable")
        if order is not None:
            obs3 = np.take_along_axis(obs3, order[:, :, None], axis=1)
            ids = np.take_along_axis(ids, order, axis=1)
        speed = self.max_speed[ids]  # (C, N)
        actions = self._act(self.decode(obs3), ids, speed)
        if order is not None:
            back = np.empty_like(actions)
            np.put_along_axis(back, order[:, :, None], actions, axis=1)
            actions = back
        actions = actions.reshape(-1, 2)
        if not np.isfinite(actions).all():  # never expected; a stopped searcher is safe
            actions = np.where(np.isfinite(actions), actions, 0.0)
        return clip_unit(actions).astype(np.float32), state

    def reset(self) -> None:
        """Forget every copy's memory (the next call re-sizes lazily)."""
        self.n_copies = 0

    def seed_copies(self, episode_seeds: Sequence[int]) -> None:
        """Size the team for ``len(episode_seeds)`` copies and derive copy ``c``'s generator
        from (team seed, ``episode_seeds[c]``), resetting its memory.

        The evaluation harness calls this with the episode seeds, so what a team does in an
        episode depends on that episode only, not on how episodes are batched.

        :param episode_seeds: one seed per env copy, usually the copy's episode seed.
        """
        self._allocate(len(episode_seeds))
        entropy = self._seed_sequence.entropy
        self.rngs = [
            np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(1, int(s))))
            for s in episode_seeds
        ]

    # -- to implement --------------------------------------------------------------------
    def _act(self, obs: TeamObservation, ids: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """``(C, N, 2)`` actions; rows are in identity order, ``speed`` their max speeds."""
        raise NotImplementedError

    def _allocate_state(self, n_copies: int) -> None:
        """Create the per-copy memory arrays for ``n_copies`` copies."""

    def _reset_state(self, copies: np.ndarray) -> None:
        """Reset the memory of ``copies`` (indices) to the start of an episode."""

    # -- helpers -------------------------------------------------------------------------
    def decode(self, obs3: np.ndarray) -> TeamObservation:
        """Decode a ``(C, N, obs_dim)`` batch into cells and steps.

        :param obs3: observations, one row per agent of each copy.
        """
        lay, c = self.layout, self.config
        size = c.map_size
        n_copies, n = obs3.shape[:2]
        first = obs3[:, 0]
        last = lay.get(first, "last_detection")
        previous = lay.get(first, "previous_detection")
        return TeamObservation(
            t=np.rint(lay.scalar(first, "time") * c.max_timesteps),
            position=lay.get(obs3, "own_position") * size,
            others=lay.get(obs3, "other_searchers").reshape(n_copies, n, n - 1, 2) * size,
            detected_now=lay.scalar(obs3, "detected_now") > 0.5,
            evader_start=lay.get(first, "evader_start") * size,
            last=lay.denormalise_detection(last),
            previous=lay.denormalise_detection(previous),
            has_last=record_exists(last),
            has_previous=record_exists(previous),
        )

    def grounded(self, t: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """``(C, N)`` helicopters grounded by the published battery schedule at step ``t``.

        :param t: ``(C,)`` current steps.
        :param ids: ``(C, N)`` agent identities.
        """
        return self.is_helicopter[ids] & helicopters_grounded(self.config, t)[:, None]

    def _allocate(self, n_copies: int) -> None:
        self.n_copies = n_copies
        self.rngs = [np.random.default_rng(s) for s in self._spawn(n_copies)]
        self._last_time = np.full(n_copies, -1.0)
        self._allocate_state(n_copies)
        self._reset_state(np.arange(n_copies))

    def _spawn(self, n_copies: int) -> list[np.random.SeedSequence]:
        # copy c always gets the c-th child, whatever the batch size: same seed, same copy
        return [np.random.SeedSequence(self._seed_sequence.entropy, spawn_key=(c,)) for c in range(n_copies)]

    def _reset_copies(self, copies: np.ndarray) -> None:
        self._reset_state(copies)

    def _episode_starts(self, episode_start: np.ndarray | None, n_copies: int) -> np.ndarray:
        if episode_start is None:
            return np.zeros(n_copies, dtype=bool)
        start = np.asarray(episode_start, dtype=bool).reshape(-1)
        if start.shape[0] == n_copies:
            return start.copy()
        if start.shape[0] == n_copies * self.n_agents:
            return start.reshape(n_copies, self.n_agents).any(axis=1)
        raise ValueError(
            f"episode_start must have {n_copies} (copies) or {n_copies * self.n_agents} (rows) "
            f"entries, got {start.shape[0]}"
        )


# -- adapters ----------------------------------------------------------------------------
def dict_policy(predictor, agents: Sequence[str]):
    """A PettingZoo dict policy ``policy(observations, env) -> {agent: action}`` from anything
    with SB3's ``predict`` over one copy's ``(n_agents, D)`` batch (a team or a model); its
    first call starts the episode.

    A team with ``needs_true_state`` (the oracle) is given the evader's true position, read
    from the env passed as ``policy``'s second argument (as ``play_episode`` does).

    :param predictor: a scripted team or an SB3 model.
    :param agents: the env's ``possible_agents`` (row order).
    """
    first = [True]
    truth = getattr(predictor, "needs_true_state", False) is True

    def act(observations: dict, _env=None) -> dict:
        batch = np.stack([observations[a] for a in agents])
        start = np.full(len(agents), first[0])
        first[0] = False
        if truth:
            world = getattr(getattr(_env, "unwrapped", _env), "world", None)
            if world is None:
                raise ValueError(f"{type(predictor).__name__} needs the env (its evader's true position)")
            if world.n_evaders > 1:
                predictor.observe_true_state(
                    np.asarray(world.evader_xy, dtype=np.float64)[None], world.in_game[None]
                )
            else:
                predictor.observe_true_state(np.asarray(world.evader.position, dtype=np.float64)[None])
        actions, _ = predictor.predict(batch, episode_start=start, deterministic=True)
        return {a: actions[i] for i, a in enumerate(agents)}

    return act
