"""Where the evader is relative to the filter's Gaussians on a team's own rollouts:
``python -m sb3_pmc.gaussian_coverage`` (issue 23, item 6's first measurement).

PMC(Heu)+Highest-Prob sends all six searchers to the mean of the filter's heaviest
Gaussian. This measures, on the rule's own rollouts (validation episodes
``VALIDATION_SEED + i`` by default, never Table 3's), how often the evader is near that
Gaussian, near the second or third but not the first, or near none of the three, split by
the time since the team's last detection, and how often the team detects in each case. Then
it evaluates other teams (``--compare``, e.g. the scripted spread / slow-approach variants
of the rule) on the same episodes, with per-episode paired differences against the team.

Conventions
-----------
- A *step* pairs the observation a team acts on with the outcome of the env step that
  follows: "detected" means a search party or helicopter detected the evader at the end of
  it (``info["detected_by"]``, cameras not counted), as the detection rate counts it.
- The evader's position is its true position when the observation was made
  (``info["evader_position"]`` of the step that produced it): what the filter estimates.
- The Gaussians are the ``--filter``'s mixture on that observation (each copy's first row,
  as :class:`sb3_pmc.teams.FilterGuidedTeam` reads it), ranked by weight: Gaussian 1 is the
  heaviest, the one the rule drives to.
- *Near*, three definitions (:data:`NEAR_DEFINITIONS`):
  ``range``: within ``3 r100`` of the Gaussian's mean, the distance at which a search party
  standing at the mean could still detect the evader (``r100``:
  :func:`fugitive_escape.detection.certain_range` with the terrain at the mean's cell, the
  search party's type factor and the evader's speed of that step);
  ``r100``: within ``r100`` there (detection certain);
  ``2sigma``: within 2 standard deviations of the Gaussian (the normalised distance
  ``sqrt(sum(((x - mu) / sigma)^2))`` of its diagonal Gaussian at most 2).
- The time since the last detection is read from the observation (the team's detection
  record, cameras included): ``0`` means a detection at the observation's own step;
  "none yet" steps have had no detection in the episode so far.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.detection import certain_range
from fugitive_escape.observation import ObservationLayout, record_exists, record_time
from fugitive_escape.terrain import get_terrain
from sb3_pmc.common.provenance import atomic_write_all, json_bytes, provenance
from sb3_pmc.common.report import markdown_table, pm, produced_by
from sb3_pmc.evaluation.evaluation import evaluate_policy_episodes, evaluate_teams, resolve_team

#: the default team: the rule whose rollouts item 6 asks about
DEFAULT_TEAM = "highest-prob:pretrained/pmc_heuristic.pt"
#: the default filter whose Gaussians classify the evader's position (the rule's own)
DEFAULT_FILTER = "pretrained/pmc_heuristic.pt"
#: first validation seed (``sb3_pmc.zoo.callbacks.VALIDATION_SEED``; repeated here so that
#: importing this module does not import the training loop); Table 3 uses 100000 + i
DEFAULT_SEED = 200_000
NEAR_DEFINITIONS: tuple[str, ...] = ("range", "r100", "2sigma")
#: buckets of the steps since the last detection: (label, lowest, highest), inclusive
AGE_BUCKETS: tuple[tuple[str, float, float], ...] = (
    ("0", 0, 0),
    ("1-20", 1, 20),
    ("21-100", 21, 100),
    (">100", 101, math.inf),
)
NO_DETECTION_YET = "none yet"
#: categories of a step, in order: near Gaussian 1; near 2 or 3 but not 1; near none of them
CATEGORIES: tuple[str, ...] = ("near_1", "near_2_or_3_only", "near_none")
#: how many of the heaviest Gaussians are looked at
TOP = 3


# -- classification ----------------------------------------------------------------------
def near_within(evader: np.ndarray, means: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """``(S, K)``: whether the evader is within ``radius`` of each Gaussian's mean.

    :param evader: ``(S, 2)`` true positions, cells.
    :param means: ``(S, K, 2)`` means, cells.
    :param radius: ``(S, K)`` radius of each Gaussian, cells.
    """
    return np.sqrt(((means - evader[:, None, :]) ** 2).sum(-1)) <= radius


def near_sigma(evader: np.ndarray, means: np.ndarray, sigmas: np.ndarray, n_sigma: float = 2.0) -> np.ndarray:
    """``(S, K)``: whether the evader is within ``n_sigma`` standard deviations of each
    (diagonal) Gaussian: ``sqrt(sum(((x - mu) / sigma)^2)) <= n_sigma``.

    :param evader: ``(S, 2)`` true positions, cells.
    :param means: ``(S, K, 2)`` means, cells.
    :param sigmas: ``(S, K, 2)`` standard deviations, cells.
    :param n_sigma: the threshold.
    """
    z = (evader[:, None, :] - means) / sigmas
    return np.sqrt((z * z).sum(-1)) <= n_sigma


def categorise(near: np.ndarray, weights: np.ndarray, top: int = TOP) -> np.ndarray:
    """``(S,)`` category index (:data:`CATEGORIES`) of each step from ``near`` of every Gaussian.

    Gaussians are ranked by weight, heaviest first (ties: the lower index first): 0 near
    the heaviest, 1 near one of the next ``top - 1`` but not the heaviest, 2 near none of
    the ``top`` heaviest.

    :param near: ``(S, K)`` booleans.
    :param weights: ``(S, K)`` mixture weights.
    :param top: how many of the heaviest Gaussians count.
    """
    order = np.argsort(-weights, axis=1, kind="stable")[:, :top]
    ranked = np.take_along_axis(near, order, axis=1)
    return np.where(ranked[:, 0], 0, np.where(ranked[:, 1:].any(axis=1), 1, 2))


def age_bucket(age: np.ndarray) -> np.ndarray:
    """``(S,)`` bucket labels (:data:`AGE_BUCKETS`, or :data:`NO_DETECTION_YET` for ``inf``).

    :param age: ``(S,)`` whole steps since the last detection, ``inf`` for none yet.
    :raises ValueError: an age in no bucket (negative or not a whole number of steps).
    """
    out = np.full(age.shape, "", dtype=object)
    out[np.isinf(age)] = NO_DETECTION_YET
    for label, lo, hi in AGE_BUCKETS:
        out[np.isfinite(age) & (age >= lo) & (age <= hi)] = label
    if (out == "").any():
        raise ValueError(f"ages in no bucket: {sorted(set(age[out == ''].tolist()))[:5]}")
    return out


# -- recording ---------------------------------------------------------------------------
class CoverageRecorder:
    """The ``on_step`` hook of :func:`sb3_pmc.evaluation.evaluation.evaluate_policy_episodes`
    that records, per step of each recorded episode, the evader's category under each
    definition of near, the time since the last detection and the step's outcome.

    :param config: the env's configuration.
    :param filter_checkpoint: the filter whose Gaussians classify (a ``detections`` filter).
    """

    def __init__(self, config: FugitiveConfig, filter_checkpoint: str | Path) -> None:
        from sb3_pmc.filters import load_filter

        self.config = config
        self.layout = ObservationLayout.for_config(config)
        self.filter = load_filter(str(filter_checkpoint), expected_layout=self.layout)
        if self.filter.input_kind != "detections":
            raise ValueError(f"a {self.filter.arch!r} filter reads observation windows; use pmc or fc")
        self.visibility = get_terrain(config).visibility
        self.n_agents = config.n_searchers
        self.steps: list[dict[str, np.ndarray]] = []  # one dict of (S,) arrays per call
        self._live: list[int] = []  # episode index of each live copy, batch order
        self._pending: dict[int, dict[str, Any]] = {}  # episode -> its step awaiting an outcome
        self._episodes = 0

    def __call__(self, obs: np.ndarray, infos: list[dict]) -> None:
        """Record one call's rows (each live copy's rows, copy-major)."""
        n = self.n_agents
        n_copies = len(obs) // n
        if not self._live:  # the reset of a new batch
            self._live = list(range(self._episodes, self._episodes + n_copies))
            self._episodes += n_copies
        if len(self._live) != n_copies:
            raise RuntimeError(f"expected {len(self._live)} live copies, got {n_copies}")
        copy_infos = [infos[c * n] for c in range(n_copies)]
        for episode, info in zip(self._live, copy_infos, strict=True):
            step = self._pending.pop(episode, None)
            if step is not None:
                step["detected"] = bool(np.asarray(info["detected_by"]).any())
                self.steps.append(step)
        going_on = [i for i, info in enumerate(copy_infos) if "episode_metrics" not in info]
        if going_on:
            first = np.asarray(obs, dtype=np.float32).reshape(n_copies, n, -1)[going_on, 0]
            for step in self._classify(
                first, [copy_infos[i] for i in going_on], [self._live[i] for i in going_on]
            ):
                self._pending[step["episode"]] = step
        self._live = [self._live[i] for i in going_on]

    def _classify(self, first: np.ndarray, infos: list[dict], episodes: list[int]) -> list[dict[str, Any]]:
        c, lay = self.config, self.layout
        with torch.no_grad():
            m = self.filter.predict(torch.from_numpy(first))
        weights = m.weights.numpy().astype(np.float64)
        means = m.means.numpy().astype(np.float64) * c.map_size
        sigmas = m.sigmas.numpy().astype(np.float64) * c.map_size
        evader = np.stack([np.asarray(i["evader_position"], dtype=np.float64) for i in infos])
        speed = np.array([float(np.linalg.norm(i["evader_velocity"])) for i in infos])
        t = np.rint(lay.scalar(first.astype(np.float64), "time") * c.max_timesteps)
        last = lay.get(first, "last_detection")
        # records hold float32 fractions of the episode: round back to whole steps
        when = np.rint(record_time(lay.denormalise_detection(last.astype(np.float64))))
        age = np.where(record_exists(last), t - when, np.inf)
        r100 = mean_r100(c, self.visibility, means, speed)
        cats = {
            "range": categorise(near_within(evader, means, 3.0 * r100), weights),
            "r100": categorise(near_within(evader, means, r100), weights),
            "2sigma": categorise(near_sigma(evader, means, sigmas), weights),
        }
        return [
            {"episode": e, "age": float(age[i]), "weight_1": float(weights[i].max()),
             **{d: int(cats[d][i]) for d in NEAR_DEFINITIONS}}
            for i, e in enumerate(episodes)
        ]  # fmt: skip

    def table(self) -> dict[str, Any]:
        """The per-bucket summary (:func:`summarise_steps`) of the steps recorded so far."""
        return summarise_steps(self.steps)


def mean_r100(
    config: FugitiveConfig, visibility: np.ndarray, means: np.ndarray, evader_speed: np.ndarray
) -> np.ndarray:
    """``(S, K)`` certain range of a search party standing at each Gaussian's mean.

    :param config: the env's configuration (detection factor, the party's type factor).
    :param visibility: the terrain's visibility map, ``[x, y]``.
    :param means: ``(S, K, 2)`` means, cells (clipped into the map, rounded to their cell).
    :param evader_speed: ``(S,)`` the evader's speed of each step, cells / step.
    """
    cells = np.clip(np.rint(means).astype(np.int64), 0, config.map_size - 1)
    vis = visibility[cells[..., 0], cells[..., 1]]
    return certain_range(config.detection_factor, vis, config.search_party_detection_k, evader_speed[:, None])


def summarise_steps(steps: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per age bucket (and over all steps): the steps, their share, the fraction detected,
    the bucket's share of the undetected steps, the episodes with a step in it, and per definition of near the share of each category and the fraction detected in it.

    :param steps: the recorder's steps (``episode``, ``age``, ``detected`` and one category per
        definition).
    """
    age = np.array([s["age"] for s in steps], dtype=np.float64)
    detected = np.array([s["detected"] for s in steps], dtype=bool)
    buckets = age_bucket(age)
    labels = [b[0] for b in AGE_BUCKETS] + [NO_DETECTION_YET, "all"]
    out: dict[str, Any] = {"steps": len(steps), "buckets": []}
    for label in labels:
        sel = np.ones(len(steps), bool) if label == "all" else buckets == label
        row: dict[str, Any] = {
            "bucket": label,
            "steps": int(sel.sum()),
            "share": float(sel.mean()) if len(steps) else 0.0,
            "detected": float(detected[sel].mean()) if sel.any() else None,
            # where the undetected steps are: the bucket's share of all of them
            "share_of_misses": float((sel & ~detected).sum() / max((~detected).sum(), 1)),
            "episodes": len({s["episode"] for s, x in zip(steps, sel, strict=True) if x}),
        }
        for d in NEAR_DEFINITIONS:
            cat = np.array([s[d] for s in steps], dtype=np.int64)[sel]
            row[d] = {
                name: {
                    "share": float((cat == k).mean()) if sel.any() else None,
                    "detected": float(detected[sel][cat == k].mean()) if (cat == k).any() else None,
                }
                for k, name in enumerate(CATEGORIES)
            }
        out["buckets"].append(row)
    return out


