"""``clfusion report RUN_DIR``: figures and a markdown table from saved ``results.json`` files.

The report reads results only; it never re-runs anything, so a figure shows exactly what a
run measured. Figures are plugins (hook ``clfusion_report_figures``, entry-point group
``clfusion.reports``): the report loads every ``results.json`` below the folder, hands the
list to each figure plugin and writes ``report.md`` with the comparison table, the ablation
summaries and links to the figures. Helpers for figure plugins live here too.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import registry
from clfusion.core.errors import DataError, UsageError
from clfusion.core.files import atomic_write
from clfusion.core.formatting import mean_std
from clfusion.experiment import comparison

#: fields a results.json must have for the report to read it
REQUIRED = ("strategy", "benchmark", "domains", "seeds", "A_D", "A_T", "a_t", "per_seed")
#: the most runs of one benchmark a radar is drawn for: with more, its polygons hide one
#: another, and a bar chart with error bars takes its place (``reports/bars.py``)
RADAR_MAX_RUNS = 5


# -- helpers for figure plugins -------------------------------------------------------------
def save_figure(fig: Any, path: Path, dpi: int = 120) -> Path:
    """Write a matplotlib ``Figure`` as PNG through a temporary file (never half a PNG over
    a good one). Build figures with ``matplotlib.figure.Figure`` (Agg canvas, no pyplot
    state), so drawing works without a display and in threads."""
    return atomic_write(
        path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    )


def safe_name(text: str) -> str:
    """``text`` made safe as part of a file name."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "run"


def experience_labels(run: dict[str, Any]) -> list[str]:
    """``"<domain> e<j>"`` for every experience of the run, in stream order."""
    plan = run["per_seed"][0].get("plan") or []
    if plan:
        return [f"{e['domain']} e{e['domain_index'] + 1}" for e in plan]
    return [f"{d} e{j + 1}" for d in run["domains"] for j in range(len(run["a_t"][d][0]))]


def matrices(run: dict[str, Any]) -> np.ndarray:
    """Accuracy matrices of every seed, ``(seeds, T, T)``, NaN above the diagonal."""
    return np.array(
        [
            [[np.nan if v is None else float(v) for v in row] for row in r["matrix"]]
            for r in run["per_seed"]
        ],
        dtype=float,
    )


