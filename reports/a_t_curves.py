"""a_t after each experience with its spread over seeds, the field's accuracy curve.

One figure per benchmark, one panel per domain (in stream order), one line per run: the mean
over seeds of ``a_t`` after the domain's j-th experience, shaded one sample standard deviation
(ddof=1, as results.json's ``std``) either side; one seed draws no band. The y axis starts
just below the lowest band, not at 0, so runs near 100 % stay apart.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.report.writer import by_benchmark, numbers, safe_name, save_figure


def curves(runs: list[dict], domain: str) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """``(label, experience 1..T, mean, std)`` over seeds of ``domain``'s a_t, per run that
    has the domain: what a panel plots (NaN where no seed has a value)."""
    out = []
    for run in runs:
        if domain not in run["a_t"] or not run["a_t"][domain]:
            continue
        per_seed = numbers(run["a_t"][domain])  # (seeds, T)
        with warnings.catch_warnings():  # an experience no seed scored: NaN, silently
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(per_seed, axis=0)
            std = (
                np.nanstd(per_seed, axis=0, ddof=1)
                if len(per_seed) > 1
                else np.zeros(per_seed.shape[1])
            )
        out.append((run["label"], np.arange(1, per_seed.shape[1] + 1), mean, np.nan_to_num(std)))
    return out


def _panel(ax, domain: str, lines: list, colours: list) -> float:
    """One domain's lines and bands; returns the lowest point drawn."""
    low = 100.0
    for (label, x, mean, std), colour in zip(lines, colours, strict=True):
        ax.plot(x, mean, marker="o", markersize=3.5, linewidth=1.6, color=colour, label=label)
        if std.any():
            ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
        if np.isfinite(mean).any():
            low = min(low, float(np.nanmin(mean - std)))
    ax.set_title(domain, fontsize=10)
    ax.set_xlabel(f"after experience of {domain}")
    ax.set_xticks(sorted({int(v) for _, x, _, _ in lines for v in x}))
    ax.grid(alpha=0.3)
    return low


@hookimpl
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    written = []
    for bench, group in by_benchmark(runs).items():
        domains = list(dict.fromkeys(d for r in group for d in r["domains"]))
        panels = [(d, curves(group, d)) for d in domains]
        panels = [(d, lines) for d, lines in panels if lines]
        if not panels:
            continue
        cmap = colormaps["tab10" if len(group) <= 10 else "tab20"]
        colour = {r["label"]: cmap(i % cmap.N) for i, r in enumerate(group)}
        fig = Figure(figsize=(1.0 + 4.4 * len(panels), 4.6))
        axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
        low = min(
            _panel(ax, d, lines, [colour[label] for label, *_ in lines])
            for ax, (d, lines) in zip(axes, panels, strict=True)
        )
        axes[0].set_ylim(max(0.0, np.floor(low / 5.0) * 5.0 - 5.0), 101.0)
        axes[0].set_ylabel("a_t (%)")
        handles, names = axes[0].get_legend_handles_labels()
        for ax in axes[1:]:  # a run missing from the first panel still gets a legend entry
            for h, n in zip(*ax.get_legend_handles_labels(), strict=True):
                if n not in names:
                    handles, names = [*handles, h], [*names, n]
        fig.legend(handles, names, loc="lower center", ncol=min(5, len(names)), fontsize=8,
                   bbox_to_anchor=(0.5, -0.02 - 0.045 * ((len(names) - 1) // 5)))  # fmt: skip
        seeds = sorted({s for r in group for s in r["seeds"]})
        fig.suptitle(f"{bench}: a_t after each experience, mean ± std over seeds {seeds}")
        fig.subplots_adjust(bottom=0.22, top=0.86, wspace=0.08)
        written.append(save_figure(fig, out / f"a_t-{safe_name(bench)}.png"))
    return written
