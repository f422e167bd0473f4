"""Confusion heat map of every run, one panel per domain, at the end of the stream.

From results.json's ``metrics.confusion`` (counts summed over seeds): row = true class,
column = predicted class, each row as percent of that class's test rows, so the diagonal is
the per-class accuracy. Only the classes a domain has test rows of, or predicts, are drawn;
a run without the metric (results.json of schema version 1) draws nothing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.report.writer import numbers, safe_name, save_figure

#: the most classes whose cells are labelled with their value
ANNOTATE_MAX = 12


def confusion_percent(run: dict, domain: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Class names, counts and row percentages of ``domain``'s confusion matrix, restricted
    to the classes it has test rows of or predicts (what the panel draws)."""
    counts = numbers(run["metrics"]["confusion"][domain])
    keep = np.flatnonzero((counts.sum(axis=1) > 0) | (counts.sum(axis=0) > 0))
    counts = counts[np.ix_(keep, keep)]
    rows = counts.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        percent = np.where(rows > 0, 100.0 * counts / np.maximum(rows, 1), np.nan)
    names = run.get("classes") or []
    labels = [names[c] if c < len(names) else str(c) for c in keep]
    return labels, counts, percent


def _panel(ax, labels: list[str], percent: np.ndarray, title: str):
    image = ax.imshow(np.ma.masked_invalid(percent), cmap="Blues", vmin=0, vmax=100)
    n = len(labels)
    if n <= ANNOTATE_MAX:
        for i in range(n):
            for j in range(n):
                if np.isfinite(percent[i, j]) and percent[i, j] >= 0.5:
                    colour = "white" if percent[i, j] > 60 else "black"
                    ax.text(j, i, f"{percent[i, j]:.0f}", ha="center", va="center", fontsize=7,
                            color=colour)  # fmt: skip
    ax.set_xticks(range(n))
    ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(n))
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_xlabel("predicted class")
    ax.set_title(title, fontsize=10)
    return image


@hookimpl
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    written = []
    for run in runs:
        confusion = (run.get("metrics") or {}).get("confusion") or {}
        domains = [d for d in run["domains"] if d in confusion]
        panels = [(d, *confusion_percent(run, d)) for d in domains]
        panels = [p for p in panels if len(p[1])]
        if not panels:
            continue
        size = max(4.0, 0.42 * max(len(p[1]) for p in panels) + 2.2)
        fig = Figure(figsize=(size * len(panels) + 1.0, size))
        same = all(p[1] == panels[0][1] for p in panels)  # then the first panel names the rows
        axes = fig.subplots(1, len(panels), squeeze=False, gridspec_kw={"wspace": 0.1 if same
                                                                        else 0.6})[0]  # fmt: skip
        for ax, (d, labels, counts, percent) in zip(axes, panels, strict=True):
            image = _panel(ax, labels, percent, f"{d} ({int(counts.sum())} test predictions)")
            if same and ax is not axes[0]:
                ax.set_yticklabels([])
        axes[0].set_ylabel("true class")
        fig.colorbar(image, ax=list(axes), fraction=0.03, pad=0.03, label="% of the true class")
        fig.suptitle(
            f"{run['label']} on {run['benchmark']}: confusion at the end of the stream, "
            f"seeds {run['seeds']} summed",
            fontsize=10,
        )
        written.append(save_figure(fig, out / f"confusion-{safe_name(run['label'])}.png"))
    return written
