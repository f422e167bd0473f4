"""The noise-robustness figure (the paper's Figure, right): one noisy sensor, then fusion.

For a run made with ``clfusion bench --noise DOMAIN=SIGMA`` and its clean twin (same strategy,
benchmark, domains and experiences, without noise), the figure shows, per experience of the
noisy domain, its accuracy ``a_t`` with noise (solid orange) and without (dashed orange), and
the fused accuracy ``fused_a_t`` of the noisy run (solid black): over the experiences of the
domain learned right after the noisy one, or, when the noisy domain is the last, over its own
experiences (fused with the domains before it). Experience ``j`` of every domain holds the same
classes (the stream uses one class order for all domains), so the three lines share an x axis.
Lines are means over seeds, shaded +- one standard deviation when there are several seeds.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core.files import atomic_write
from clfusion.core.hookspecs import hookimpl

NOISY_COLOUR = "tab:orange"
FUSED_COLOUR = "black"


def _twin_key(run: dict) -> tuple[Any, ...]:
    """What a noisy run and its clean twin must share to be compared."""
    a_t = run.get("a_t") or {}
    lengths = tuple(len(seeds[0]) if seeds else 0 for seeds in a_t.values())
    return (run.get("strategy"), run.get("benchmark"), tuple(run.get("domains") or ()), lengths)


def _usable(run: Any) -> bool:
    return isinstance(run, dict) and isinstance(run.get("a_t"), dict) and bool(run.get("domains"))


def noise_pairs(runs: list[dict]) -> list[tuple[dict, dict]]:
    """``(noisy, clean)`` pairs: every run with ``noise`` set whose noisy domain it measured,
    matched with the first clean run of the same strategy, benchmark, domains and experience
    counts (runs from before the ``noise`` key count as clean)."""
    clean: dict[tuple[Any, ...], dict] = {}
    for run in runs:
        if _usable(run) and not run.get("noise"):
            clean.setdefault(_twin_key(run), run)
    pairs = []
    for run in runs:
        noise = run.get("noise") if _usable(run) else None
        if not isinstance(noise, dict) or noise.get("domain") not in run["a_t"]:
            continue
        twin = clean.get(_twin_key(run))
        if twin is not None:
            pairs.append((run, twin))
    return pairs


def _fused_line(run: dict, noisy: str) -> tuple[str, list[list[float]]] | None:
    """The fused a_t to draw: of the domain after ``noisy``, else of ``noisy`` itself."""
    fused = run.get("fused_a_t") or {}
    domains = list(run["domains"])
    after = domains[domains.index(noisy) + 1 :]
    for name in [*after[:1], noisy]:
        if fused.get(name):
            return name, fused[name]
    return None


def _mean_std(per_seed: list[list[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arr = np.array(per_seed, dtype=float)  # seeds x experiences (NaN where undefined)
    x = np.arange(1, arr.shape[1] + 1)
    mean = np.nanmean(arr, axis=0)
    std = np.nanstd(arr, axis=0, ddof=1) if arr.shape[0] > 1 else np.zeros_like(mean)
    return x, mean, np.nan_to_num(std)


def _plot(ax: Any, per_seed: list[list[float]], label: str, **style: Any) -> float:
    """One mean line with its +- std band (clipped to the 0-100 an accuracy can take);
    returns the lowest value drawn, for the axis limits."""
    x, mean, std = _mean_std(per_seed)
    ax.plot(x, mean, label=label, **style)
    low, high = np.clip(mean - std, 0, 100), np.clip(mean + std, 0, 100)
    if len(per_seed) > 1:
        ax.fill_between(x, low, high, color=style.get("color"), alpha=0.15, lw=0)
    return float(np.nanmin(low))


def draw(noisy: dict, clean: dict, path: Path) -> Path:
    """Draw one noisy/clean pair into ``path`` (PNG), written to a temporary file first."""
    from matplotlib.figure import Figure

    noise = noisy["noise"]
    domain = noise["domain"]
    sigma = float(noise["sigma"])
    fig = Figure(figsize=(6.4, 4.2), dpi=120, layout="constrained")
    ax = fig.subplots()
    # distinct markers, the clean one hollow, so lines that coincide stay visible
    lows = [
        _plot(
            ax,
            noisy["a_t"][domain],
            f"{domain}, noise sigma={sigma:g}",
            color=NOISY_COLOUR,
            linestyle="-",
            marker="o",
        ),
        _plot(
            ax,
            clean["a_t"][domain],
            f"{domain}, no noise",
            color=NOISY_COLOUR,
            linestyle="--",
            marker="s",
            markersize=9,
            markerfacecolor="none",
        ),
    ]
    fused = _fused_line(noisy, domain)
    if fused is not None:
        name, per_seed = fused
        learned = list(noisy["domains"])[: list(noisy["domains"]).index(name) + 1]
        lows.append(
            _plot(
                ax,
                per_seed,
                f"fused {' + '.join(learned)} while learning {name} (noisy {domain})",
                color=FUSED_COLOUR,
                linestyle="-",
                marker="^",
                markersize=5,
            )
        )
    ax.set_ylim(max(0.0, min(lows) - 5.0), 101.0)
    seeds = len(noisy["a_t"][domain])
    ax.set_title(
        f"{noisy['strategy']} on {noisy['benchmark']}: Gaussian noise on {domain}"
        f"\n(sigma={sigma:g} of the prepared input; mean of {seeds} seed{'s' * (seeds > 1)})",
        fontsize=10,
    )
    ax.set_xlabel("experience (within the domain)")
    ax.set_ylabel("accuracy (%)")
    ax.set_xticks(range(1, len(noisy["a_t"][domain][0]) + 1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))


def _slug(text: Any) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", str(text)).strip("-") or "run"


@hookimpl
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    """One PNG per noisy run that has a clean twin: ``noise-BENCH-STRATEGY-DOMAIN-SIGMA.png``."""
    written: list[Path] = []
    for noisy, clean in noise_pairs(runs):
        noise = noisy["noise"]
        stem = "-".join(
            _slug(v)
            for v in (
                "noise",
                noisy["benchmark"],
                noisy["strategy"],
                noise["domain"],
                f"{noise['sigma']:g}",
            )
        )
        path = Path(out) / f"{stem}.png"
        k = 2
        while path in written:  # two noisy runs of one kind (e.g. other seeds): keep both
            path = Path(out) / f"{stem}-{k}.png"
            k += 1
        written.append(draw(noisy, clean, path))
    return written