def by_benchmark(runs: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """The runs of each benchmark, benchmarks in the order they first appear."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        groups.setdefault(run["benchmark"], []).append(run)
    return groups


def numbers(values: Any) -> np.ndarray:
    """A results.json list (of lists) of numbers as floats, ``null`` as NaN."""
    if isinstance(values, list):
        return np.array([numbers(v) for v in values], dtype=float)
    return np.array(np.nan if values is None else float(values))


def structure(run: dict[str, Any]) -> tuple[tuple[str, int], ...]:
    """(domain, number of experiences) in stream order: runs with the same structure can be
    drawn on the same axes."""
    return tuple((d, len(run["a_t"][d][0])) for d in run["domains"])


# -- loading --------------------------------------------------------------------------------
def _load(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a readable results file ({exc})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a clfusion results file (not a JSON object)")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise DataError(f"{path}: not a clfusion results file (no {missing[0]!r})")
    if not data["per_seed"] or any("matrix" not in r for r in data["per_seed"]):
        raise DataError(f"{path}: results file without per-seed accuracy matrices")
    return data


def find_runs(root: Path) -> list[dict[str, Any]]:
    """Every ``results.json`` below ``root`` (recursively, in path order), each with
    ``label`` and ``source`` added (see the hook's docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise UsageError(f"no such folder: {root}")
    paths = sorted(root.rglob("results.json"))
    if not paths:
        raise DataError(f"{root}: no results.json below this folder")
    runs = [_load(p) for p in paths]
    bases = []
    for run in runs:
        ab = run.get("ablation")
        bases.append(run["strategy"] + (f"-k{ab['value']}" if ab else ""))
    for run, base, path in zip(runs, bases, paths, strict=True):
        rel = path.parent.relative_to(root).as_posix()
        run["label"] = base if bases.count(base) == 1 or rel == "." else rel
        run["source"] = str(path)
    return runs


# -- the report -----------------------------------------------------------------------------
def _ablation_sections(runs: list[dict[str, Any]]) -> list[str]:
    """Per ablated strategy: each value's A_T and A_D, and its change in final accuracy per
    experience over the smallest value (last row of the accuracy matrix), mean ± std over
    seeds."""
    groups: dict[tuple, list[dict]] = {}
    for run in runs:
        ab = run.get("ablation")
        if ab:
            key = (run["strategy"], run["benchmark"], ab["param"], structure(run))
            groups.setdefault(key, []).append(run)
    lines: list[str] = []
    for (strategy, bench, param, _), group in groups.items():
        group = sorted(group, key=lambda r: r["ablation"]["value"])
        base = group[0]
        base_last = {r["seed"]: matrices({"per_seed": [r]})[0, -1] for r in base["per_seed"]}
        lines += [
            f"### {strategy} on {bench}: ablation of `{param}`",
            "",
            f"gain = final accuracy per experience minus that of {param}="
            f"{base['ablation']['value']}, averaged over experiences, mean ± std over the "
            "seeds both runs share",
            "",
            "| "
            + " | ".join(
                [param] + [f"A_T {d}" for d in base["domains"]] + ["A_D", "gain over base"]
            )
            + " |",
            "|" + "---|" * (len(base["domains"]) + 3),
        ]
        for run in group:
            gains = [
                float(np.nanmean(matrices({"per_seed": [r]})[0, -1] - base_last[r["seed"]]))
                for r in run["per_seed"]
                if r["seed"] in base_last
            ]
            gain = mean_std(
                {"mean": float(np.mean(gains)), "std": float(np.std(gains, ddof=1))}
                if len(gains) > 1
                else ({"mean": gains[0], "std": 0.0} if gains else None)
            )
            cells = [str(run["ablation"]["value"])]
            cells += [mean_std(run["A_T"][d]) for d in run["domains"]]
            cells += [mean_std(run["A_D"]), gain]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _draw_figures(runs: list[dict[str, Any]], out: Path) -> tuple[list[Path], list[str]]:
    """Every figure plugin's PNGs, and one line per plugin that failed: a broken plugin must
    not cost the user the other figures and the report."""
    caller = registry.get_plugin_manager().hook.clfusion_report_figures
    figures: list[Path] = []
    failures: list[str] = []
    given = {"runs": runs, "out": out}
    for impl in caller.get_hookimpls():  # in registration order
        if impl.hookwrapper or impl.wrapper:
            continue
        origin = registry.info(impl.plugin_name)
        try:
            # as pluggy calls it: an implementation may take fewer arguments than the spec
            answer = impl.function(*[given[name] for name in impl.argnames])
            paths = [Path(p) for p in answer or []]
        except OSError:  # the disk (full, read-only), not the plugin: every figure would fail
            raise
        except Exception as exc:  # a third party's bug: name it, keep going
            reason = " ".join(str(exc).split())
            failures.append(
                f"figure plugin {origin.name} failed: {type(exc).__name__}"
                + (f": {reason}" if reason else "")
            )
            continue
        figures += paths
    return figures, failures


def write_report(root: Path, out: Path | None = None) -> tuple[list[Path], list[str]]:
    """Draw every plugin's figures and write ``report.md`` and ``comparison.csv`` (every run,
    numbers only); return the paths written and one
    line per figure plugin that failed (the report is written all the same)."""
    runs = find_runs(Path(root))
    out = Path(out) if out is not None else Path(root)
    out.mkdir(parents=True, exist_ok=True)
    figures, failures = _draw_figures(runs, out)
    lines = [f"# clfusion report: {Path(root)}", ""]
    benches = list(dict.fromkeys(r["benchmark"] for r in runs))
    for bench in benches:
        group = [r for r in runs if r["benchmark"] == bench]
        seeds = sorted({s for r in group for s in r["seeds"]})
        lines += [
            f"## {bench}",
            "",
            f"{len(group)} runs, seeds {seeds}; mean ± std over seeds, accuracy in percent",
            "",
            comparison.markdown(group, [r["label"] for r in group]),
        ]
    ablation = _ablation_sections(runs)
    if ablation:
        lines += ["## Ablations", "", *ablation]
    lines += ["## Figures", ""]
    if figures:
        for fig in figures:
            try:
                rel = fig.resolve().relative_to(out.resolve()).as_posix()
            except ValueError:  # a plugin wrote outside the report folder
                rel = fig.resolve().as_posix()
            lines += [f"![{fig.stem}]({rel})", ""]
    elif not failures:
        lines += ["(no figure plugin had data to draw)", ""]
    lines += [f"- {failure}" for failure in failures] + ([""] if failures else [])
    lines += ["## Sources", ""] + [f"- `{r['label']}`: {r['source']}" for r in runs]
    md = out / "report.md"
    atomic_write(md, "\n".join(lines) + "\n")
    table = out / "comparison.csv"
    atomic_write(table, comparison.csv_text(runs, [r["label"] for r in runs]))
    return [*figures, md, table], failures
