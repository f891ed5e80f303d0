"""Teams against a reference team, episode by episode: ``python -m sb3_pmc.paired EVAL.json
--reference LABEL [LABEL ...] [--out FILE.md]``.

``EVAL.json`` is what ``python -m sb3_pmc.evaluate --out`` writes (every row on the same
episodes). For each reference it prints, and with ``--out`` writes as markdown (with this
command's provenance and the evaluation's), each other team's mean difference in detection rate to the reference, its
standard error, the episodes it detects more / less / the same, and the sign test's p. The
library behind it is :mod:`sb3_pmc.evaluation.paired`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PROG = "python -m sb3_pmc.paired"


def to_markdown(tables: dict[str, list[dict]], evaluation: dict, prov: dict) -> str:
    """The paired tables (one per reference) with where they came from."""
    from sb3_pmc.common.report import markdown_table, provenance_lines

    ev = evaluation["provenance"]
    lines = [
        "# Detection rate against reference teams, episode by episode",
        "",
        *provenance_lines(prov),
        "",
        f"The evaluation: `{ev['command']}` at git `{ev['git_revision']}` ({ev['date_utc']}); "
        f"{evaluation['rows'][0]['summary']['episodes']} episodes from seed {evaluation['first_seed']}, "
        "the same for every team.",
    ]
    for reference, rows in tables.items():
        lines += ["", f"## Against {reference}", ""]
        lines += markdown_table(
            ["team", "episodes", "mean difference", "standard error", "more / less / same", "sign test p"],
            (
                [r["team"], r["episodes"], f"{r['mean_difference']:+.4f}", f"{r['standard_error']:.4f}",
                 f"{r['better']} / {r['worse']} / {r['ties']}", f"{r['sign_test_p']:.2g}"]
                for r in rows
            ),
        )  # fmt: skip
    lines += [
        "",
        "Mean difference: the team's detection rate minus the reference's, averaged over the "
        "episodes; more / less / same: episodes where the team detects more, less, or within "
        "0.001; sign test: two-sided, over the episodes that differ.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    from sb3_pmc.common.provenance import provenance, write_text
    from sb3_pmc.evaluation.paired import paired_rows

    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("evaluation", type=Path, help="an evaluation's JSON (python -m sb3_pmc.evaluate --out)")
    p.add_argument(
        "--reference", nargs="+", required=True, help="reference teams' labels (rows of the evaluation)"
    )
    p.add_argument("--out", type=Path, help="also write the tables as markdown here")
    args = p.parse_args(argv)
    try:
        evaluation = json.loads(args.evaluation.read_text())
        tables = {ref: paired_rows(evaluation, ref) for ref in args.reference}
    except FileNotFoundError:
        p.error(f"{args.evaluation}: no such file")
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        p.error(f"{args.evaluation} is not an evaluation's JSON ({type(err).__name__}: {err})")
    except ValueError as err:
        p.error(str(err))
    for reference, rows in tables.items():
        width = max((len(r["team"]) for r in rows), default=4)
        print(f"against {reference}:")
        for r in rows:
            print(
                f"  {r['team']:<{width}}  {r['mean_difference']:+.4f} (SE {r['standard_error']:.4f})  "
                f"more {r['better']}, less {r['worse']}, same {r['ties']}  sign test p {r['sign_test_p']:.2g}"
            )
    if args.out:
        write_text(args.out, to_markdown(tables, evaluation, provenance()))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
