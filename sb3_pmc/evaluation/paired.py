"""Teams compared episode by episode: the rows of an evaluation (``python -m sb3_pmc.evaluate
--out``) all ran the same episodes (seeds ``first_seed + i``), so each team's detection rate
can be read against a reference team's on the same episode. A paired difference removes
the episodes' own spread (some are easy for every team), which dominates a mean ± std over
episodes: the per-episode std is 0.13-0.18 where the teams differ by 0.01-0.02.

For each team against the reference: the mean of the per-episode differences, its standard
error (sample std / sqrt(n)), and how many episodes the team detects more, less or the same
(within ``tie``), with the two-sided sign test's p-value over the episodes that differ.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: differences of at most this much detection rate count as a tie (the same episode)
TIE = 1e-3


def sign_test_p(better: int, worse: int) -> float:
    """Two-sided sign test: the chance of a split at least this uneven when each differing
    episode is a fair coin.

    :param better: episodes where the team detects more.
    :param worse: episodes where it detects less.
    """
    n, k = better + worse, min(better, worse)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def paired_rows(evaluation: dict[str, Any], reference: str, tie: float = TIE) -> list[dict[str, Any]]:
    """Every other team of ``evaluation`` against ``reference``, episode by episode.

    :param evaluation: an evaluation's JSON (``rows``, each with its ``team`` and ``episodes``).
    :param reference: the reference team's label.
    :param tie: differences within this are ties.
    :raises ValueError: no such team, or rows of other episode counts.
    """
    rows = {
        r["team"]: np.array([e["detection_rate"] for e in r["episodes"]], dtype=float)
        for r in evaluation["rows"]
    }
    if reference not in rows:
        raise ValueError(f"no team {reference!r} in the evaluation; its teams: {', '.join(rows)}")
    ref = rows[reference]
    out = []
    for team, det in rows.items():
        if team == reference:
            continue
        if len(det) != len(ref):
            raise ValueError(f"{team!r} ran {len(det)} episodes, {reference!r} {len(ref)}: not paired")
        diff = det - ref
        better, worse = int((diff > tie).sum()), int((diff < -tie).sum())
        out.append(
            {
                "team": team,
                "episodes": len(diff),
                "mean_difference": float(diff.mean()),
                "standard_error": float(diff.std(ddof=1) / math.sqrt(len(diff)))
                if len(diff) > 1
                else float("nan"),
                "better": better,
                "worse": worse,
                "ties": len(diff) - better - worse,
                "sign_test_p": sign_test_p(better, worse),
            }
        )
    return out