def measure(
    team_spec: str = DEFAULT_TEAM,
    filter_checkpoint: str | Path = DEFAULT_FILTER,
    n_episodes: int = 50,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    team_seed: int = 0,
    batch: int = 10,
    progress: bool = False,
) -> dict[str, Any]:
    """The coverage table of ``team_spec``'s own rollouts on episodes ``seed .. seed + n - 1``.

    :param team_spec: the team (:func:`sb3_pmc.evaluation.evaluation.resolve_team`).
    :param filter_checkpoint: the filter whose Gaussians classify.
    :param n_episodes: episodes.
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param team_seed: seed of the team's own randomness.
    :param batch: episodes side by side.
    :param progress: a progress bar.
    :return: :func:`summarise_steps`'s table plus ``label`` and ``episodes`` (the episodes' metrics).
    """
    config = FugitiveConfig.from_kwargs(**(env_kwargs or {}))
    label, team = resolve_team(team_spec, config, team_seed)
    recorder = CoverageRecorder(config, filter_checkpoint)
    episodes = evaluate_policy_episodes(
        team, n_episodes, seed, env_kwargs, batch, progress, label, on_step=recorder
    )
    return {"label": label, "spec": team_spec, **recorder.table(), "episodes": episodes}


# -- comparison --------------------------------------------------------------------------
def paired(base: Sequence[float], other: Sequence[float]) -> dict[str, float | int]:
    """Per-episode paired differences ``other - base``: mean, std, standard error, and
    how many episodes ``other`` detects more / the same / less.

    :param base: the reference team's value per episode.
    :param other: the other team's value per episode, same episodes in the same order.
    """
    d = np.asarray(other, dtype=np.float64) - np.asarray(base, dtype=np.float64)
    return {
        "mean": float(d.mean()),
        "std": float(d.std()),
        "se": float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan,
        "wins": int((d > 0).sum()),
        "ties": int((d == 0).sum()),
        "losses": int((d < 0).sum()),
    }


