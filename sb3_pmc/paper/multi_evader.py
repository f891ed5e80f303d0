"""Several evaders at once: every team on the same episodes for 1, 2 and 3 evaders
(``python -m sb3_pmc.multi_evader``; beyond the paper, its first future-work item).

For each evader count, every team plays the same ``n`` episodes (seeds ``EVAL_SEED + i``,
Table 3's with ``n = 50``) of the env with ``n_evaders`` set; scripted teams split their
searchers among the evaders (:mod:`sb3_pmc.teams.split`), a learned team is the one trained
for that count (a model of another count is refused: its observation has another size, and
the cell says so). Per team and count:

- the detection rate (the mean over evaders of the share of its steps in the game in which a
  searcher detects it), each evader's, and the share of steps in which any evader is detected;
- the closest distance (mean over evaders);
- how the searchers split: at every step each searcher is counted for the evader still in the
  game nearest to it (the true positions: a diagnostic, never a team's input), giving the mean
  number of searchers near the most and the least followed evader (the k-th most followed over
  the steps with at least k + 1 evaders in the game), and the share of steps in
  which an evader in the game has no searcher nearer to it than to another evader ("alone");
  the same counts over time (bins of 50 steps) for the figure. Only steps at which the evaders
  in the game are at least :data:`APART` cells from each other count (nearer, "nearest"
  says little about whom a searcher follows: the evaders start 100 cells apart); the table
  gives the share of steps that counted.

Outputs: ``<out>.md`` (a table per count, with provenance), ``<out>.csv``, ``<out>.json``
(every episode) and ``<out>.png`` (detection rate per team and count; the searchers near the
least followed evader over time, for two evaders).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common.provenance import atomic_write_all, comment_header, json_bytes, provenance
from sb3_pmc.common.report import markdown_table, pm, provenance_lines
from sb3_pmc.evaluation.evaluation import EVAL_SEED, evaluate_policy_episodes, resolve_team
from sb3_pmc.paper.figures import multi_evader_figure

#: the evader counts of the study
COUNTS = (1, 2, 3)
#: the scripted rows (the learned teams are added by the command line)
DEFAULT_TEAMS = ("heuristic", "eed", "highest-prob:pretrained/pmc_heuristic.pt")
#: reference rows, not observation-only
REFERENCE_TEAMS = ("oracle",)
#: steps per bin of the split-over-time profile, and the bins (the last holds the rest)
BIN_STEPS = 50
N_BINS = 12
#: the least distance (cells) between the evaders in the game for a step to count in the split
APART = 150.0


class SplitTracker:
    """Counts, at every step, the searchers nearest each evader in the game (an ``on_step``
    hook of :func:`sb3_pmc.evaluation.evaluation.evaluate_policy_episodes`).

    :param n_agents: searchers per env copy.
    :param n_evaders: evaders.
    :param map_size: cells per map side (positions in observations are divided by it).
    :param layout: the env's observation layout.
    """

    def __init__(self, n_agents: int, n_evaders: int, map_size: int, layout) -> None:
        self.n_agents, self.n_evaders, self.map_size, self.layout = n_agents, n_evaders, map_size, layout
        self.steps = 0  # steps that counted (the evaders apart)
        self.seen = 0  # steps with an evader in the game
        # searchers near the most .. least followed evader, and the steps with that many in the
        # game (the k-th most followed exists while at least k + 1 evaders play)
        self.sorted_sum = np.zeros(n_evaders)
        self.sorted_n = np.zeros(n_evaders)
        self.alone_steps = 0
        self.bin_sum = np.zeros((N_BINS, n_evaders))
        self.bin_count = np.zeros((N_BINS, n_evaders))

    def __call__(self, obs: np.ndarray, infos: Sequence[dict]) -> None:
        positions = self.layout.get(np.asarray(obs, dtype=np.float64), "own_position") * self.map_size
        for start in range(0, len(infos), self.n_agents):
            info = infos[start]
            evaders = np.asarray(info["evader_position"], dtype=np.float64).reshape(-1, 2)
            playing = np.asarray(info.get("evader_in_game", np.ones(len(evaders), bool)), dtype=bool)
            if not playing.any():
                continue
            live = np.flatnonzero(playing)
            self.seen += 1
            if live.size > 1:
                gaps = np.linalg.norm(evaders[live, None, :] - evaders[None, live, :], axis=-1)
                if gaps[np.triu_indices(live.size, 1)].min() < APART:
                    continue  # the evaders too near each other to say whom a searcher follows
            own = positions[start : start + self.n_agents]
            dist = np.linalg.norm(own[:, None, :] - evaders[None, live, :], axis=-1)
            counts = np.bincount(np.argmin(dist, axis=1), minlength=live.size)
            ordered = np.zeros(self.n_evaders)
            ordered[: live.size] = np.sort(counts)[::-1]
            playing_k = np.arange(self.n_evaders) < live.size
            self.steps += 1
            self.sorted_sum += ordered
            self.sorted_n += playing_k
            self.alone_steps += bool((counts == 0).any())
            b = min(int(info["t"]) // BIN_STEPS, N_BINS - 1)
            self.bin_sum[b] += ordered
            self.bin_count[b] += playing_k

    def summary(self) -> dict[str, Any]:
        """The split's means over every recorded step (see the module docstring)."""
        steps = max(self.steps, 1)
        profile = self.bin_sum / np.maximum(self.bin_count, 1)
        return {
            "steps": int(self.steps),
            "counted_share": self.steps / max(self.seen, 1),
            "searchers_near_sorted": (self.sorted_sum / np.maximum(self.sorted_n, 1)).tolist(),
            "alone_share": self.alone_steps / steps,
            "profile_bin_steps": BIN_STEPS,
            "profile": profile.tolist(),
            "profile_steps": self.bin_count.astype(int).tolist(),
        }


