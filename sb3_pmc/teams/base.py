"""What every scripted search team shares: the SB3-style ``predict`` interface, the decoding
of the searchers' observations, and steering on the map (map edge, mountain detours).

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
world. Randomness comes from one seeded generator per env copy, so what copy ``c`` does
depends only on its own observations, whatever the batch holds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import ObservationLayout

_EPS = 1e-9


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
        return np.where(self.has_last, self.t - self.last[:, 0], np.inf)


class ScriptedTeam:
    """Base class of the scripted search teams.

    :param config: the env's configuration (speeds, map, mountains, agent counts).
    :param seed: seed of the team's generators (one per env copy, derived from it);
        ``None`` draws fresh entropy.
    """

    name = "scripted"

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
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.layout.size or obs.shape[0] % self.n_agents:
            raise ValueError(
                f"observation must have shape (n_copies * {self.n_agents}, {self.layout.size}), "
                f"got {obs.shape}"
            )
        if not np.isfinite(obs).all():
            raise ValueError("observation contains NaN or inf")
        n_copies = obs.shape[0] // self.n_agents
        if n_copies != self.n_copies:
            self._allocate(n_copies)
        obs3 = obs.reshape(n_copies, self.n_agents, -1)
        start = self._episode_starts(episode_start, n_copies)
        t = np.rint(self.layout.get(obs3[:, 0], "time")[:, 0] * self.config.max_timesteps)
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
            t=np.rint(lay.get(first, "time")[:, 0] * c.max_timesteps),
            position=lay.get(obs3, "own_position") * size,
            others=lay.get(obs3, "other_searchers").reshape(n_copies, n, n - 1, 2) * size,
            detected_now=lay.get(obs3, "detected_now")[:, :, 0] > 0.5,
            evader_start=lay.get(first, "evader_start") * size,
            last=lay.denormalise_detection(last),
            previous=lay.denormalise_detection(previous),
            # a missing record has t = MISSING_TIME (-1); real ones have t >= 0
            has_last=last[:, 0] > -0.5,
            has_previous=previous[:, 0] > -0.5,
        )

    def grounded(self, t: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """``(C, N)`` helicopters grounded by the published battery schedule at step ``t``.

        :param t: ``(C,)`` current steps.
        :param ids: ``(C, N)`` agent identities.
        """
        c = self.config
        cycle = c.helicopter_flight_steps + c.helicopter_recharge_steps
        return self.is_helicopter[ids] & ((t[:, None] % cycle) >= c.helicopter_flight_steps)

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


# -- geometry ----------------------------------------------------------------------------
def dict_policy(predictor, agents: Sequence[str]):
    """A PettingZoo dict policy ``policy(observations, env) -> {agent: action}`` from anything
    with SB3's ``predict`` over one copy's ``(n_agents, D)`` batch (a team or a model); its
    first call starts the episode.

    :param predictor: a scripted team or an SB3 model.
    :param agents: the env's ``possible_agents`` (row order).
    """
    first = [True]

    def act(observations: dict, _env=None) -> dict:
        batch = np.stack([observations[a] for a in agents])
        start = np.full(len(agents), first[0])
        first[0] = False
        actions, _ = predictor.predict(batch, episode_start=start, deterministic=True)
        return {a: actions[i] for i, a in enumerate(agents)}

    return act


def clip_unit(a: np.ndarray) -> np.ndarray:
    """Scale each row of ``(..., 2)`` to norm at most 1 (as the env does)."""
    norm = np.sqrt((a * a).sum(axis=-1, keepdims=True))
    # the norm bounds each component; the clip only guards against rounding
    return np.minimum(np.maximum(a / np.maximum(norm, 1.0), -1.0), 1.0)


def steer(position: np.ndarray, target: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """The action that moves at ``speed`` toward ``target`` and lands on it when within reach.

    :param position: ``(..., 2)`` cells.
    :param target: ``(..., 2)`` cells.
    :param speed: ``(...)`` max speed of each agent.
    """
    return clip_unit((target - position) / speed[..., None])


def unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(direction, norm)`` of ``(..., 2)`` vectors; a zero vector has direction 0."""
    norm = np.sqrt((v * v).sum(axis=-1))
    return v / np.maximum(norm, _EPS)[..., None], norm


