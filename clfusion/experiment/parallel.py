"""``bench --jobs N``: several strategies' runs at once, one process each, after one shared
preparation.

Why processes: each run is single-threaded by the thread policy (``--threads``), so on a
machine with spare cores the only way to use them without oversubscribing is to run more than
one strategy at a time. The workers are forked after preparation, so the decoded data, the
pre-trained extractors and the features are shared copy-on-write, never re-made or sent.
Each run is the same computation as in the serial loop (same seeds, same thread count), so
results are identical; only the order the runs finish in changes, and results are returned in
the order given. Runs start costliest first (``Strategy.relative_cost``), the classic
longest-processing-time rule, so that a long run does not start last.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

#: the runs the forked workers inherit (set only while a pool runs): a worker is sent an index
_TASKS: list[Callable[[], Any]] = []


def run_all(tasks: list[Callable[[], Any]], costs: list[float], jobs: int) -> list[Any]:
    """What each task returns, in the order given; ``jobs`` of them at a time."""
    if jobs <= 1 or len(tasks) <= 1:
        return [task() for task in tasks]
    _TASKS[:] = tasks
    fork = multiprocessing.get_context("fork")  # inherit the prepared data, copy-on-write
    try:
        with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=fork) as pool:
            futures = {i: pool.submit(_worker, i) for i in schedule(costs)}
            return [futures[i].result() for i in range(len(tasks))]
    finally:
        _TASKS.clear()


def schedule(costs: list[float]) -> list[int]:
    """The tasks' indices in the order they start: costliest first, ties in the order given."""
    return sorted(range(len(costs)), key=lambda i: -float(costs[i]))


def _worker(index: int) -> Any:
    """In a forked worker: one inherited task."""
    return _TASKS[index]()