def _models_of(spec: str) -> tuple[str, list[str]] | None:
    """``LABEL=A.zip,B.zip,...`` (one team's models of several training seeds, pooled in one
    row): the label and the models; None for any other spec."""
    label, eq, rest = spec.partition("=")
    paths = rest.split(",")
    if not eq or len(paths) < 2 or not all(p.endswith(".zip") for p in paths):
        return None
    return label, paths


def evaluate_cell(spec: str, n_evaders: int, n_episodes: int, seed: int) -> dict[str, Any]:
    """One team on ``n_episodes`` episodes with ``n_evaders`` evaders: its label, summary,
    per-evader means, split and episodes; ``{"refused": reason}`` for a team that cannot play
    that env (a model trained for another count). ``LABEL=A.zip,B.zip,C.zip`` pools the
    models of several training seeds in one row (every seed on the same episodes; the
    summary also gives the mean ± std of the per-seed means, ``seed_detection_rate_*``).

    :param spec: a team spec (:func:`sb3_pmc.evaluation.evaluation.resolve_team`), or such a group.
    :param n_evaders: evaders of the env.
    :param n_episodes: episodes.
    :param seed: first episode seed.
    """
    from fugitive_escape.config import FugitiveConfig
    from fugitive_escape.observation import ObservationLayout
    from sb3_pmc.evaluation.evaluation import summarise

    env_kwargs = {"n_evaders": n_evaders}
    config = FugitiveConfig.from_kwargs(**env_kwargs)
    group = _models_of(spec)
    members = [spec] if group is None else group[1]
    try:
        teams = [resolve_team(m, config, 0) for m in members]
    except ValueError as err:
        return {"spec": spec, "refused": str(err)}
    label = teams[0][0] if group is None else group[0]
    tracker = SplitTracker(
        config.n_searchers, n_evaders, config.map_size, ObservationLayout.for_config(config)
    )
    per_seed = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        for _, team in teams:
            per_seed.append(
                evaluate_policy_episodes(
                    team, n_episodes, seed, env_kwargs, 10, False, label, on_step=tracker
                )
            )
    episodes = [e for eps in per_seed for e in eps]
    per_evader = [
        float(np.mean([ep["per_evader"][k]["detection_rate"] if "per_evader" in ep else ep["detection_rate"]
                       for ep in episodes]))
        for k in range(n_evaders)
    ]  # fmt: skip
    any_rate = [ep.get("any_detection_rate", ep["detection_rate"]) for ep in episodes]
    summary = summarise(episodes)
    if group is not None:
        means = [summarise(eps)["detection_rate_mean"] for eps in per_seed]
        summary |= {"seeds": len(means), "seed_detection_rate_mean": float(np.mean(means)),
                    "seed_detection_rate_std": float(np.std(means)), "seed_detection_rates": means}  # fmt: skip
    row = {
        "spec": spec,
        "team": label,
        "summary": summary,
        "per_evader_detection_rate": per_evader,
        "any_detection_rate_mean": float(np.mean(any_rate)),
        "any_detection_rate_std": float(np.std(any_rate)),
        "split": tracker.summary(),
        "episodes": episodes,
    }
    if any(getattr(team, "needs_true_state", False) for _, team in teams):
        row["reference"] = (
            "its searchers are told the evaders' true positions and which are still in the game: "
            "a reference for the headroom, not a search team"
        )
    return row


