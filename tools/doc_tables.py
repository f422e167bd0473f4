"""Regenerate the results tables of README.md and docs/*.md from stored results.json files.

A table is never typed by hand: a page holds a marked block

    <!-- results-table: docs/results/av-digits-disjoint rows=exfecam,fecam columns=strategy,A_D -->
    ...generated...
    <!-- /results-table -->

and this script replaces what lies between the markers with ``clfusion bench``'s own
comparison table (:func:`clfusion.experiment.comparison.markdown`) of the results files in the
folder: one row per ``LABEL.json`` (a copy of a run's results.json, validated against the shipped
schema), labelled by the file's stem. ``rows=`` picks and orders the rows (default: every file,
sorted by name); ``columns=`` picks and orders the columns by their header (default: all).
Besides the comparison table's columns, ``columns=`` may name the semi-supervised counts of
``results.json``'s ``ssl`` (:data:`EXTRA`): ``accepted`` (pseudo-labels kept a seed, mean ±
std), ``right%`` (pooled over seeds) and ``unknown`` (accepted rows of classes not learned
yet, a seed); a run without SSL shows ``—``. With ``base=LABEL`` the column ``dA_D`` is each
row's A_D minus that row's (means over seeds), the change a setting makes.

    python tools/doc_tables.py            # rewrite the blocks in place
    python tools/doc_tables.py --check    # exit 1 naming every block that is out of date

tests/test_doc_tables.py runs the check, so a results file and its table cannot drift apart.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from clfusion.core.formatting import mean_std
from clfusion.experiment import comparison, results

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(
    r"(?P<open><!-- results-table: (?P<spec>[^>]*?) -->\n)(?P<body>.*?)"
    r"(?P<close><!-- /results-table -->)",
    re.S,
)


def _options(spec: str) -> tuple[str, dict[str, list[str]]]:
    """The folder and the ``key=a,b`` options of a block's marker."""
    folder, *rest = spec.split()
    options = {}
    for item in rest:
        key, sep, value = item.partition("=")
        if not sep or key not in ("rows", "columns", "base"):
            raise ValueError(
                f"results-table option {item!r}: expected rows=..., columns=... or base=..."
            )
        options[key] = [v for v in value.split(",") if v]
    return folder, options


def _ssl_count(name: str):
    """A cell of ``ssl[name]`` (mean ± std over seeds), ``—`` without it."""

    def cell(result: dict) -> str:
        value = result.get("ssl", {}).get(name)
        return mean_std(value, count=True) if isinstance(value, dict) else "—"

    return cell


def _ssl_right(result: dict) -> str:
    ssl = result.get("ssl", {})
    value = ssl.get("pooled_pseudo_label_accuracy")
    return (
        "—" if value is None or ssl.get("protocol") == "none" or value != value else f"{value:.1f}"
    )


#: the columns a block may ask for beyond the comparison table's, and how each cell is made
EXTRA = {
    "accepted": _ssl_count("accepted"),
    "right%": _ssl_right,
    "unknown": _ssl_count("unknown"),
}


def _select(header: list[str], body: list[list[str]], columns: list[str] | None) -> str:
    """The markdown of the chosen columns, in the chosen order (a marker names a header with
    spaces by ``_`` in their place: ``final_vision`` for ``final vision``)."""
    if columns:
        names = [h.replace(" ", "_") for h in header]
        missing = [c for c in columns if c.replace(" ", "_") not in names]
        if missing:
            raise ValueError(f"no column {missing} in a table with columns {header}")
        index = [names.index(c.replace(" ", "_")) for c in columns]
        header = [header[i] for i in index]
        body = [[row[i] for i in index] for row in body]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def render(spec: str, root: Path = ROOT) -> str:
    """The table a block's marker asks for, from the results files it names."""
    folder, options = _options(spec)
    files = {p.stem: p for p in sorted((root / folder).glob("*.json"))}
    if not files:
        raise ValueError(f"{folder}: no results files (*.json)")
    labels = options.get("rows") or list(files)
    unknown = [label for label in labels if label not in files]
    if unknown:
        raise ValueError(f"{folder}: no results file for rows {unknown}")
    runs = [results.validate(files[label]) for label in labels]
    header, body = comparison.rows(runs, labels)
    extra = [c for c in options.get("columns") or [] if c in EXTRA and c not in header]
    header = header + extra
    body = [cells + [EXTRA[c](run) for c in extra] for cells, run in zip(body, runs, strict=True)]
    if "dA_D" in (options.get("columns") or []):
        base = (options.get("base") or [""])[0]
        if base not in files:
            raise ValueError(f"{folder}: column dA_D needs base=LABEL of a stored row")
        ref = results.validate(files[base])["A_D"]["mean"]
        header = header + ["dA_D"]
        body = [
            cells + [f"{run['A_D']['mean'] - ref:+.2f}"]
            for cells, run in zip(body, runs, strict=True)
        ]
    return _select(header, body, options.get("columns"))


def regenerate(text: str, root: Path = ROOT) -> str:
    """``text`` with every marked block's body replaced by its rendered table."""
    return BLOCK.sub(lambda m: m["open"] + render(m["spec"], root) + m["close"], text)


def pages(root: Path = ROOT) -> list[Path]:
    """The pages that may hold results tables."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only say which blocks are stale")
    args = parser.parse_args(argv)
    stale = []
    for page in pages():
        text = page.read_text(encoding="utf-8")
        try:
            new = regenerate(text)
        except (ValueError, OSError) as err:
            print(f"{page.relative_to(ROOT)}: {err}", file=sys.stderr)
            return 1
        if new != text:
            stale.append(page)
            if not args.check:
                page.write_text(new, encoding="utf-8")
    for page in stale:
        verb = "is out of date" if args.check else "rewritten"
        print(f"{page.relative_to(ROOT)}: {verb}", file=sys.stderr if args.check else sys.stdout)
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
