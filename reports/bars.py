"""A_D and A_T with error bars, in place of the radar when a benchmark has more runs than a
radar can show (:data:`clfusion.report.writer.RADAR_MAX_RUNS`).

One figure per such benchmark: left, A_D ± std over seeds per run, best first; right, A_T ±
std of every domain, grouped per run in the same order. Error bars are results.json's sample
standard deviations (ddof=1; 0 for one seed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.report.writer import RADAR_MAX_RUNS, by_benchmark, safe_name, save_figure


def _ms(value: dict | None) -> tuple[float, float]:
    if not value or value.get("mean") is None:
        return np.nan, 0.0
    return float(value["mean"]), float(value.get("std") or 0.0)


def bar_data(group: list[dict]) -> dict:
    """What the figure plots, from the runs' results: ``labels`` (best A_D first), ``A_D``
    and ``A_D_std`` per run, ``domains`` and ``A_T``/``A_T_std`` (runs x domains, NaN where a
    run lacks the domain)."""
    order = sorted(range(len(group)), key=lambda i: -np.nan_to_num(_ms(group[i]["A_D"])[0], nan=-1))
    runs = [group[i] for i in order]
    domains = list(dict.fromkeys(d for r in runs for d in r["domains"]))
    at = np.array([[_ms(r["A_T"].get(d)) for d in domains] for r in runs], dtype=float)
    return {
        "labels": [r["label"] for r in runs],
        "A_D": np.array([_ms(r["A_D"])[0] for r in runs]),
        "A_D_std": np.array([_ms(r["A_D"])[1] for r in runs]),
        "domains": domains,
        "A_T": at[..., 0].reshape(len(runs), len(domains)),
        "A_T_std": at[..., 1].reshape(len(runs), len(domains)),
    }


def _draw(fig, data: dict) -> None:
    n, y = len(data["labels"]), np.arange(len(data["labels"]))
    left, right = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": [1, 1.4]})
    left.barh(y, data["A_D"], xerr=data["A_D_std"], color="tab:blue", capsize=3)
    for i, (m, s) in enumerate(zip(data["A_D"], data["A_D_std"], strict=True)):
        if np.isfinite(m):
            left.text(min(m + s, 100) + 1, i, f"{m:.1f} ± {s:.1f}", va="center", fontsize=7)
    left.set_yticks(y, data["labels"], fontsize=8)
    left.invert_yaxis()
    left.set_xlim(0, 120)
    left.set_xticks([0, 20, 40, 60, 80, 100])
    left.set_xlabel("A_D (%)")
    left.set_title("A_D, mean ± std over seeds", fontsize=10)
    k = max(1, len(data["domains"]))
    height = 0.8 / k
    for j, d in enumerate(data["domains"]):
        right.barh(y - 0.4 + height * (j + 0.5), data["A_T"][:, j], height,
                   xerr=data["A_T_std"][:, j], capsize=2, label=d)  # fmt: skip
    right.set_xlim(0, 100)
    right.set_xlabel("A_T (%)")
    right.set_title("A_T per domain, mean ± std over seeds", fontsize=10)
    right.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="domain")
    for ax in (left, right):
        ax.grid(axis="x", alpha=0.3)
    fig.set_size_inches(10, 1.2 + 0.38 * n * max(1, k / 2))


@hookimpl
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    written = []
    for bench, group in by_benchmark(runs).items():
        if len(group) <= RADAR_MAX_RUNS:  # the radar shows them
            continue
        fig = Figure()
        _draw(fig, bar_data(group))
        seeds = sorted({s for r in group for s in r["seeds"]})
        fig.suptitle(f"{bench}: {len(group)} runs, seeds {seeds}", fontsize=11)
        written.append(save_figure(fig, out / f"bars-{safe_name(bench)}.png"))
    return written