def run_study(
    teams: Sequence[str],
    counts: Sequence[int] = COUNTS,
    n_episodes: int = 50,
    seed: int = EVAL_SEED,
    progress: bool = True,
) -> dict[str, Any]:
    """Every team on the same episodes for each evader count (per-episode data kept).

    :param teams: team specs.
    :param counts: evader counts (each >= 1).
    :param n_episodes: episodes per team and count.
    :param seed: first episode seed.
    :param progress: a progress bar (one step per team and count).
    :raises ValueError: a count below 1, or a spec no count can run.
    """
    from tqdm import tqdm

    if not counts or min(counts) < 1:
        raise ValueError(f"evader counts must be >= 1, got {list(counts)}")
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    cells: dict[str, dict[str, Any]] = {}
    with tqdm(total=len(teams) * len(counts), desc="teams x counts", disable=not progress) as bar:
        for n in counts:
            cells[str(n)] = {}
            for spec in teams:
                cells[str(n)][spec] = evaluate_cell(spec, n, n_episodes, seed)
                bar.update(1)
    labels = {}
    for spec in teams:
        ran = [cells[str(n)][spec] for n in counts if "team" in cells[str(n)][spec]]
        if not ran:
            reasons = "; ".join(cells[str(n)][spec]["refused"] for n in counts)
            raise ValueError(f"team {spec!r} runs on none of the evader counts {list(counts)}: {reasons}")
        labels[spec] = ran[0]["team"]
    return {"teams": list(teams), "labels": labels, "counts": list(counts), "episodes": n_episodes,
            "seed": seed, "cells": cells}  # fmt: skip


def _split_text(cell: dict[str, Any]) -> str:
    near = cell["split"]["searchers_near_sorted"]
    return " / ".join(f"{v:.1f}" for v in near)


