"""Heat map of the accuracy matrix of every run (mean over seeds).

Cell (i, j) is the accuracy on experience j's test samples after learning experience i, so a
row is a moment of the stream and a column's fading colour is forgetting. Seeds order the
classes differently, but position (i, j) means the same thing in every seed, so the mean over
seeds is taken cell by cell. Lines separate the domains.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.report.writer import experience_labels, matrices, safe_name, save_figure, structure


@hookimpl
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    written = []
    for run in runs:
        mats = matrices(run)
        if mats.ndim != 3 or mats.shape[1] == 0:
            continue
        # mean over seeds of the defined cells (NaN above the diagonal stays NaN, silently)
        count = np.isfinite(mats).sum(axis=0)
        total = np.where(np.isfinite(mats), mats, 0.0).sum(axis=0)
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        labels = experience_labels(run)
        n = mean.shape[0]
        size = max(5.0, 0.55 * n + 2.5)
        fig = Figure(figsize=(size + 1.2, size))
        ax = fig.add_subplot(1, 1, 1)
        image = ax.imshow(np.ma.masked_invalid(mean), cmap="viridis", vmin=0, vmax=100)
        for i in range(n):
            for j in range(n):
                if np.isfinite(mean[i, j]):
                    colour = "black" if mean[i, j] > 60 else "white"
                    ax.text(
                        j,
                        i,
                        f"{mean[i, j]:.0f}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color=colour,
                    )
        edge = 0
        for _, count in structure(run)[:-1]:
            edge += count
            ax.axhline(edge - 0.5, color="white", linewidth=1.5)
            ax.axvline(edge - 0.5, color="white", linewidth=1.5)
        ax.set_xticks(range(n))
        ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=8)
        ax.set_yticks(range(n))
        ax.set_yticklabels(labels, fontsize=8)
        ax.set_xlabel("evaluated on the test samples of experience")
        ax.set_ylabel("after learning experience")
        ax.set_title(
            f"{run['label']} on {run['benchmark']}: accuracy matrix (%),\n"
            f"mean over seeds {run['seeds']}",
            fontsize=10,
        )
        fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04, label="accuracy (%)")
        written.append(save_figure(fig, out / f"matrix-{safe_name(run['label'])}.png"))
    return written
