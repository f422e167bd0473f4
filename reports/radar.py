"""Radar (spider) plot of per-experience accuracy for every run, as the paper's figure.

One figure per benchmark, two panels:

* left, the paper's: one axis per experience position j (e1, e2, ...), value = ``a_t`` after
  the j-th experience averaged over the domains (and over seeds);
* right: one axis per experience of the stream (``vision e1`` ... ``audio e5``), value =
  ``a_t`` averaged over seeds, which shows how each domain contributes.

Runs whose domains or numbers of experiences differ from the benchmark's first run cannot
share the axes and are left out of that figure. A one-domain benchmark gets the left panel
only (the right would repeat it), and a panel with fewer than three axes is not drawn (two
points make no polygon). A benchmark with more runs than
:data:`~clfusion.report.writer.RADAR_MAX_RUNS` gets no radar: its polygons would hide one
another, and ``bars`` draws A_D and A_T with error bars instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.report.writer import RADAR_MAX_RUNS, safe_name, save_figure, structure


def per_position_over_domains(run: dict) -> np.ndarray:
    """Per experience position, the seed-mean ``a_t`` averaged over the domains that have
    that many experiences."""
    n = max(len(run["a_t"][d][0]) for d in run["domains"])
    out = []
    for j in range(n):
        vals = [
            float(np.mean([seed[j] for seed in run["a_t"][d]]))
            for d in run["domains"]
            if len(run["a_t"][d][0]) > j
        ]
        out.append(float(np.mean(vals)))
    return np.array(out)


def per_experience(run: dict) -> tuple[list[str], np.ndarray]:
    """Axis labels and seed-mean ``a_t`` of every experience, in stream order."""
    labels, values = [], []
    for d in run["domains"]:
        per_seed = np.array(run["a_t"][d], dtype=float)
        for j, v in enumerate(per_seed.mean(axis=0)):
            labels.append(f"{d} e{j + 1}")
            values.append(v)
    return labels, np.array(values)


def _panel(ax, labels: list[str], series: list[tuple[str, np.ndarray]], title: str) -> None:
    n = len(labels)
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    closed = np.concatenate([angles, angles[:1]])
    for name, values in series:
        ring = np.concatenate([values, values[:1]])
        (line,) = ax.plot(closed, ring, linewidth=1.6, marker="o", markersize=3, label=name)
        ax.fill(closed, ring, alpha=0.06, color=line.get_color())
    ax.set_xticks(angles)
    ax.set_xticklabels(labels, fontsize=8)
    ax.tick_params(axis="x", pad=10)
    ax.set_rlabel_position(180.0 / n)  # radial labels between the first two axes
    ax.set_ylim(0, 100)
    ax.set_yticks([20, 40, 60, 80, 100])
    ax.set_yticklabels(["20", "40", "60", "80", "100"], fontsize=7, color="grey")
    ax.set_title(title, fontsize=10, pad=18)


@hookimpl
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    written = []
    for bench in dict.fromkeys(r["benchmark"] for r in runs):
        group = [r for r in runs if r["benchmark"] == bench]
        if len(group) > RADAR_MAX_RUNS:  # reports/bars.py draws these
            continue
        usable = [r for r in group if structure(r) == structure(group[0])]
        n_pos = max(n for _, n in structure(usable[0]))
        panels = [
            (
                [f"e{j + 1}" for j in range(n_pos)],
                [(r["label"], per_position_over_domains(r)) for r in usable],
                "a_t per experience, mean over domains (as the paper)",
            )
        ]
        if len(usable[0]["domains"]) > 1:  # with one domain the second panel is the first
            panels.append(
                (
                    per_experience(usable[0])[0],
                    [(r["label"], per_experience(r)[1]) for r in usable],
                    "a_t per experience of the stream",
                )
            )
        panels = [p for p in panels if len(p[0]) >= 3]  # fewer axes make no polygon
        if not panels:
            continue
        fig = Figure(figsize=(6.5 * len(panels), 6.2))
        for i, (labels, series, title) in enumerate(panels):
            ax = fig.add_subplot(1, len(panels), i + 1, projection="polar")
            _panel(ax, labels, series, title)
        seeds = sorted({s for r in usable for s in r["seeds"]})
        handles, names = fig.axes[0].get_legend_handles_labels()
        fig.legend(handles, names, loc="lower center", ncol=min(6, len(names)), fontsize=9)
        fig.suptitle(f"{bench}: accuracy after each experience (%), mean over seeds {seeds}")
        fig.subplots_adjust(bottom=0.16, top=0.84, wspace=0.35)
        written.append(save_figure(fig, out / f"radar-{safe_name(bench)}.png"))
    return written
