"""Where a trained search team falls short of a scripted one, measured on the same episodes.

Every diagnostic runs through :func:`sb3_pmc.evaluation.evaluation.evaluate_policy_episodes` (the same
seeds, batching and team seeding as Table 3), so two teams, or a team and a modified copy of
it, are compared episode by episode. Nothing here changes the env: the state is read from
the observations and ``infos`` handed to the harness's ``on_step`` hook (``evader_position``,
``evader_velocity``, ``detected_by``, ``camera_detected``, ``evader_mode``, ``t``) and from
the env's own terrain (:func:`fugitive_escape.terrain.get_terrain`, cached per process).

- :func:`swap_gap`: the model as it is, and with the chosen agents' actions replaced by
  "full speed toward the mean of the filter's heaviest Gaussian"; the gap is
  ``swapped - as_is`` (positive: following the filter alone detects more).
- :func:`lead_override_gain`: the same with the actions of searchers close to a fresh
  detection replaced by steering to where the evader will be (last detected position plus
  its velocity); the gain is ``overridden - as_is``.
- :func:`contact_profile`: for any team, how close its best-placed searcher is in units of
  its certain range ``r100`` (``fugitive_escape.detection.certain_range``: the distance
  within which detection is certain for that searcher's type, the terrain at its cell and
  the evader's speed of the step), who detects, how often contact is lost and regained,
  detection by the filter's confidence, and by the evader's mode.
- :func:`critic_action_alignment`: whether each search party's centralised critic pulls its
  action toward the filter's heaviest Gaussian (cosine of ``dQ_i / da_i`` with that
  direction) and whether it rates the actor's action above "go to the Gaussian".
- :func:`diagnostics_scalars`: a few cheap scalars of the above for TensorBoard.

``python -m sb3_pmc.diagnose MODEL.zip`` (:mod:`sb3_pmc.diagnose`) prints them side by side
with the heuristic and writes JSON.

Conventions
-----------
- A *step* is one env step; its outcome is the team's detection at the end of it (after the
  searchers and the evader moved), as the episode metrics count it. "Detected" means a
  search party or helicopter detected the evader (camera-only steps do not count, as in
  the detection rate); camera detections are reported separately.
- Distances in ``r100`` units use the searchers that can detect at that step (a grounded
  helicopter cannot), at their positions when detection is checked.
- The filter's confidence of a step is the weight of its heaviest Gaussian on the
  observation the team acted on (before the step), paired with that step's outcome.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.detection import certain_range
from fugitive_escape.observation import (
    ObservationLayout,
    record_exists,
    record_position,
    record_time,
    record_velocity,
)
from fugitive_escape.terrain import get_terrain
from fugitive_escape.world import helicopters_grounded
from sb3_pmc.common.privileged import evader_states
from sb3_pmc.evaluation.evaluation import evaluate_policy_episodes
from sb3_pmc.teams.steering import Steering, steer

#: First seed of the diagnostic episodes: the training callback's validation seeds
#: (``sb3_pmc.zoo.callbacks.VALIDATION_SEED``; repeated here so that importing this module
#: does not import the training loop).
DEFAULT_SEED = 200_000
#: A searcher is "close to" a fresh detection within this many cells of the detected point.
LEAD_RADIUS = 50.0
#: A detection is "fresh" while at most this many steps old (0: detected on this very step).
LEAD_MAX_AGE = 1
#: Bins of the nearest searcher's distance / r100 for P(detect | distance).
RATIO_BINS: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, math.inf)
#: Bins of the heaviest Gaussian's weight (the filter's confidence).
CONFIDENCE_BINS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0)
AGENT_GROUPS: tuple[str, ...] = ("parties", "helicopters", "all")


# -- agents and rows ---------------------------------------------------------------------
def agent_names(config: FugitiveConfig) -> list[str]:
    """The env's ``possible_agents`` for ``config`` (row order within a copy)."""
    return [f"party_{i}" for i in range(config.n_search_parties)] + [
        f"helicopter_{i}" for i in range(config.n_helicopters)
    ]


def agent_indices(config: FugitiveConfig, agents: str | Sequence[str | int]) -> np.ndarray:
    """Indices (``possible_agents`` order) of a group of agents.

    :param config: the env's configuration.
    :param agents: ``"parties"``, ``"helicopters"`` (or ``"helicopter"``), ``"all"``, one
        agent name, or a sequence of agent names / indices.
    :raises ValueError: an unknown group, name or index.
    """
    names = agent_names(config)
    p = config.n_search_parties
    if isinstance(agents, str):
        if agents == "parties":
            return np.arange(p)
        if agents in ("helicopters", "helicopter"):
            return np.arange(p, len(names))
        if agents == "all":
            return np.arange(len(names))
        agents = [agents]
    out = []
    for a in agents:
        if isinstance(a, str):
            if a not in names:
                raise ValueError(f"unknown agent {a!r}; groups: {', '.join(AGENT_GROUPS)}; agents: {names}")
            out.append(names.index(a))
        elif isinstance(a, int | np.integer) and 0 <= int(a) < len(names):
            out.append(int(a))
        else:
            raise ValueError(f"agent index {a!r} is not in 0..{len(names) - 1}")
    return np.array(sorted(set(out)), dtype=np.int64)


def _row_agents(layout: ObservationLayout, obs: np.ndarray) -> np.ndarray:
    """``(R,)`` agent index of each observation row, from its identity one-hot."""
    return np.argmax(layout.get(obs, "identity"), axis=-1)


def _max_speed(config: FugitiveConfig, ids: np.ndarray) -> np.ndarray:
    return np.where(ids >= config.n_search_parties, config.helicopter_speed, config.search_party_speed)


def _grounded(config: FugitiveConfig, t: int) -> np.ndarray:
    """``(n,)`` searchers grounded at step ``t`` (the helicopters' battery schedule)."""
    heli = np.arange(config.n_searchers) >= config.n_search_parties
    return heli & helicopters_grounded(config, t)


