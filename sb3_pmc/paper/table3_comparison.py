"""An evaluation's markdown table next to the paper's Table 3 numbers for the same rows."""

from __future__ import annotations

from typing import Any

from sb3_pmc.common.report import markdown_table, pm
from sb3_pmc.evaluation.evaluation import to_markdown as evaluation_markdown
from sb3_pmc.paper.numbers import TABLE3


def table3_lines(teams: list[str]) -> list[str]:
    """Markdown lines with the paper's Table 3 row of each of ``teams`` it has (none: no lines).

    :param teams: the table's team labels, in its order.
    """
    published = [team for team in teams if team in TABLE3]
    if not published:
        return []
    lines = ["", "The paper's Table 3 for the same rows (their domain and code; for reference):", ""]
    metrics = ("detection_rate", "closest_distance", "reward")
    cells = ([team, *(pm(*TABLE3[team][m], 2) for m in metrics)] for team in published)
    return lines + markdown_table(["team", "detection rate", "closest distance", "reward"], cells)


def to_markdown(rows: list[dict[str, Any]], prov: dict[str, str], note: str | None = None) -> str:
    """:func:`sb3_pmc.evaluation.evaluation.to_markdown`'s table, then the paper's Table 3 numbers
    for the same rows.

    :param rows: :func:`~sb3_pmc.evaluation.evaluation.evaluate_teams`'s rows.
    :param prov: the provenance of the run.
    :param note: a line under the provenance (e.g. that the run was interrupted).
    """
    table = evaluation_markdown(rows, prov, note)  # its lines joined, ending in one "\n"
    extra = table3_lines([r["team"] for r in rows])
    return "\n".join([table[:-1], *extra]) + "\n"
