"""Write the measured unknown-object table of ``docs/model.md`` from the stored perf JSON.

The table sits between ``<!-- model-table -->`` and ``<!-- /model-table -->``; it is made only
from ``perf/model-av-digits.json``, ``perf/model-icub-grasp.json`` and
``perf/model-icub-grasp-objects.json`` (``tools/measure_model.py`` writes them), never typed
by hand. ``--check`` exits 1 when the page holds another table (``tests/test_model_table.py``
runs the check).

    python tools/model_table.py [--check]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "model.md"
#: stored results, by file name: ``model-NAME.json``; ``icub-grasp-objects`` holds out two other
#: objects (``--unknown-classes book,med_coke``), the held-out check for icub-grasp
SOURCES = ("av-digits", "icub-grasp", "icub-grasp-objects")
START, END = "<!-- model-table -->", "<!-- /model-table -->"
HEADER = (
    "| benchmark, rows | domain | accuracy known | AUROC (p-value) | AUROC (best score) "
    "| known rows flagged | never-seen rows flagged | rows known / never-seen | p-value scale |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
)


def _pct(value: float | None) -> str:
    return "" if value is None else f"{100.0 * value:.1f}%"


def _auc(value: float | None) -> str:
    return "" if value is None else f"{value:.3f}"


def _line(where: str, domain: str, entry: dict) -> str:
    acc = entry.get("accuracy_known")
    return (
        f"| {where} | {domain} | {'' if acc is None else f'{acc:.1f}%'} | "
        f"{_auc(entry['auroc'])} | {_auc(entry.get('auroc_best_score'))} | "
        f"{_pct(entry['unknown_rate_known'])} | {_pct(entry['unknown_rate_unknown'])} | "
        f"{entry['known_rows']} / {entry['unknown_rows']} | {_scale(entry)} |"
    )


def _scale(entry: dict) -> str:
    """The domain's chosen p-value scale and its class-held-out AUROCs (class / pooled)."""
    evidence = entry.get("scale_evidence")
    if not entry.get("scale"):
        return ""
    if not evidence:
        return entry["scale"]
    return f"{entry['scale']} ({evidence[0]:.3f} / {evidence[1]:.3f})"


def render(perf: Path = ROOT / "perf") -> str:
    """The table, from the stored results."""
    lines = [HEADER]
    for name in SOURCES:
        result = json.loads((perf / f"model-{name}.json").read_text())
        where = (
            f"{result['benchmark']} test rows (never seen: {', '.join(result['unknown_classes'])})"
        )
        for domain, entry in result["domains"].items():
            lines.append(_line(where, domain, entry))
        lines.append(_line(where, "**fused**", result["fused"]))
        held = result.get("held_out")
        if held:
            where = f"{name} real rows outside the repository (never seen: same)"
            for domain, entry in held["domains"].items():
                lines.append(_line(where, domain, entry))
            lines.append(_line(where, "**fused**", held["fused"]))
            for domain, entry in held["domains"].items():
                pre = ", ".join(result["pretrain_only_classes"])
                lines.append(_line(f"{name} outside, pre-training-only classes ({pre})", domain,
                                   entry["pretrain_only"]))  # fmt: skip
    return "\n".join(lines) + "\n"


def replaced(text: str, table: str) -> str:
    """``text`` with the table between the markers replaced by ``table``."""
    if START not in text or END not in text:
        raise SystemExit(f"clfusion: error: {PAGE}: no {START} ... {END} markers")
    head, rest = text.split(START, 1)
    return f"{head}{START}\n{table}{END}{rest.split(END, 1)[1]}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page differs")
    args = parser.parse_args()
    text = PAGE.read_text()
    new = replaced(text, render())
    if args.check:
        if new != text:
            print(f"clfusion: error: {PAGE} table differs from perf/; run tools/model_table.py")
            return 1
        return 0
    PAGE.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