def study_markdown(study: dict[str, Any], prov: dict[str, str]) -> str:
    """A table per evader count, with the provenance."""
    lines = [
        "# Several evaders: every team on the same episodes for each evader count",
        "",
        *provenance_lines(prov),
        "",
        f"{study['episodes']} episodes per team and count (seeds {study['seed']}..{study['seed'] + study['episodes'] - 1}, "
        "the same for every team; Table 3's with 50). Mean ± std over episodes (a learned row pools its "
        "training seeds' models, each on those episodes; 'over seeds': mean ± std of the per-seed means). "
        "Detection rate: the mean over "
        "evaders of the share of its steps in the game in which a searcher detects it. Searchers near: at each "
        "step, the searchers nearest each evader in the game, most followed evader first (mean over steps); "
        "alone: the share of steps in which an evader in the game has none; counted: the share of steps at "
        f"which the evaders in the game were at least {APART:g} cells apart, the only ones these two count. "
        "See `sb3_pmc/paper/multi_evader.py`.",
    ]
    for n in study["counts"]:
        cells = study["cells"][str(n)]
        per = [f"evader {k}" for k in range(n)] if n > 1 else []
        head = [
            "team",
            "detection rate",
            "over seeds",
            *per,
            "any evader detected",
            "closest distance",
            "searchers near",
            "alone",
            "counted",
        ]
        rows = []
        for spec in study["teams"]:
            c = cells[spec]
            if "refused" in c:
                continue
            s = c["summary"]
            rows.append([
                c["team"],
                pm(s["detection_rate_mean"], s["detection_rate_std"]),
                pm(s["seed_detection_rate_mean"], s["seed_detection_rate_std"]) if "seeds" in s else "—",
                *(f"{v:.3f}" for v in (c["per_evader_detection_rate"] if n > 1 else [])),
                pm(c["any_detection_rate_mean"], c["any_detection_rate_std"]),
                pm(s["closest_distance_mean"], s["closest_distance_std"]),
                _split_text(c),
                f"{c['split']['alone_share']:.3f}",
                f"{c['split']['counted_share']:.2f}",
            ])  # fmt: skip
        lines += ["", f"## {n} evader{'s' if n > 1 else ''}", "", *markdown_table(head, rows)]
        refs = [c for c in cells.values() if c.get("reference")]
        if refs:
            lines += ["", *(f"Reference row {c['team']}: {c['reference']}." for c in refs)]
        refused = [(study["labels"][spec], c["refused"]) for spec, c in cells.items() if "refused" in c]
        if refused:
            lines += ["", "Not run at this count (the team cannot play this env):", ""]
            lines += [f"- {label}: {why}" for label, why in refused]
    return "\n".join(lines) + "\n"


def study_csv(study: dict[str, Any], prov: dict[str, str]) -> str:
    """One line per (evader count, team) that ran."""
    width = max(study["counts"])
    per = ",".join(f"evader_{k}_detection_rate" for k in range(width))
    near = ",".join(f"searchers_near_{k}" for k in range(width))
    lines = [comment_header(prov).rstrip("\n"),
             f"n_evaders,team,episodes,detection_rate_mean,detection_rate_std,{per},any_detection_rate_mean,"
             f"closest_distance_mean,closest_distance_std,{near},alone_share"]  # fmt: skip
    for n in study["counts"]:
        for spec in study["teams"]:
            c = study["cells"][str(n)][spec]
            if "refused" in c:
                continue
            s = c["summary"]
            rates = c["per_evader_detection_rate"] + [float("nan")] * (width - n)
            near_v = c["split"]["searchers_near_sorted"] + [float("nan")] * (width - n)
            vals = [s["detection_rate_mean"], s["detection_rate_std"], *rates, c["any_detection_rate_mean"],
                    s["closest_distance_mean"], s["closest_distance_std"], *near_v, c["split"]["alone_share"]]  # fmt: skip
            lines.append(f'{n},"{c["team"]}",{s["episodes"]},' + ",".join(f"{v:.6g}" for v in vals))
    return "\n".join(lines) + "\n"


def write_study(study: dict[str, Any], out: str | Path, prov: dict[str, str] | None = None) -> list[Path]:
    """``<out>.md``, ``.csv``, ``.json`` and ``<out>.png``."""
    out = Path(out)
    prov = prov or provenance()
    written = atomic_write_all(
        {
            out.with_suffix(".md"): study_markdown(study, prov).encode(),
            out.with_suffix(".csv"): study_csv(study, prov).encode(),
            out.with_suffix(".json"): json_bytes({"provenance": prov, **study}),
        }
    )
    written.append(multi_evader_figure(study, out.with_suffix(".png")))
    return written
