"""The pieces every study's markdown report is made of (a leaf: numpy and stdlib only).

- :func:`provenance_lines` / :func:`produced_by`: where the report came from (the
  :func:`sb3_pmc.common.provenance.provenance` of its command), as four lines under the title
  or as one sentence;
- :func:`markdown_table`: a table from its header and rows;
- :func:`pm` / :func:`mean_std`: ``mean ± std`` with the digits the caller asks for.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


def provenance_lines(prov: dict[str, str], date_label: str = "Date (UTC)", more: bool = False) -> list[str]:
    """``Command``, ``Git revision``, ``Machine`` and date lines, each but the last ending in a
    markdown line break (two spaces).

    :param prov: the command's provenance (``command``, ``git_revision``, ``machine``, ``date_utc``).
    :param date_label: the date line's label (``"Written (UTC)"`` where the date is when the
        file was written rather than when the command ran).
    :param more: the paragraph goes on after the date: that line ends in a line break too.
    """
    return [
        f"Command: `{prov['command']}`  ",
        f"Git revision: `{prov['git_revision']}`  ",
        f"Machine: {prov['machine']}  ",
        f"{date_label}: {prov['date_utc']}" + ("  " if more else ""),
    ]


def produced_by(prov: dict[str, str]) -> str:
    """The one sentence ``Produced by `<command>` at git <revision> on <machine> (<date>).``

    :param prov: the command's provenance.
    """
    return f"Produced by `{prov['command']}` at git {prov['git_revision']} on {prov['machine']} ({prov['date_utc']})."


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> list[str]:
    """A markdown table's lines: ``| a | b |``, ``|---|---|``, then one line per row.

    :param header: the column names.
    :param rows: the cells of each row (``str()`` of each), as many as ``header``'s.
    :raises ValueError: a row with another number of cells.
    """
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [str(c) for c in row]
        if len(cells) != len(header):
            raise ValueError(f"a table row has {len(cells)} cells, the header {len(header)}: {cells}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def pm(mean: float, std: float, digits: int = 3, sep: str = " ± ") -> str:
    """``mean ± std``, both with ``digits`` decimals (fixed point).

    :param mean: the mean.
    :param std: the standard deviation.
    :param digits: decimals of both.
    :param sep: what goes between them (``" +- "`` in plain-text reports).
    """
    return f"{mean:.{digits}f}{sep}{std:.{digits}f}"


def mean_std(values: Iterable[float | None], digits: int = 3, sep: str = " ± ", missing: str = "—") -> str:
    """:func:`pm` of the mean and the (population) std of ``values``, ``None`` values left out.

    :param values: the values (e.g. one per seed).
    :param digits: decimals of both.
    :param sep: what goes between them.
    :param missing: the cell when no value is left.
    """
    vals = [v for v in values if v is not None]
    if not vals:
        return missing
    return pm(np.mean(vals), np.std(vals), digits, sep)