def compare(
    base_spec: str,
    specs: Sequence[str],
    n_episodes: int,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    team_seed: int = 0,
    batch: int = 10,
    progress: bool = False,
    base_episodes: list[dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Every team of ``specs`` beside ``base_spec`` on the same episodes: detection rate
    mean +- std and the per-episode paired difference against ``base_spec``.

    :param base_spec: the reference team (the rule).
    :param specs: the teams compared with it.
    :param n_episodes: episodes.
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param team_seed: seed of the teams' own randomness.
    :param batch: episodes side by side.
    :param progress: progress bars.
    :param base_episodes: the reference team's episodes if already run (:func:`measure`'s).
    :return: one row per team, the reference first.
    """
    todo = list(specs) if base_episodes is not None else [base_spec, *specs]
    rows = evaluate_teams(todo, n_episodes, seed, env_kwargs, team_seed, batch, progress=progress)
    if base_episodes is not None:
        config = FugitiveConfig.from_kwargs(**(env_kwargs or {}))
        label = resolve_team(base_spec, config, team_seed)[0]
        rows.insert(0, {"team": label, "spec": base_spec, "episodes": base_episodes})
    base = [e["detection_rate"] for e in rows[0]["episodes"]]
    out = []
    for r in rows:
        rates = [e["detection_rate"] for e in r["episodes"]]
        out.append({
            "team": r["team"], "spec": r["spec"], "episodes": len(rates),
            "detection_rate_mean": float(np.mean(rates)), "detection_rate_std": float(np.std(rates)),
            "per_episode": rates, **({} if r is rows[0] else {"paired": paired(base, rates)}),
        })  # fmt: skip
    return out


# -- the files ---------------------------------------------------------------------------
def episode_kind(seed: int, n_episodes: int) -> str:
    """What episodes ``seed .. seed + n - 1`` are: ``"validation"`` (the training callbacks'
    seeds, from :data:`DEFAULT_SEED`), ``"Table 3's evaluation"`` where they meet 100000..100049,
    else ``"other"``.

    :param seed: first episode seed.
    :param n_episodes: episodes.
    """
    if seed < 100_050 and seed + n_episodes > 100_000:
        return "Table 3's evaluation"
    return "validation" if seed >= DEFAULT_SEED else "other"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


#: the coverage tables' columns
COVERAGE_COLUMNS = ("age (steps)", "steps", "share", "episodes", "detected", "share of misses", "near 1",
                    "near 2/3, not 1", "near none of 1-3", "detected if near 1", "if near 2/3 only",
                    "if near none")  # fmt: skip
#: the teams' comparison table's columns
COMPARISON_COLUMNS = ("team", "spec", "detection rate", "paired difference", "± SE", "better / same / worse")


def _coverage_cells(b: dict[str, Any], d: str) -> list[Any]:
    """One bucket of ages under the definition of near ``d``."""
    c = b[d]
    return [b["bucket"], b["steps"], _pct(b["share"]), b["episodes"], _pct(b["detected"]),
            _pct(b["share_of_misses"]), *(_pct(c[k]["share"]) for k in CATEGORIES),
            *(_pct(c[k]["detected"]) for k in CATEGORIES)]  # fmt: skip


def _comparison_cells(r: dict[str, Any]) -> list[str]:
    """One team against the first, paired by episode."""
    p = r.get("paired")
    diff = "-" if p is None else f"{p['mean']:+.3f} ± {p['std']:.3f}"
    se = "-" if p is None else f"{p['se']:.3f}"
    wl = "-" if p is None else f"{p['wins']} / {p['ties']} / {p['losses']}"
    return [r["team"], f"`{r['spec']}`", pm(r["detection_rate_mean"], r["detection_rate_std"]), diff, se, wl]


def to_markdown(result: dict[str, Any], prov: dict[str, str]) -> str:
    """The command's markdown: the coverage table per definition of near, then the comparison.

    :param result: ``{"coverage": measure(...), "comparison": compare(...) or [], ...}``.
    :param prov: the run's provenance.
    """
    cov = result["coverage"]
    lines = [
        f"# Where the evader is relative to the filter's Gaussians ({cov['label']}'s rollouts)",
        "",
        produced_by(prov),
        "",
        f"{result['n_episodes']} {episode_kind(result['seed'], result['n_episodes'])} episodes from seed "
        f"{result['seed']} (Table 3's are 100000..100049); {cov['steps']} steps; Gaussians of `{result['filter']}` "
        "ranked by weight (1 = the heaviest, the rule's target). A step: the observation the team "
        "acts on and the detection (search party or helicopter) at the end of the env step after it; "
        "age = steps since the team's last detection as the observation records it (cameras count; "
        "none yet = before the episode's first detection); share of misses = the bucket's share of the undetected steps; episodes = "
        "episodes with a step in the bucket.",
        "",
        "Near: **range** = within 3 r100 of the mean (where a search party at the mean could detect "
        "the evader: terrain at the mean, the evader's speed of the step); **r100** = within r100 "
        "(detection certain); **2sigma** = within 2 standard deviations of the Gaussian.",
    ]
    for d in NEAR_DEFINITIONS:
        lines += ["", f"## Near = {d}", ""]
        lines += markdown_table(COVERAGE_COLUMNS, (_coverage_cells(b, d) for b in cov["buckets"]))
    comp = result.get("comparison") or []
    if comp:
        lines += [
            "",
            f"## Teams on the same {result['n_episodes']} episodes",
            "",
            f"Detection rate, mean ± std over episodes; paired = per-episode difference from "
            f"{comp[0]['team']} (mean ± std, ± standard error), episodes better / same / worse.",
            "",
        ]
        lines += markdown_table(COMPARISON_COLUMNS, (_comparison_cells(r) for r in comp))
    return "\n".join(lines) + "\n"


def run(
    out: Path,
    team_spec: str = DEFAULT_TEAM,
    filter_checkpoint: str | Path = DEFAULT_FILTER,
    compare_specs: Sequence[str] = (),
    n_episodes: int = 50,
    seed: int = DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    team_seed: int = 0,
    batch: int = 10,
    progress: bool = False,
) -> list[Path]:
    """Measure, compare, and write ``<out>/gaussian_coverage.{md,json}``; returns the files.

    :param out: the folder (made if missing).
    :param team_spec: the team whose rollouts are measured (the rule).
    :param filter_checkpoint: the filter whose Gaussians classify.
    :param compare_specs: teams evaluated against ``team_spec`` on the same episodes.
    :param n_episodes: episodes.
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param team_seed: seed of the teams' own randomness.
    :param batch: episodes side by side.
    :param progress: progress bars.
    """
    cov = measure(team_spec, filter_checkpoint, n_episodes, seed, env_kwargs, team_seed, batch, progress)
    comparison = []
    if compare_specs:
        comparison = compare(
            team_spec,
            compare_specs,
            n_episodes,
            seed,
            env_kwargs,
            team_seed,
            batch,
            progress,
            cov["episodes"],
        )
    result = {
        "team": team_spec, "filter": str(filter_checkpoint), "n_episodes": n_episodes, "seed": seed,
        "env_kwargs": env_kwargs or {}, "team_seed": team_seed, "coverage": cov, "comparison": comparison,
    }  # fmt: skip
    prov = provenance()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return atomic_write_all(
        {  # both or neither
            out / "gaussian_coverage.md": to_markdown(result, prov).encode(),
            out / "gaussian_coverage.json": json_bytes({"provenance": prov, **result}),
        }
    )
