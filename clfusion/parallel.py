"""``bench --jobs N``: several strategies' runs at once, one process each, after one shared
preparation.

Why processes: each run is single-threaded by the thread policy (``--threads``), so on a
machine with spare cores the only way to use them without oversubscribing is to run more than
one strategy at a time. The workers are forked after preparation, so the decoded data, the
pre-trained extractors and the features are shared copy-on-write, never re-made or sent.
Each run is the same computation as in the serial loop (same seeds, same thread count), so
results are identical; only the order the runs finish in changes, and results are returned in
plan order. Runs start costliest first (``Strategy.relative_cost``), the classic
longest-processing-time rule, so that a long run does not start last.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

#: (label, strategy class, parameters, output folder) of one run
Run = tuple[str, type, dict[str, Any], Path]

#: what the forked workers inherit: the bench's shared context (set only while a pool runs)
_CONTEXT: tuple | None = None


def run_all(runs: list[Run], context: tuple, jobs: int) -> list[dict[str, Any]]:
    """The result of every run, in the order given; ``jobs`` of them at a time."""
    from clfusion.cli import bench_run

    if jobs <= 1 or len(runs) <= 1:
        return [bench_run(context, cls, params, folder) for _, cls, params, folder in runs]
    global _CONTEXT
    _CONTEXT = context
    order = schedule(runs)
    fork = multiprocessing.get_context("fork")  # inherit the prepared data, copy-on-write
    try:
        with ProcessPoolExecutor(max_workers=min(jobs, len(runs)), mp_context=fork) as pool:
            futures = {i: pool.submit(_worker, runs[i][1:]) for i in order}
            return [futures[i].result() for i in range(len(runs))]
    finally:
        _CONTEXT = None


def schedule(runs: list[Run]) -> list[int]:
    """The runs' indices in the order they start: costliest first, ties in plan order."""
    return sorted(range(len(runs)), key=lambda i: -float(runs[i][1].relative_cost))


def _worker(run: tuple[type, dict[str, Any], Path]) -> dict[str, Any]:
    """In a forked worker: one run on the inherited context."""
    from clfusion.cli import bench_run

    cls, params, folder = run
    return bench_run(_CONTEXT, cls, params, folder)
