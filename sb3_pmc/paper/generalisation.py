"""Teams on conditions they were not trained on (``python -m sb3_pmc.generalisation``).

Every team is evaluated with :func:`sb3_pmc.evaluation.evaluation.evaluate_teams` on the same
episodes (seeds ``EVAL_SEED + i``) under each condition of :data:`CONDITIONS`, a set of env
arguments applied to the default domain:

- ``trained``: the default domain (map seed 0), what every team was built for;
- ``map 1`` .. ``map 5``: terrains generated from other map seeds (hideouts, cameras and the
  evader's start rules unchanged);
- ``detection x0.5`` / ``x2``: the detection factor halved (2) or doubled (8) for every
  detector (the paper's low and high settings are 3 and 7);
- ``other hideouts``: the known and the unknown hideout candidates swapped, so the episodes'
  hideouts lie where no team has seen one;
- ``faster evader``: the evader a third faster (cruise and top speed 20, evasive 13.3 cells
  per step). Its observation layout then normalises velocities by 20, not 15: a learned
  team's filter decodes them with the scale it was fitted on, part of what this condition
  tests.

Outputs: ``<out>.md`` (detection rate mean +- std per team and condition, with provenance),
``<out>.csv``, ``<out>.json`` (every episode) and ``<out>.png`` (a heat map of the detection
rates, each cell annotated). A team that refuses a condition's env (a filter checkpoint
refuses an observation layout other than its own: the faster evader's velocities are
normalised by 20, not 15) gets a ``refused`` cell with the reason instead of stopping the
grid. A learned model is run under such a condition on purpose (``allow_env_mismatch``,
what ``evaluate --allow-env-mismatch`` does; :mod:`sb3_pmc.common.env_match` refuses it
elsewhere): its embedded filter reads the velocities with the scale it was fitted on, part
of what this condition tests. Observations of another size stay refused.

A reference row (:data:`REFERENCE_TEAMS`, the ``oracle`` told the evader's true position)
runs like the others but is not observation-only: the grid records it under
``"reference"`` and the table says so under its rows. It bounds what a team that knew where
the evader is could detect under each condition.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common.provenance import atomic_write_all, comment_header, json_bytes, provenance
from sb3_pmc.common.report import markdown_table, pm, provenance_lines
from sb3_pmc.evaluation.evaluation import EVAL_SEED, evaluate_teams, reference_lines

#: condition name -> env arguments (over the defaults)
CONDITIONS: dict[str, dict[str, Any]] = {
    "trained": {},
    **{f"map {k}": {"map_seed": k} for k in range(1, 6)},
    "detection x0.5": {"detection_factor": 2.0},
    "detection x2": {"detection_factor": 8.0},
    "other hideouts": {"swap_hideouts": True},
    "faster evader": {
        "evader_max_speed": 20.0,
        "evader_cruise_speed": 20.0,
        "evader_evasive_speed": 40.0 / 3,
    },
}
#: the rows: the scripted teams and the filter-guided one (the shipped learned team is added)
DEFAULT_TEAMS = ("heuristic", "eed", "highest-prob:pretrained/pmc_heuristic.pt")
#: reference rows, not observation-only (the command's default puts them last)
REFERENCE_TEAMS = ("oracle",)


def condition_kwargs(name: str, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """The env arguments of condition ``name`` on top of ``base``.

    :raises ValueError: an unknown condition.
    """
    from fugitive_escape.config import FugitiveConfig

    if name not in CONDITIONS:
        raise ValueError(f"unknown condition {name!r}; conditions: {', '.join(CONDITIONS)}")
    kwargs = {**(base or {}), **CONDITIONS[name]}
    if kwargs.pop("swap_hideouts", False):
        defaults = FugitiveConfig.from_kwargs(**{k: v for k, v in kwargs.items()})
        kwargs["known_hideout_candidates"] = tuple(defaults.unknown_hideout_candidates)
        kwargs["unknown_hideout_candidates"] = tuple(defaults.known_hideout_candidates)
    return kwargs


def _condition_rows(job: tuple[Sequence[str], int, int, dict[str, Any], int]) -> list[dict[str, Any]]:
    """Every team on one condition's episodes (a worker process's job); a team that refuses
    the condition's env (e.g. a filter checkpoint of another observation layout) gives
    ``{"refused": reason}`` instead of its episodes."""
    import torch as th

    teams, n_episodes, seed, env_kwargs, threads = job
    th.set_num_threads(threads)
    rows = []
    for spec in teams:
        try:
            # a model under unseen conditions is the point here (see the module docstring)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                row = evaluate_teams(
                    [spec], n_episodes, seed, env_kwargs, progress=False, allow_env_mismatch=True
                )
            rows.append(row[0])
        except ValueError as err:
            rows.append({"spec": spec, "refused": str(err)})
    return rows


def run_grid(
    teams: Sequence[str],
    conditions: Sequence[str],
    n_episodes: int,
    base_env_kwargs: dict[str, Any] | None = None,
    seed: int = EVAL_SEED,
    progress: bool = True,
    jobs: int = 1,
) -> dict[str, Any]:
    """Evaluate every team under every condition; return the grid (per-episode data kept).

    :param teams: team specs (:func:`sb3_pmc.evaluation.evaluation.resolve_team`).
    :param conditions: names of :data:`CONDITIONS`.
    :param n_episodes: episodes per team and condition.
    :param base_env_kwargs: env arguments under every condition (e.g. a shorter episode).
    :param seed: first episode seed.
    :param progress: show a progress bar (one step per condition).
    :param jobs: conditions evaluated at a time, each in its own process with one torch
        thread (the cells do not depend on it: every condition's episodes are seeded).
    """
    import torch as th

    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise ValueError(f"unknown condition(s) {unknown}; conditions: {', '.join(CONDITIONS)}")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    threads = 1 if jobs > 1 else th.get_num_threads()
    work = [
        (list(teams), n_episodes, seed, condition_kwargs(c, base_env_kwargs), threads) for c in conditions
    ]
    labels = _row_labels(teams, base_env_kwargs)
    cells, reference = _evaluate_conditions(work, conditions, labels, jobs, progress)
    return {
        "teams": labels,
        "specs": list(teams),
        "conditions": list(conditions),
        "env_kwargs": {c: condition_kwargs(c, base_env_kwargs) for c in conditions},
        "episodes": n_episodes,
        "seed": seed,
        "cells": cells,
        "reference": reference,
    }


def _row_labels(teams: Sequence[str], base_env_kwargs: dict[str, Any] | None) -> list[str]:
    """The rows' labels, from the teams as built for the base domain (a bad spec fails here)."""
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.evaluation.evaluation import team_labels

    base = FugitiveConfig.from_kwargs(**(base_env_kwargs or {}))
    with warnings.catch_warnings():  # as the cells: a model on purpose under other env kwargs
        warnings.simplefilter("ignore", UserWarning)
        return team_labels(teams, base, 0, allow_env_mismatch=True)  # one label per row


def _evaluate_conditions(
    work: list[tuple], conditions: Sequence[str], labels: list[str], jobs: int, progress: bool
) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """The cells of every condition (here, or ``jobs`` processes at a time) and the rows that
    are not observation-only (label -> why)."""
    import multiprocessing as mp

    from tqdm import tqdm

    from sb3_pmc.common.cli import ignore_sigint, sigint_deferred

    cells: dict[str, dict[str, Any]] = {}
    reference: dict[str, str] = {}  # label -> why it is not observation-only
    with tqdm(total=len(conditions), desc="conditions", unit="condition", disable=not progress) as bar:
        pool = None
        try:
            if jobs == 1:
                results = map(_condition_rows, work)
            else:
                # Ctrl-C: the workers ignore it (no traceback from each), this process ends them
                with sigint_deferred():
                    pool = mp.get_context("fork").Pool(min(jobs, len(work)), initializer=ignore_sigint)
                results = pool.imap(_condition_rows, work)  # in order, computed jobs at a time
            for cond, rows in zip(conditions, results, strict=True):
                cells[cond] = {
                    label: {"refused": r["refused"]} if "refused" in r else
                    {"summary": r["summary"], "episodes": r["episodes"]}
                    for label, r in zip(labels, rows, strict=True)
                }  # fmt: skip
                reference.update(
                    (lab, r["reference"]) for lab, r in zip(labels, rows, strict=True) if r.get("reference")
                )
                bar.update(1)
        except BaseException:
            if pool is not None:
                pool.terminate()  # don't wait for the conditions still running
            raise
        finally:
            if pool is not None:
                pool.close()
                pool.join()
    return cells, reference


def detection_matrix(grid: dict[str, Any]) -> np.ndarray:
    """``(teams, conditions)`` mean detection rates of ``grid`` (NaN: a refused cell)."""
    cells = grid["cells"]
    return np.array(
        [
            [cells[c][t]["summary"]["detection_rate_mean"] if "summary" in cells[c][t] else np.nan
             for c in grid["conditions"]]
            for t in grid["teams"]
        ]
    )  # fmt: skip


def refusals(grid: dict[str, Any]) -> list[tuple[str, str, str]]:
    """``(team, condition, reason)`` of every cell whose team refused the condition's env."""
    return [
        (t, c, grid["cells"][c][t]["refused"])
        for t in grid["teams"]
        for c in grid["conditions"]
        if "refused" in grid["cells"][c][t]
    ]


def grid_markdown(grid: dict[str, Any], prov: dict[str, str]) -> str:
    """The detection-rate table (mean +- std over episodes) with its provenance."""
    conds = grid["conditions"]
    lines = [
        "# Generalisation: detection rate on conditions the teams were not trained on",
        "",
        *provenance_lines(prov),
        "",
        f"{grid['episodes']} episodes per cell (seeds {grid['seed']}..{grid['seed'] + grid['episodes'] - 1}, "
        "the same in every cell); mean ± std over episodes. Conditions: see "
        "`sb3_pmc/paper/generalisation.py`.",
        "",
    ]

    def cell(c: str, team: str) -> str:
        got = grid["cells"][c][team]
        if "refused" in got:
            return "refused"
        return pm(got["summary"]["detection_rate_mean"], got["summary"]["detection_rate_std"], digits=2)

    lines += markdown_table(
        ["team", *conds], ([team, *(cell(c, team) for c in conds)] for team in grid["teams"])
    )
    lines += reference_lines([{"team": t, "reference": why} for t, why in grid.get("reference", {}).items()])
    m = detection_matrix(grid)
    if "trained" in conds and len(conds) > 1:
        k = conds.index("trained")
        others = [i for i in range(len(conds)) if i != k]
        lines += [
            "",
            "Mean over the unseen conditions it ran on, and its ratio to the trained condition:",
            "",
        ]
        for i, team in enumerate(grid["teams"]):
            ran = [j for j in others if np.isfinite(m[i, j])]
            if not ran or not np.isfinite(m[i, k]):
                continue
            mean = float(m[i, ran].mean())
            ratio = mean / m[i, k] if m[i, k] > 0 else float("nan")
            of = "" if len(ran) == len(others) else f"; {len(ran)} of {len(others)} conditions"
            lines.append(f"- {team}: {mean:.3f} ({ratio:.2f} x {m[i, k]:.3f}{of})")
    refused = refusals(grid)
    if refused:
        lines += ["", "Refused cells (the team cannot run on that condition's env as it is):", ""]
        lines += [f"- {t}, {c}: {why}" for t, c, why in refused]
    return "\n".join(lines) + "\n"


def grid_csv(grid: dict[str, Any], prov: dict[str, str]) -> str:
    """One line per (team, condition): mean and std of every metric (``nan`` and 0 episodes:
    a refused cell)."""
    lines = [comment_header(prov).rstrip("\n"), "team,condition,episodes,detection_rate_mean,detection_rate_std,"
             "closest_distance_mean,closest_distance_std,reward_mean,reward_std"]  # fmt: skip
    for team in grid["teams"]:
        for c in grid["conditions"]:
            if "refused" in grid["cells"][c][team]:
                lines.append(f'"{team}","{c}",0' + ",nan" * 6)
                continue
            s = grid["cells"][c][team]["summary"]
            vals = [
                s[f"{m}_{x}"]
                for m in ("detection_rate", "closest_distance", "reward")
                for x in ("mean", "std")
            ]
            lines.append(f'"{team}","{c}",{s["episodes"]},' + ",".join(f"{v:.6g}" for v in vals))
    return "\n".join(lines) + "\n"


def write_grid(grid: dict[str, Any], out: str | Path, prov: dict[str, str] | None = None) -> list[Path]:
    """``<out>.md``, ``.csv``, ``.json`` and the heat map ``<out>.png``."""
    from sb3_pmc.paper.figures import heat_map

    out = Path(out)
    prov = prov or provenance()
    written = atomic_write_all(  # the three or none (a full disk)
        {
            out.with_suffix(".md"): grid_markdown(grid, prov).encode(),
            out.with_suffix(".csv"): grid_csv(grid, prov).encode(),
            out.with_suffix(".json"): json_bytes({"provenance": prov, **grid}),
        }
    )
    written.append(
        heat_map(
            detection_matrix(grid),
            grid["teams"],
            grid["conditions"],
            out.with_suffix(".png"),
            title="detection rate on conditions the teams were not trained on",
            blank_label="refused",
        )
    )
    return written
