"""The ILFR ablation bars (the paper's Figure "ILFR", left).

For the runs of ``clfusion bench --ablate-layers 1,2,...`` (``"ablation": {"param": "layers",
"value": k}`` in results.json): per experience of the stream (every domain, stream order), the
accuracy after the whole stream (last row of the accuracy matrix) with k layers minus that with
k = 1, paired seed by seed, drawn as bars of the mean with the standard deviation over seeds.
The legend gives each k's gain averaged over experiences (mean ± std over seeds), the number
the paper quotes. A strategy without a k = 1 run has no baseline and gets no figure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.report.writer import experience_labels, matrices, safe_name, save_figure, structure


def gains(run: dict, base: dict) -> np.ndarray:
    """``(shared seeds, experiences)``: last-row accuracy of ``run`` minus ``base``'s."""
    base_last = {r["seed"]: matrices({"per_seed": [r]})[0, -1] for r in base["per_seed"]}
    rows = [
        matrices({"per_seed": [r]})[0, -1] - base_last[r["seed"]]
        for r in run["per_seed"]
        if r["seed"] in base_last
    ]
    return np.array(rows)


@hookimpl
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    groups: dict[tuple, dict[int, dict]] = {}
    for run in runs:
        ab = run.get("ablation") or {}
        if ab.get("param") == "layers":
            key = (run["strategy"], run["benchmark"], structure(run))
            groups.setdefault(key, {})[int(ab["value"])] = run
    written = []
    for (strategy, bench, _), by_k in groups.items():
        if 1 not in by_k or len(by_k) < 2:
            continue
        base = by_k[1]
        ks = sorted(k for k in by_k if k != 1)
        labels = experience_labels(base)
        x = np.arange(len(labels))
        width = 0.8 / len(ks)
        fig = Figure(figsize=(max(7.0, 0.7 * len(labels) + 2), 4.6))
        ax = fig.add_subplot(1, 1, 1)
        for i, k in enumerate(ks):
            g = gains(by_k[k], base)
            if g.size == 0:
                continue
            mean = g.mean(axis=0)
            std = g.std(axis=0, ddof=1) if g.shape[0] > 1 else np.zeros_like(mean)
            overall = g.mean(axis=1)
            o_std = overall.std(ddof=1) if overall.size > 1 else 0.0
            ax.bar(
                x + (i - (len(ks) - 1) / 2) * width,
                mean,
                width,
                yerr=std,
                capsize=3,
                label=f"k={k} vs k=1: {overall.mean():+.2f} ± {o_std:.2f} on average",
            )
        ax.axhline(0, color="black", linewidth=0.8)
        edge = 0
        for _, count in structure(base)[:-1]:
            edge += count
            ax.axvline(edge - 0.5, color="grey", linestyle=":", linewidth=1)
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=45, ha="right", fontsize=8)
        ax.set_ylabel("accuracy gain after the whole stream (points)")
        seeds = sorted(set(base["seeds"]))
        ax.set_title(
            f"{strategy} on {bench}: intra-layer features (k layers) vs the last layer only,\n"
            f"mean ± std over seeds {seeds}",
            fontsize=10,
        )
        ax.legend(fontsize=8)
        name = f"ilfr-{safe_name(strategy)}-{safe_name(bench)}.png"
        written.append(save_figure(fig, out / name))
    return written