def segment_hits_box(p0: np.ndarray, p1: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether each segment ``p0 -> p1`` meets each axis-aligned box (Liang-Barsky).

    :param p0: ``(R, 2)`` segment starts.
    :param p1: ``(R, 2)`` segment ends.
    :param boxes: ``(B, 4)`` boxes ``(x_min, x_max, y_min, y_max)``.
    :return: ``(R, B)`` booleans.
    """
    d = (p1 - p0)[:, None, :]  # (R, 1, 2)
    start = p0[:, None, :]
    lo = boxes[None, :, 0::2]  # (1, B, 2): x_min, y_min
    hi = boxes[None, :, 1::2]
    parallel = np.abs(d) < _EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        ra, rb = (lo - start) / d, (hi - start) / d
    near = np.where(parallel, -np.inf, np.minimum(ra, rb))
    far = np.where(parallel, np.inf, np.maximum(ra, rb))
    outside = (parallel & ((start < lo) | (start > hi))).any(-1)
    t0 = np.maximum(near.max(-1), 0.0)
    t1 = np.minimum(far.min(-1), 1.0)
    return ~outside & (t0 <= t1)


def inside_boxes(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(R, B)``: whether each point of ``(R, 2)`` lies in each box of ``(B, 4)``."""
    q = p[:, None, :]
    return ((q >= boxes[None, :, 0::2]) & (q <= boxes[None, :, 1::2])).all(-1)


class Steering:
    """Targets made reachable: clipped into the map, pushed out of mountains, and routed
    around a mountain that blocks the straight line (via a corner of its bounding box).

    Each plus-shaped mountain is two rectangles (its arms). A blocked straight line goes to
    the visible corner of the mountain's bounding box (inflated by ``corner_margin``) that
    starts the shortest way around the box to the target; from inside the box (a notch of
    the plus) the only visible corner is the notch's own, so every way out starts there.

    :param config: the env's map size and mountains.
    :param margin: clearance kept from the arms (cells; positions are rounded to cells).
    :param corner_margin: clearance of the detour corners from the bounding box.
    """

    def __init__(self, config: FugitiveConfig, margin: float = 1.5, corner_margin: float = 12.0) -> None:
        self.map_size = config.map_size
        long_half, short_half = config.mountain_arm_length // 2, config.mountain_arm_width // 2
        arms, corners = [], []
        for cx, cy in config.mountain_centers:
            # the mask covers cells c - h .. c + h; a cell is the unit square at its index
            pair = []
            for hx, hy in ((long_half, short_half), (short_half, long_half)):
                pair.append([cx - hx - margin, cx + hx + 1 + margin, cy - hy - margin, cy + hy + 1 + margin])
            arms.append(pair)
            lo_x, hi_x = cx - long_half - corner_margin, cx + long_half + 1 + corner_margin
            lo_y, hi_y = cy - long_half - corner_margin, cy + long_half + 1 + corner_margin
            corners.append([[lo_x, lo_y], [hi_x, lo_y], [hi_x, hi_y], [lo_x, hi_y]])
        self.arms = np.array(arms, dtype=np.float64).reshape(-1, 2, 4)
        self.corners = np.array(corners, dtype=np.float64).reshape(-1, 4, 2)
        self._flat_arms = self.arms.reshape(-1, 4)
        self._edges = np.sqrt(((np.roll(self.corners, -1, axis=1) - self.corners) ** 2).sum(-1))
        step = 1.0  # push-out lands one cell past a face
        self._faces = np.stack(
            [self._flat_arms[:, 0] - step, self._flat_arms[:, 1] + step,
             self._flat_arms[:, 2] - step, self._flat_arms[:, 3] + step], 1
        ).reshape(-1)  # fmt: skip
        self._face_axis = np.tile([0, 0, 1, 1], len(self._flat_arms))

    def clip(self, p: np.ndarray) -> np.ndarray:
        """Points clipped into the map ``[0, map_size - 1]^2``."""
        return np.clip(p, 0.0, self.map_size - 1.0)

    def in_mountain(self, p: np.ndarray) -> np.ndarray:
        """Whether each point of ``(R, 2)`` lies in an (inflated) mountain arm."""
        return inside_boxes(p, self._flat_arms).any(-1)

    def push_out(self, p: np.ndarray) -> np.ndarray:
        """Points of ``(R, 2)`` inside a mountain moved to the nearest free point outside."""
        p = p.copy()
        inside = self.in_mountain(p)
        if not inside.any():
            return p
        q = p[inside]
        # candidates: the point moved just past each face of each arm, along one axis
        cand = np.repeat(q[:, None, :], self._faces.shape[0], axis=1)  # (k, faces, 2)
        cand[:, self._face_axis == 0, 0] = self._faces[self._face_axis == 0]
        cand[:, self._face_axis == 1, 1] = self._faces[self._face_axis == 1]
        cand = self.clip(cand)
        blocked = self.in_mountain(cand.reshape(-1, 2)).reshape(cand.shape[:2])
        dist = np.sqrt(((cand - q[:, None]) ** 2).sum(-1))
        dist[blocked] = np.inf
        p[inside] = cand[np.arange(len(q)), np.argmin(dist, axis=1)]
        return p

    def blocked(self, p0: np.ndarray, p1: np.ndarray, mountain: int) -> np.ndarray:
        """Whether each segment ``p0 -> p1`` crosses an arm of ``mountain``."""
        return segment_hits_box(p0, p1, self.arms[mountain]).any(-1)

    def waypoint(self, position: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Where to head for now to reach ``target`` (a detour corner when blocked).

        :param position: ``(R, 2)`` agent positions.
        :param target: ``(R, 2)`` targets (already inside the map, outside mountains).
        """
        target = target.copy()
        if not len(self.arms):
            return target
        hits = segment_hits_box(position, target, self._flat_arms).reshape(len(target), -1, 2).any(-1)
        if not hits.any():
            return target
        for m in range(len(self.arms)):
            # later mountains see the targets already re-routed around earlier ones
            hit = hits[:, 0] if m == 0 else self.blocked(position, target, m)
            if not hit.any():
                continue
            idx = np.flatnonzero(hit)
            s, g = position[idx], target[idx]
            corners = self.corners[m]  # (4, 2)
            k = len(idx)
            s_rep = np.repeat(s, 4, axis=0)
            c_rep = np.tile(corners, (k, 1))
            d_sc = np.sqrt(((s[:, None] - corners[None]) ** 2).sum(-1))
            inside_map = ((corners >= 0) & (corners <= self.map_size - 1)).all(-1)[None]
            visible = ~self.blocked(s_rep, c_rep, m).reshape(k, 4) & inside_map
            # a corner we stand on is done: the detour continues from it
            visible &= d_sc > 2.0
            # length of the way on from each corner: straight when it sees the target, else
            # along the box edges to a corner that does (at most two more corners)
            sees_g = ~self.blocked(c_rep, np.repeat(g, 4, axis=0), m).reshape(k, 4) & inside_map
            on = np.where(sees_g, np.sqrt(((corners[None] - g[:, None]) ** 2).sum(-1)), np.inf)
            edge = self._edges[m]  # edge[i]: corner i to corner i + 1
            for _ in range(2):
                on = np.minimum(
                    on,
                    np.minimum(np.roll(on, -1, axis=1) + edge, np.roll(on, 1, axis=1) + np.roll(edge, 1)),
                )
                on = np.where(inside_map, on, np.inf)
            cost = np.where(visible, d_sc + on, np.inf)
            best = np.argmin(cost, axis=1)
            none = ~np.isfinite(cost[np.arange(k), best])
            best[none] = np.argmin(np.where(d_sc[none] > 2.0, d_sc[none], np.inf), axis=1)
            target[idx] = self.clip(corners[best])
        return target

    def reachable(self, target: np.ndarray) -> np.ndarray:
        """Targets of ``(R, 2)`` clipped into the map and pushed out of mountains."""
        return self.push_out(self.clip(target))