# -- the filter --------------------------------------------------------------------------
def policy_filter(policy: Any) -> th.nn.Module | None:
    """The filter a team reads: a model's frozen features-extractor filter (variant
    ``"filter"``), a filter-guided team's ``filter``, else ``None``."""
    extractor = getattr(getattr(getattr(policy, "policy", None), "actor", None), "features_extractor", None)
    if extractor is not None:
        return extractor.filter if getattr(extractor, "variant", None) == "filter" else None
    filt = getattr(policy, "filter", None)
    return filt if isinstance(filt, th.nn.Module) else None


def _device(module: th.nn.Module) -> th.device:
    first = next(itertools.chain(module.parameters(), module.buffers()), None)
    return first.device if first is not None else th.device("cpu")


def top_gaussian(filt: th.nn.Module, obs: np.ndarray | th.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """The heaviest Gaussian of the filter's mixture on each observation row.

    Ties go to the lower index, as in the features extractor's stable sort (its ``g0``).

    :param filt: a ``detections`` filter (``filt(obs) -> Mixture``).
    :param obs: ``(R, D)`` observations.
    :return: ``(weight (R,), mean (R, 2))``, the mean in cells.
    """
    x = th.as_tensor(np.asarray(obs, dtype=np.float32), device=_device(filt))
    with th.no_grad():
        mixture = filt(x)
        weights, order = th.sort(mixture.log_weights.exp(), dim=1, descending=True, stable=True)
        mean = mixture.means[th.arange(x.shape[0], device=x.device), order[:, 0]]
    return weights[:, 0].cpu().numpy().astype(np.float64), mean.cpu().numpy().astype(
        np.float64
    ) * filt.layout.map_size


@functools.lru_cache(maxsize=8)
def _steering(config: FugitiveConfig) -> Steering:
    return Steering(config)


def toward_targets(
    config: FugitiveConfig, position: np.ndarray, target: np.ndarray, ids: np.ndarray, detour: bool = True
) -> np.ndarray:
    """Full speed toward each target (landing on it when within one step).

    :param config: the env's configuration (speeds, map, mountains).
    :param position: ``(R, 2)`` searcher positions, cells.
    :param target: ``(R, 2)`` targets, cells.
    :param ids: ``(R,)`` agent indices (their max speeds).
    :param detour: clip the target into the map, push it out of mountains and go round a
        mountain in the way (:class:`sb3_pmc.teams.steering.Steering`, as the scripted teams do);
        ``False``: the straight line.
    :return: ``(R, 2)`` float32 actions.
    """
    if detour and len(target):
        steering = _steering(config)
        target = steering.waypoint(position, steering.reachable(target))
    return steer(position, target, _max_speed(config, ids)).astype(np.float32)


def top_gaussian_actions(
    filt: th.nn.Module, config: FugitiveConfig, obs: np.ndarray, detour: bool = True
) -> np.ndarray:
    """``(R, 2)``: every row's action "full speed toward the filter's heaviest Gaussian".

    :param filt: the filter.
    :param config: the env's configuration.
    :param obs: ``(R, D)`` observations.
    :param detour: see :func:`toward_targets`.
    """
    layout = filt.layout
    _, mean = top_gaussian(filt, obs)
    position = layout.get(np.asarray(obs, dtype=np.float64), "own_position") * layout.map_size
    return toward_targets(config, position, mean, _row_agents(layout, obs), detour)


# -- policies with some actions replaced ---------------------------------------------------
class ActionOverride:
    """A team whose actions are the wrapped policy's, except where :meth:`override` says.

    Has SB3's ``predict``; forwards ``seed_copies`` when the wrapped team has it, so the
    evaluation harness seeds it as it would the team itself, and likewise
    ``needs_true_state`` / ``observe_true_state`` for a team that reads the evader's true
    position (the oracle).

    :param policy: a model or a scripted team (SB3 ``predict``).
    :param config: the env's configuration.
    :param agents: whose actions may be replaced (see :func:`agent_indices`).
    """

    def __init__(
        self, policy: Any, config: FugitiveConfig, agents: str | Sequence[str | int] = "parties"
    ) -> None:
        self.policy = policy
        self.config = config
        self.layout = ObservationLayout.for_config(config)
        self.agents = agent_indices(config, agents)
        self.rows_seen = 0
        self.rows_replaced = 0
        if hasattr(policy, "seed_copies"):
            self.seed_copies = policy.seed_copies
        if getattr(policy, "needs_true_state", False) is True:
            self.needs_true_state = True
            self.observe_true_state = policy.observe_true_state

    def override(self, obs: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mask (R,), actions (R, 2))``: which rows to replace, and by what (only the
        masked rows of the actions are used). Rows of other agents are never replaced."""
        raise NotImplementedError

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The wrapped policy's actions with the overridden rows replaced.

        :param observation: ``(R, D)`` VecEnv observations (any row order: rows are told
            apart by their identity field).
        :param state: passed to the wrapped policy.
        :param episode_start: passed to the wrapped policy.
        :param deterministic: passed to the wrapped policy.
        """
        actions, state = self.policy.predict(
            observation, state=state, episode_start=episode_start, deterministic=deterministic
        )
        actions = np.array(actions, dtype=np.float32, copy=True)
        obs = np.asarray(observation, dtype=np.float32).reshape(-1, self.layout.size)
        ids = _row_agents(self.layout, obs)
        chosen = np.isin(ids, self.agents)
        mask, replacement = self.override(obs, ids)
        mask = np.asarray(mask, dtype=bool) & chosen
        actions[mask] = replacement[mask]
        self.rows_seen += int(chosen.sum())
        self.rows_replaced += int(mask.sum())
        return actions, state

    @property
    def replaced_share(self) -> float | None:
        """Share of the chosen agents' actions replaced so far (``None`` before any)."""
        return self.rows_replaced / self.rows_seen if self.rows_seen else None


class TopGaussianSwap(ActionOverride):
    """The chosen agents go full speed toward the filter's heaviest Gaussian, always.

    :param policy: the team.
    :param config: the env's configuration.
    :param filt: the filter (default: the policy's own, :func:`policy_filter`).
    :param agents: whose actions are replaced.
    :param detour: see :func:`toward_targets`.
    :raises ValueError: no filter.
    """

    def __init__(
        self,
        policy: Any,
        config: FugitiveConfig,
        filt: th.nn.Module | None = None,
        agents: str | Sequence[str | int] = "parties",
        detour: bool = True,
    ) -> None:
        super().__init__(policy, config, agents)
        self.filter = filt if filt is not None else policy_filter(policy)
        if self.filter is None:
            raise ValueError(
                "the swap needs a filter: a model whose features extractor has variant 'filter', "
                "or pass filt="
            )
        self.detour = detour

    def override(self, obs: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mask = np.isin(ids, self.agents)
        out = np.zeros((len(obs), 2), dtype=np.float32)
        if mask.any():
            out[mask] = top_gaussian_actions(self.filter, self.config, obs[mask], self.detour)
        return mask, out


def lead_targets(
    layout: ObservationLayout, obs: np.ndarray, radius: float = LEAD_RADIUS, max_age: int = LEAD_MAX_AGE
) -> tuple[np.ndarray, np.ndarray]:
    """Which rows are close to a fresh detection, and where the evader will be.

    A row qualifies when the team's latest detection is at most ``max_age`` steps old and
    the searcher is within ``radius`` cells of the detected point. Its target is the
    detected point moved on at the detected velocity to the next detection check: ``age +
    1`` steps (for a detection of this very step, age 0, "last detected position plus its
    velocity", one step ahead).

    :param layout: the observation layout.
    :param obs: ``(R, D)`` observations.
    :param radius: cells.
    :param max_age: steps.
    :return: ``(mask (R,), target (R, 2) cells)``.
    """
    obs = np.asarray(obs, dtype=np.float64)
    normalised = layout.get(obs, "last_detection")
    record = layout.denormalise_detection(normalised)
    exists = record_exists(normalised)
    now = layout.scalar(obs, "time") * layout.max_timesteps
    age = np.rint(now - record_time(record))
    detected_at, velocity = record_position(record), record_velocity(record)
    position = layout.get(obs, "own_position") * layout.map_size
    near = np.sqrt(((position - detected_at) ** 2).sum(axis=1)) <= radius
    mask = exists & (age <= max_age) & near
    target = detected_at + velocity * (np.maximum(age, 0.0) + 1.0)[:, None]
    return mask, target


class LeadOverride(ActionOverride):
    """Searchers close to a fresh detection steer to where the evader will be
    (:func:`lead_targets`); every other action is the policy's.

    :param policy: the team.
    :param config: the env's configuration.
    :param agents: whose actions may be replaced.
    :param radius: see :func:`lead_targets`.
    :param max_age: see :func:`lead_targets`.
    """

    def __init__(
        self,
        policy: Any,
        config: FugitiveConfig,
        agents: str | Sequence[str | int] = "all",
        radius: float = LEAD_RADIUS,
        max_age: int = LEAD_MAX_AGE,
    ) -> None:
        super().__init__(policy, config, agents)
        self.radius, self.max_age = float(radius), int(max_age)

    def override(self, obs: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mask, target = lead_targets(self.layout, obs, self.radius, self.max_age)
        mask &= np.isin(ids, self.agents)
        out = np.zeros((len(obs), 2), dtype=np.float32)
        if mask.any():
            position = self.layout.get(obs[mask].astype(np.float64), "own_position") * self.layout.map_size
            out[mask] = toward_targets(self.config, position, target[mask], ids[mask], detour=True)
        return mask, out


# -- running episodes --------------------------------------------------------------------
def _config(env_kwargs: dict[str, Any] | None) -> FugitiveConfig:
    return FugitiveConfig.from_kwargs(**(env_kwargs or {}))


def _rate(episodes: Sequence[dict[str, Any]]) -> float:
    return float(np.mean([e["detection_rate"] for e in episodes]))


def _arm(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    return {
        "detection_rate": _rate(episodes),
        "per_episode": [float(e["detection_rate"]) for e in episodes],
        "seeds": [int(e["seed"]) for e in episodes],
    }


def _paired(base: Sequence[dict[str, Any]], other: Sequence[dict[str, Any]]) -> tuple[float, float | None]:
    """Mean and standard error of the per-episode differences ``other - base``."""
    if [e["seed"] for e in base] != [e["seed"] for e in other]:
        raise ValueError("the baseline episodes are not the same episodes (seeds differ)")
    d = np.array([o["detection_rate"] - b["detection_rate"] for b, o in zip(base, other, strict=True)])
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else None
    return float(d.mean()), se


def _compare(
    model: Any,
    wrapped: ActionOverride,
    n_episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None,
    baseline: Sequence[dict[str, Any]] | None,
    batch: int,
    progress: bool,
    desc: str,
) -> tuple[dict[str, Any], dict[str, Any], float, float | None]:
    if baseline is None:
        baseline = evaluate_policy_episodes(
            model, n_episodes, seed, env_kwargs, batch, progress, f"{desc}: as is"
        )
    other = evaluate_policy_episodes(wrapped, n_episodes, seed, env_kwargs, batch, progress, desc)
    diff, se = _paired(baseline, other)
    arm = _arm(other)
    arm["replaced_share"] = wrapped.replaced_share
    return _arm(baseline), arm, diff, se


def swap_gap(
    model: Any,
    n_episodes: int,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    agents: str | Sequence[str | int] = "parties",
    *,
    filt: th.nn.Module | None = None,
    detour: bool = True,
    baseline: Sequence[dict[str, Any]] | None = None,
    batch: int = 10,
    progress: bool = False,
) -> dict[str, Any]:
    """Detection rate of ``model`` as it is and with the chosen agents' actions replaced by
    full speed toward the mean of its filter's heaviest Gaussian (:class:`TopGaussianSwap`),
    on the same episodes.

    :param model: a model whose features extractor has variant ``"filter"`` (or any team,
        with ``filt``).
    :param n_episodes: episodes (seeds ``seed .. seed + n - 1``).
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param agents: whose actions are replaced (:func:`agent_indices`).
    :param filt: the filter to follow (default: the model's own).
    :param detour: see :func:`toward_targets`.
    :param baseline: per-episode metrics of the model as it is on these episodes, if already
        run (e.g. ``contact_profile(...)["episodes"]``): not run again.
    :param batch: episodes side by side.
    :param progress: progress bars.
    :return: ``{"agents", "as_is", "swapped", "gap", "gap_se"}``: each arm has
        ``detection_rate`` (mean over episodes), ``per_episode`` and ``seeds`` (the swapped
        one also ``replaced_share``); ``gap`` = swapped - as is (positive: going straight for
        the filter's estimate detects more), ``gap_se`` its paired standard error.
    :raises ValueError: no filter; a baseline of other episodes.
    """
    config = _config(env_kwargs)
    wrapped = TopGaussianSwap(model, config, filt, agents, detour)
    as_is, swapped, gap, se = _compare(
        model, wrapped, n_episodes, seed, env_kwargs, baseline, batch, progress, "swap"
    )
    names = agent_names(config)
    return {
        "agents": [names[i] for i in wrapped.agents],
        "as_is": as_is,
        "swapped": swapped,
        "gap": gap,
        "gap_se": se,
    }


def lead_override_gain(
    model: Any,
    n_episodes: int,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    agents: str | Sequence[str | int] = "all",
    *,
    radius: float = LEAD_RADIUS,
    max_age: int = LEAD_MAX_AGE,
    baseline: Sequence[dict[str, Any]] | None = None,
    batch: int = 10,
    progress: bool = False,
) -> dict[str, Any]:
    """Detection rate of a team as it is and with the actions of searchers within
    ``radius`` cells of a detection at most ``max_age`` steps old replaced by steering to
    the detected point plus its velocity (:class:`LeadOverride`, :func:`lead_targets`), on
    the same episodes.

    :param model: any team (SB3 ``predict``).
    :param n_episodes: episodes.
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param agents: whose actions may be replaced (default every searcher).
    :param radius: cells.
    :param max_age: steps (0: only a detection of the step just played).
    :param baseline: the team's per-episode metrics on these episodes, if already run.
    :param batch: episodes side by side.
    :param progress: progress bars.
    :return: ``{"agents", "radius", "max_age", "as_is", "overridden", "gain", "gain_se"}``;
        ``overridden["replaced_share"]`` is the share of those agents' actions replaced;
        ``gain`` = overridden - as is.
    """
    config = _config(env_kwargs)
    wrapped = LeadOverride(model, config, agents, radius, max_age)
    as_is, overridden, gain, se = _compare(
        model, wrapped, n_episodes, seed, env_kwargs, baseline, batch, progress, "lead override"
    )
    names = agent_names(config)
    return {
        "agents": [names[i] for i in wrapped.agents],
        "radius": float(radius),
        "max_age": int(max_age),
        "as_is": as_is,
        "overridden": overridden,
        "gain": gain,
        "gain_se": se,
    }


# -- contact ---------------------------------------------------------------------------------
def searcher_r100(
    config: FugitiveConfig, visibility: np.ndarray, positions: np.ndarray, evader_speed: float
) -> np.ndarray:
    """``(n,)`` certain range of each searcher, as the env's detection computes it.

    :param config: the env's configuration (detection factor, type factors).
    :param visibility: the terrain's visibility map, ``[x, y]``.
    :param positions: ``(n, 2)`` searcher positions, cells (rounded to their cell).
    :param evader_speed: the evader's speed of the step, cells / step.
    """
    cells = np.clip(np.rint(positions).astype(np.int64), 0, config.map_size - 1)
    heli = np.arange(len(positions)) >= config.n_search_parties
    k = np.where(heli, config.helicopter_detection_k, config.search_party_detection_k)
    return certain_range(config.detection_factor, visibility[cells[:, 0], cells[:, 1]], k, evader_speed)


def distance_ratios(
    positions: np.ndarray, evader: np.ndarray, r100: np.ndarray, active: np.ndarray | None = None
) -> dict[str, float | int | None]:
    """The nearest searcher's distance in units of its own ``r100``, and the best ratio.

    :param positions: ``(n, 2)`` searcher positions, cells.
    :param evader: ``(2,)`` evader position, cells.
    :param r100: ``(n,)`` their certain ranges.
    :param active: ``(n,)`` searchers that can detect (default all).
    :return: ``{"nearest": d / r100 of the nearest active searcher, "nearest_index",
        "best": the smallest d / r100 of any active searcher}`` (``None`` without one).
    """
    d = np.sqrt(((np.asarray(positions, dtype=np.float64) - evader) ** 2).sum(axis=1))
    ok = np.ones(len(d), dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if not ok.any():
        return {"nearest": None, "nearest_index": None, "best": None}
    idx = np.flatnonzero(ok)
    i = int(idx[np.argmin(d[idx])])
    ratio = d / r100
    return {"nearest": float(ratio[i]), "nearest_index": i, "best": float(ratio[idx].min())}


def contact_events(detected: Sequence[bool]) -> dict[str, Any]:
    """Losses of contact in one episode's per-step detections.

    A loss is a detected step followed by an undetected one. Its re-detection time is the
    number of undetected steps before the next detection (a one-step dropout counts 1);
    a loss never followed by a detection before the episode ended is *unrecovered* (not in
    the re-detection times).

    :param detected: per step, whether the team detected the evader.
    :return: ``{"losses", "redetect_steps" (list), "unrecovered"}``.
    """
    det = np.asarray(detected, dtype=bool)
    losses = np.flatnonzero(det[:-1] & ~det[1:]) + 1  # first undetected step of each gap
    hits = np.flatnonzero(det)
    redetect, unrecovered = [], 0
    for start in losses:
        later = hits[hits > start]
        if len(later):
            redetect.append(int(later[0] - start))
        else:
            unrecovered += 1
    return {"losses": len(losses), "redetect_steps": redetect, "unrecovered": unrecovered}


class ContactTracker:
    """Per-step records of every episode, from ``evaluate_policy_episodes``' ``on_step``.

    Call it with each ``(observations, infos)`` the harness hands over; rows come as whole
    copies (``n_agents`` consecutive rows), copies in order, a finished copy dropping out
    after the call that carries its final ``infos``. A call whose infos lack
    ``"TimeLimit.truncated"`` is a reset (a new batch of episodes).

    :param config: the env's configuration.
    :param filt: a filter whose confidence is recorded per step (``None``: none).
    """

    def __init__(self, config: FugitiveConfig, filt: th.nn.Module | None = None) -> None:
        self.config = config
        self.layout = ObservationLayout.for_config(config)
        self.n_agents = config.n_searchers
        self.filter = filt
        self.visibility = get_terrain(config).visibility
        self.heli = np.arange(self.n_agents) >= config.n_search_parties
        self.episodes: list[dict[str, list]] = []
        self._live: list[int] = []
        self._confidence: dict[int, float] = {}

    def _new_episode(self) -> int:
        keys = (
            "detected",
            "party",
            "helicopter",
            "camera",
            "airborne",
            "nearest",
            "best",
            "mode",
            "confidence",
        )
        self.episodes.append({k: [] for k in keys})
        return len(self.episodes) - 1

    def _confidences(self, obs3: np.ndarray) -> np.ndarray | None:
        if self.filter is None or not len(obs3):
            return None
        weight, _ = top_gaussian(self.filter, obs3[:, 0])  # team-wide fields: any row
        return weight

    def __call__(self, obs: np.ndarray, infos: list[dict]) -> None:
        n = self.n_agents
        obs3 = np.asarray(obs).reshape(-1, n, self.layout.size)
        if infos and "TimeLimit.truncated" not in infos[0]:  # a reset: new episodes
            self._live = [self._new_episode() for _ in range(len(obs3))]
        elif len(obs3) != len(self._live):
            raise RuntimeError(f"{len(obs3)} copies reported, {len(self._live)} episodes live")
        else:
            for g, ep in enumerate(self._live):
                self._record(self.episodes[ep], obs3[g], infos[g * n], self._confidence.get(ep))
        conf = self._confidences(obs3)
        finished = []
        for g, ep in enumerate(self._live):
            if "episode_metrics" in infos[g * n]:
                finished.append(ep)
                self.episodes[ep]["metrics"] = dict(infos[g * n]["episode_metrics"])
            elif conf is not None:
                self._confidence[ep] = float(conf[g])
        self._live = [ep for ep in self._live if ep not in finished]

    def _record(self, rec: dict[str, list], obs: np.ndarray, info: dict, confidence: float | None) -> None:
        c = self.config
        by = np.asarray(info["detected_by"], dtype=bool)
        active = ~_grounded(c, int(info["t"]))
        positions = self.layout.get(obs.astype(np.float64), "own_position") * c.map_size
        speed = float(np.hypot(*np.asarray(info["evader_velocity"], dtype=np.float64)))
        r100 = searcher_r100(c, self.visibility, positions, speed)
        ratios = distance_ratios(
            positions, np.asarray(info["evader_position"], dtype=np.float64), r100, active
        )
        rec["detected"].append(bool(by.any()))
        rec["party"].append(bool((by & ~self.heli).any()))
        rec["helicopter"].append(bool((by & self.heli).any()))
        rec["camera"].append(bool(info["camera_detected"]))
        rec["airborne"].append(bool((active & self.heli).any()))
        rec["nearest"].append(ratios["nearest"])
        rec["best"].append(ratios["best"])
        rec["mode"].append(str(info.get("evader_mode", "")))
        rec["confidence"].append(confidence)


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def _share(mask: np.ndarray) -> float | None:
    return float(np.mean(mask)) if len(mask) else None


def _ratio_summary(values: np.ndarray) -> dict[str, float | None]:
    return {
        "median": _median(values),
        "share_below_1": _share(values < 1.0),
        "share_1_to_3": _share((values >= 1.0) & (values <= 3.0)),
        "share_above_3": _share(values > 3.0),
    }


def _binned(
    values: np.ndarray, detected: np.ndarray, edges: Sequence[float], closed_right: bool
) -> list[dict]:
    out = []
    for lo, hi in itertools.pairwise(edges):
        inside = (values > lo) & (values <= hi) if closed_right else (values >= lo) & (values < hi)
        out.append(
            {
                "low": lo,
                "high": None if math.isinf(hi) else hi,
                "steps": int(inside.sum()),
                "share_of_steps": _share(inside),
                "detection_rate": float(detected[inside].mean()) if inside.any() else None,
            }
        )
    return out


def summarise_contact(tracker: ContactTracker) -> dict[str, Any]:
    """The contact profile of the episodes a :class:`ContactTracker` recorded (see
    :func:`contact_profile` for the keys)."""
    eps = [e for e in tracker.episodes if "metrics" in e]
    cat = {k: np.concatenate([np.asarray(e[k], dtype=object) for e in eps]) if eps else np.array([])
           for k in ("detected", "party", "helicopter", "camera", "airborne", "nearest", "best", "mode", "confidence")}  # fmt: skip
    detected = cat["detected"].astype(bool)
    party, heli, camera = (cat[k].astype(bool) for k in ("party", "helicopter", "camera"))
    airborne = cat["airborne"].astype(bool)
    has_ratio = np.array([v is not None for v in cat["nearest"]], dtype=bool)
    nearest = cat["nearest"][has_ratio].astype(np.float64)
    best = cat["best"][has_ratio].astype(np.float64)
    any_detection = detected | camera
    events = [contact_events(e["detected"]) for e in eps]
    redetect = [s for ev in events for s in ev["redetect_steps"]]
    n_eps = max(len(eps), 1)
    out: dict[str, Any] = {
        "episodes": [dict(e["metrics"]) for e in eps],
        "n_episodes": len(eps),
        "steps": len(detected),
        "detection_rate": float(np.mean([e["metrics"]["detection_rate"] for e in eps])) if eps else None,
        "nearest_over_r100": _ratio_summary(nearest),
        "best_over_r100": _ratio_summary(best),
        "detection_by_nearest_over_r100": _binned(
            nearest, detected[has_ratio], RATIO_BINS, closed_right=False
        ),
        "detectors": {
            # of the steps on which anyone (cameras included) detected the evader
            "share_of_detections": {
                "party": float(party[any_detection].mean()) if any_detection.any() else None,
                "helicopter": float(heli[any_detection].mean()) if any_detection.any() else None,
                "camera": float(camera[any_detection].mean()) if any_detection.any() else None,
                "camera_only": float((camera & ~detected)[any_detection].mean())
                if any_detection.any()
                else None,
            },
            # of all steps
            "rate": {"party": _share(party), "helicopter": _share(heli), "camera": _share(camera)},
            "helicopter_rate_airborne": float(heli[airborne].mean()) if airborne.any() else None,
        },
        "contact": {
            "losses_per_episode": float(sum(ev["losses"] for ev in events) / n_eps),
            "median_steps_to_redetect": _median(redetect),
            "mean_steps_to_redetect": float(np.mean(redetect)) if redetect else None,
            "unrecovered_per_episode": float(sum(ev["unrecovered"] for ev in events) / n_eps),
        },
    }
    modes = sorted({m for m in cat["mode"] if m})
    if modes:
        mode = cat["mode"].astype(str)
        out["evader_modes"] = {
            m: {"share_of_steps": _share(mode == m), "detection_rate": float(detected[mode == m].mean())}
            for m in modes
        }
    has_conf = np.array([v is not None for v in cat["confidence"]], dtype=bool)
    if tracker.filter is not None and has_conf.any():
        conf = cat["confidence"][has_conf].astype(np.float64)
        out["detection_by_confidence"] = _binned(conf, detected[has_conf], CONFIDENCE_BINS, closed_right=True)
    return out


def contact_profile(
    policy: Any,
    n_episodes: int,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    *,
    filt: th.nn.Module | str | None = "own",
    batch: int = 10,
    progress: bool = False,
    desc: str = "contact",
) -> dict[str, Any]:
    """How a team keeps contact with the evader, step by step, on episodes ``seed ..``.

    :param policy: any team (a model, or a scripted team such as
        ``make_team("heuristic", config, seed=0)``).
    :param n_episodes: episodes.
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param filt: the filter whose confidence splits the detection rate: ``"own"`` (the
        team's, :func:`policy_filter`; none for most scripted teams), a filter (e.g. a
        model's, to compare teams by the same filter's confidence), or ``None``.
    :param batch: episodes side by side.
    :param progress: progress bar.
    :param desc: its label.
    :return: a dict with

        - ``episodes`` (per-episode metrics, with ``seed``), ``n_episodes``, ``steps``,
          ``detection_rate`` (mean over episodes);
        - ``nearest_over_r100``: the nearest active searcher's distance / its r100 over
          steps: ``median``, ``share_below_1`` (certain detection), ``share_1_to_3``,
          ``share_above_3`` (no chance); ``best_over_r100`` the same for the smallest ratio
          of any active searcher;
        - ``detection_by_nearest_over_r100``: detection rate per bin of that ratio
          (:data:`RATIO_BINS`);
        - ``detectors``: ``share_of_detections`` (of the steps anyone, cameras included,
          detected: share with a party / the helicopter / a camera / a camera alone),
          ``rate`` (share of all steps each type detects), ``helicopter_rate_airborne``;
        - ``contact``: ``losses_per_episode`` (a detected step followed by an undetected
          one), ``median_steps_to_redetect`` / ``mean_…`` (undetected steps before the next
          detection), ``unrecovered_per_episode``;
        - ``evader_modes``: per mode (``cruise``, ``evade``, ``hide``, ``give_up``), share of
          steps and detection rate;
        - ``detection_by_confidence`` (with a filter): per bin of the heaviest Gaussian's
          weight (:data:`CONFIDENCE_BINS`), share of steps and detection rate.
    """
    config = _config(env_kwargs)
    if isinstance(filt, str):
        if filt != "own":
            raise ValueError(f"filt must be 'own', a filter or None, got {filt!r}")
        filt = policy_filter(policy)
    tracker = ContactTracker(config, filt)
    episodes = evaluate_policy_episodes(
        policy, n_episodes, seed, env_kwargs, batch, progress, desc, on_step=tracker
    )
    out = summarise_contact(tracker)
    out["episodes"] = episodes
    return out


# -- the critics -------------------------------------------------------------------------
def _replay_states(
    model: Any, n_states: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray | None] | None:
    """``(B, A, D)`` joint observations drawn from the model's replay buffer and their
    ``(B, P)`` privileged states (``None`` for a buffer without them), or ``None``."""
    buf = getattr(model, "replay_buffer", None)
    if buf is None or buf.size() == 0 or not hasattr(buf, "n_agents"):
        return None
    a = buf.n_agents
    steps = rng.integers(0, buf.size(), size=n_states)
    copies = rng.integers(0, buf.n_envs // a, size=n_states)
    rows = copies[:, None] * a + np.arange(a)[None, :]
    kept = getattr(buf, "privileged_states", None)
    privileged = None if kept is None else np.asarray(kept[steps, copies], dtype=np.float32)
    return np.asarray(buf.observations[steps[:, None], rows], dtype=np.float32), privileged


def _episode_states(
    model: Any,
    n_states: int,
    n_episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None,
    rng: np.random.Generator,
    privileged: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(B, A, D)`` joint observations drawn from the model's own episodes, and with
    ``privileged`` their ``(B, 4)`` evader states from the infos (else ``None``)."""
    config = _config(env_kwargs)
    a = config.n_searchers
    layout = ObservationLayout.for_config(config)
    seen: list[np.ndarray] = []
    truth: list[np.ndarray] = []

    def collect(obs: np.ndarray, infos: list[dict]) -> None:
        seen.append(np.asarray(obs, dtype=np.float32).reshape(-1, a, obs.shape[-1]))
        if privileged:
            truth.append(evader_states(infos, a, layout.map_size, layout.velocity_scale))

    evaluate_policy_episodes(model, n_episodes, seed, env_kwargs, progress=False, on_step=collect)
    states = np.concatenate(seen)
    pick = np.sort(rng.choice(len(states), size=min(n_states, len(states)), replace=False))
    return states[pick], np.concatenate(truth)[pick] if privileged else None


def _joint_variants(own: th.Tensor, others: th.Tensor) -> th.Tensor:
    """``(A, B, A, d)``: variant ``i`` is ``others`` with slot ``i`` taken from ``own``."""
    a = own.shape[1]
    eye = th.eye(a, device=own.device, dtype=own.dtype).view(a, 1, a, 1)
    return eye * own.unsqueeze(0) + (1 - eye) * others.unsqueeze(0)


def _privileged_tensor(privileged: np.ndarray | None, device: Any) -> th.Tensor | None:
    return (
        None if privileged is None else th.as_tensor(np.asarray(privileged, dtype=np.float32), device=device)
    )


def own_action_gradients(
    policy: Any, states: np.ndarray, privileged: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each agent's action, its critic's gradient in that action, and its Q, every agent
    acting as its actor does.

    :param policy: a :class:`sb3_pmc.maddpg.policies.MADDPGPolicy`.
    :param states: ``(B, A, D)`` joint observations (slot ``k`` = agent ``k``).
    :param privileged: ``(B, P)`` their privileged states, for a critic that reads them
        (``privileged_critic``; the actors never do).
    :return: ``(actions (B, A, d), dQ_i/da_i (B, A, d), Q_i (B, A))`` of the first critic
        (the one the actors are trained on), numpy.
    """
    policy.set_training_mode(False)
    obs = th.as_tensor(np.asarray(states, dtype=np.float32), device=policy.device)
    with th.no_grad():
        features = policy.critic.features(obs, _privileged_tensor(privileged, policy.device))
        actions = policy.actor.forward_joint(obs)  # (B, A, d)
    with th.enable_grad():  # also when called under no_grad (e.g. from a callback)
        own = actions.clone().requires_grad_(True)
        # variant i moves only agent i's action, so d(sum_i Q_i)/d own[:, i] = dQ_i/da_i
        q = policy.critic.q_own(features, _joint_variants(own, actions), 0)
        (grad,) = th.autograd.grad(q.sum(), own)
    return actions.cpu().numpy(), grad.cpu().numpy(), q.detach().cpu().numpy()


def own_action_q(
    policy: Any, states: np.ndarray, own_actions: th.Tensor, privileged: np.ndarray | None = None
) -> np.ndarray:
    """``(B, A)``: ``Q_i`` with agent ``i`` playing ``own_actions[:, i]`` and every other
    agent its actor's action (first critic).

    :param policy: a :class:`sb3_pmc.maddpg.policies.MADDPGPolicy`.
    :param states: ``(B, A, D)`` joint observations.
    :param own_actions: ``(B, A, d)`` the actions tried, one per agent.
    :param privileged: as :func:`own_action_gradients`'s.
    """
    policy.set_training_mode(False)
    obs = th.as_tensor(np.asarray(states, dtype=np.float32), device=policy.device)
    with th.no_grad():
        features = policy.critic.features(obs, _privileged_tensor(privileged, policy.device))
        actions = policy.actor.forward_joint(obs)
        own = th.as_tensor(own_actions, dtype=actions.dtype, device=actions.device)
        return policy.critic.q_own(features, _joint_variants(own, actions), 0).cpu().numpy()


def critic_action_alignment(
    model: Any,
    n_states: int = 256,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    *,
    source: str = "auto",
    n_episodes: int = 2,
    detour: bool = True,
) -> dict[str, Any]:
    """Does each search party's critic pull its action toward the filter's heaviest Gaussian?

    On each state (a joint observation of one env copy), with every agent acting as its
    actor does: the gradient ``g_i = dQ_i / da_i`` of party ``i``'s critic (the first one,
    which the actor trains on) at the actor's action, its cosine with the direction from the
    party to the heaviest Gaussian's mean, and whether ``Q_i`` rates the actor's action above
    the top-Gaussian action of :func:`top_gaussian_actions` (the other agents' actions held).
    States where the party stands within a cell of the mean, or the gradient is 0, have no
    cosine.

    :param model: a MADDPG model whose features extractor has variant ``"filter"``.
    :param n_states: states to draw.
    :param seed: seed of the draw, and first seed of the episodes when drawn from episodes.
    :param env_kwargs: env arguments (for episodes, and the config of the top-Gaussian action).
    :param source: ``"buffer"`` (the model's replay buffer), ``"episodes"`` (the model's own
        deterministic episodes ``seed ..``), ``"auto"`` (the buffer when it holds data).
    :param n_episodes: episodes run when drawing from episodes.
    :param detour: see :func:`toward_targets`.
    :return: ``{"source", "n_states", "cosine_mean", "cosine_median", "cosine_positive_share",
        "actor_cosine_mean" (the actor's own action with the same direction),
        "share_actor_preferred" (Q_i(actor) > Q_i(top Gaussian)), "q_actor_minus_top_mean",
        "n_cosines", "per_party": {name: {"cosine_mean", "share_actor_preferred"}}}``.
    :raises ValueError: no filter; ``source="buffer"`` with an empty buffer; a bad source.
    """
    if source not in ("auto", "buffer", "episodes"):
        raise ValueError(f"source must be 'auto', 'buffer' or 'episodes', got {source!r}")
    filt = policy_filter(model)
    if filt is None:
        raise ValueError(
            "critic_action_alignment needs a model whose features extractor has variant 'filter'"
        )
    config = _config(env_kwargs)
    rng = np.random.default_rng(seed)
    states, privileged, used = _alignment_states(model, source, n_states, n_episodes, seed, env_kwargs, rng)
    cos, actor_cos, diff = _alignment_cosines(model.policy, filt, config, states, privileged, detour)
    return _alignment_summary(used, states.shape[0], cos, actor_cos, diff, agent_names(config))


def _alignment_states(
    model: Any,
    source: str,
    n_states: int,
    n_episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray | None, str]:
    """The states of :func:`critic_action_alignment`, their privileged part and where they came from."""
    # a privileged critic (privileged_critic) reads each state's true evader state as well
    reads_truth = bool(getattr(model.policy.critic, "privileged_dim", 0))
    drawn = None if source == "episodes" else _replay_states(model, n_states, rng)
    if drawn is None:
        if source == "buffer":
            raise ValueError("the model has no replay buffer with data")
        drawn, used = (
            _episode_states(model, n_states, n_episodes, seed, env_kwargs, rng, reads_truth),
            "episodes",
        )
    else:
        used = "replay_buffer"
    states, privileged = drawn
    return states, privileged, used


def _alignment_cosines(
    policy: Any,
    filt: Any,
    config: FugitiveConfig,
    states: np.ndarray,
    privileged: np.ndarray | None,
    detour: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per state and party: cos(dQ_i/da_i, to the top Gaussian), cos(actor action, same), and
    Q_i(actor) - Q_i(top-Gaussian action); NaN cosines where undefined."""
    layout = ObservationLayout.for_config(config)
    b, a, d = states.shape
    p = config.n_search_parties
    device = policy.device
    flat = states.reshape(b * a, d)
    top = top_gaussian_actions(filt, config, flat, detour).reshape(b, a, -1)
    _, mean = top_gaussian(filt, flat)
    position = layout.get(flat.astype(np.float64), "own_position") * layout.map_size
    direction = (mean - position).reshape(b, a, 2)
    actions, grad, q_actor = own_action_gradients(policy, states, privileged)
    q_top = own_action_q(policy, states, th.as_tensor(top, device=device), privileged)
    g = grad[:, :p].astype(np.float64)
    act = actions[:, :p].astype(np.float64)
    dirs = direction[:, :p]
    dn = np.linalg.norm(dirs, axis=-1)
    gn, an = np.linalg.norm(g, axis=-1), np.linalg.norm(act, axis=-1)
    ok = (dn >= 1.0) & (gn > 1e-12)
    cos = np.where(ok, (g * dirs).sum(-1) / np.maximum(gn * dn, 1e-300), np.nan)
    cos = np.clip(cos, -1.0, 1.0)
    ok_a = (dn >= 1.0) & (an > 1e-12)
    actor_cos = np.where(ok_a, (act * dirs).sum(-1) / np.maximum(an * dn, 1e-300), np.nan)
    diff = (q_actor - q_top)[:, :p].astype(np.float64)
    return cos, actor_cos, diff


def _alignment_summary(
    used: str, b: int, cos: np.ndarray, actor_cos: np.ndarray, diff: np.ndarray, names: list[str]
) -> dict[str, Any]:
    """:func:`critic_action_alignment`'s dict from the per-state, per-party values."""
    p = cos.shape[1]

    def _nanmean(x: np.ndarray) -> float | None:
        return float(np.nanmean(x)) if np.isfinite(x).any() else None

    return {
        "source": used,
        "n_states": int(b),
        "n_cosines": int(np.isfinite(cos).sum()),
        "cosine_mean": _nanmean(cos),
        "cosine_median": float(np.nanmedian(cos)) if np.isfinite(cos).any() else None,
        "cosine_positive_share": float((cos[np.isfinite(cos)] > 0).mean())
        if np.isfinite(cos).any()
        else None,
        "actor_cosine_mean": _nanmean(np.clip(actor_cos, -1.0, 1.0)),
        "share_actor_preferred": float((diff > 0).mean()),
        "q_actor_minus_top_mean": float(diff.mean()),
        "per_party": {
            names[i]: {
                "cosine_mean": _nanmean(cos[:, i]),
                "share_actor_preferred": float((diff[:, i] > 0).mean()),
            }
            for i in range(p)
        },
    }


# -- for the training callback -------------------------------------------------------------
def diagnostics_scalars(
    model: Any,
    n_episodes: int,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    n_states: int = 256,
) -> dict[str, float]:
    """A few cheap scalars for TensorBoard at each evaluation (log them as ``diag/<name>``).

    Runs the model's episodes twice (as it is, with contact tracking, and with the parties
    swapped to the filter's heaviest Gaussian) and its critics on ``n_states`` states of its
    replay buffer (or of its episodes while the buffer is empty). Keys whose value is
    undefined (no filter; no contact lost) are left out.

    :param model: the model being trained.
    :param n_episodes: episodes (the validation episodes of the callback).
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param n_states: states for the critic alignment.
    :return: ``detection_rate``, ``median_distance_r100`` (nearest active searcher),
        ``inside_r100_share``, ``losses_per_episode``, ``median_steps_to_redetect``,
        ``helicopter_rate_airborne`` and, with a filter, ``swap_gap``, ``critic_cosine``,
        ``critic_prefers_actor``.
    """
    profile = contact_profile(model, n_episodes, seed, env_kwargs, filt=None)
    values: dict[str, float | None] = {
        "detection_rate": profile["detection_rate"],
        "median_distance_r100": profile["nearest_over_r100"]["median"],
        "inside_r100_share": profile["nearest_over_r100"]["share_below_1"],
        "losses_per_episode": profile["contact"]["losses_per_episode"],
        "median_steps_to_redetect": profile["contact"]["median_steps_to_redetect"],
        "helicopter_rate_airborne": profile["detectors"]["helicopter_rate_airborne"],
    }
    if policy_filter(model) is not None:
        values["swap_gap"] = swap_gap(model, n_episodes, seed, env_kwargs, baseline=profile["episodes"])[
            "gap"
        ]
        critic = critic_action_alignment(model, n_states, seed, env_kwargs, n_episodes=1)
        values["critic_cosine"] = critic["cosine_mean"]
        values["critic_prefers_actor"] = critic["share_actor_preferred"]
    return {k: float(v) for k, v in values.items() if v is not None and math.isfinite(v)}


__all__ = [
    "ActionOverride",
    "ContactTracker",
    "LeadOverride",
    "TopGaussianSwap",
    "agent_indices",
    "contact_events",
    "contact_profile",
    "critic_action_alignment",
    "diagnostics_scalars",
    "distance_ratios",
    "lead_override_gain",
    "lead_targets",
    "own_action_gradients",
    "own_action_q",
    "policy_filter",
    "searcher_r100",
    "summarise_contact",
    "swap_gap",
    "top_gaussian",
    "top_gaussian_actions",
    "toward_targets",
]
