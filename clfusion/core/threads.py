"""How many threads torch and the BLAS libraries may use, set once when a command starts.

Why one by default: clfusion's work is many small products (a batch of 32 rows, a class's
``d x d`` matrix), too small for several threads to pay for their start, and torch's and
OpenBLAS's default of one thread per core oversubscribes the CPU as soon as anything else runs
on the machine (another job, or ``tune --workers K``): spinning BLAS threads then wait on each
other. Measured with another process on a 2-core machine, ``clfusion bench --strategy exfecam``
from a cold cache took 4 min 32 s with the default threads and 34 s with one thread (per-sample
latency 146 ms against 1.5 ms); measured again with this option, cold cache, 2 shared cores:
``--threads 1`` 22.7 s, ``--threads 2`` 67.0 s. ``--threads N`` asks for more where the
machine is free.

The thread count is part of a run's record (``results.json``'s ``threads``) and of the
extractor cache key: floating-point sums are split differently across threads, so pre-training
gives different weights, and so features, with another count, and so other accuracies.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

#: ``--threads`` when it is not given, and :class:`~clfusion.Experiment`'s ``threads`` (see the
#: module docstring): one default for both, so a notebook's run and ``clfusion bench``'s
#: pre-train the same extractor (the count keys the cache) and give the same numbers
DEFAULT_THREADS = 1


def limit_threads(threads: int | None) -> None:
    """Cap torch's intra-op threads and every BLAS/OpenMP pool at ``threads`` (``None``: leave
    the libraries' defaults)."""
    if threads is None:
        return
    import torch
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads)
    torch.set_num_threads(threads)


@contextmanager
def threads_limited(threads: int | None) -> Iterator[None]:
    """:func:`limit_threads` for the body only: the caller's torch and BLAS thread counts are
    put back after it (an :class:`~clfusion.Experiment` in a notebook must not change the
    notebook's). ``None`` leaves them as they are."""
    if threads is None:
        yield
        return
    import torch
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    with threadpool_limits(threads):
        torch.set_num_threads(threads)
        try:
            yield
        finally:
            torch.set_num_threads(before)


def per_worker(threads: int, workers: int) -> int:
    """Threads of each of ``workers`` processes sharing ``threads`` in all (at least one)."""
    return max(1, threads // max(1, workers))
