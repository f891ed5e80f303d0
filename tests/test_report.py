"""sb3_pmc.common.report: provenance lines, markdown tables, mean ± std."""

from __future__ import annotations

import pytest

from sb3_pmc.common.report import markdown_table, mean_std, pm, produced_by, provenance_lines

PROV = {
    "command": "python -m x --y",
    "git_revision": "abc",
    "machine": "CPU, 2 cores",
    "date_utc": "2026-01-01",
}


def test_provenance_lines_end_in_markdown_breaks():
    assert provenance_lines(PROV) == [
        "Command: `python -m x --y`  ",
        "Git revision: `abc`  ",
        "Machine: CPU, 2 cores  ",
        "Date (UTC): 2026-01-01",
    ]
    assert provenance_lines(PROV, date_label="Written (UTC)", more=True)[-1] == "Written (UTC): 2026-01-01  "


def test_produced_by_is_one_sentence():
    assert produced_by(PROV) == "Produced by `python -m x --y` at git abc on CPU, 2 cores (2026-01-01)."


def test_markdown_table_has_a_header_a_rule_and_one_line_per_row():
    assert markdown_table(["a", "b c"], [["1", 2], ("x", "—")]) == [
        "| a | b c |",
        "|---|---|",
        "| 1 | 2 |",
        "| x | — |",
    ]
    assert markdown_table(["a"], []) == ["| a |", "|---|"]
    with pytest.raises(ValueError, match="a table row has 1 cells, the header 2"):
        markdown_table(["a", "b"], [["only one"]])


def test_mean_std_with_the_callers_digits_and_separators():
    assert pm(0.12345, 0.01, 3) == "0.123 ± 0.010"
    assert pm(0.12345, 0.01, 4) == "0.1235 ± 0.0100"
    assert mean_std([1.0, 2.0, 3.0]) == "2.000 ± 0.816"  # the population std, numpy's
    assert mean_std([1.0, None, 3.0], 2) == "2.00 ± 1.00"  # None values left out
    assert mean_std([0.5, 0.25], 3, sep=" +- ") == "0.375 +- 0.125"
    assert mean_std([None, None]) == "—" and mean_std([], missing="-") == "-"
