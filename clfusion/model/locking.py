"""An exclusive lock on a model bundle, so that two processes that update one bundle
(``learn``, ``merge``, ``ros learn``) never lose an update: the second waits until the first
has written its bundle, then reads that one and adds to it.

The lock is a file beside the bundle (``.NAME.lock``), not inside it: the bundle folder is
swapped whole when it is written (:class:`clfusion.core.bundle.BundleWriter`), which would
take a lock file inside with it. ``filelock`` (as :func:`clfusion.core.files.file_lock`) holds
the OS lock; the holder's pid is written to ``.NAME.lock.pid`` so the waiter can say who holds
it (the lock file itself is truncated by every process that tries it)."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from clfusion.core.errors import UsageError
from clfusion.core.files import naming, process_alive


def lock_path(bundle: str | Path) -> Path:
    """The lock file of ``bundle``: beside it, hidden."""
    bundle = Path(bundle).absolute()
    return bundle.with_name(f".{bundle.name}.lock")


def holder(bundle: str | Path) -> str:
    """Who holds the lock, as the message says it: ``pid N`` or ``another process``. A pid
    file whose process is gone (a holder killed with SIGKILL cannot remove its own; the OS
    released its lock) names no one: the next holder replaces it."""
    try:
        pid = lock_path(bundle).with_suffix(".lock.pid").read_text().strip()
    except OSError:
        pid = ""
    live = pid.isdigit() and process_alive(int(pid))
    return f"pid {pid}" if live else "another process"


@contextmanager
def bundle_lock(bundle: str | Path, *, wait: bool = True) -> Iterator[None]:
    """Hold ``bundle``'s exclusive lock for the block. Where another process holds it: with
    ``wait`` say so on stderr once and wait; without, a one-line ``UsageError``."""
    from filelock import FileLock, Timeout

    path = lock_path(bundle)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(path)
    try:
        with naming(path):
            lock.acquire(timeout=0)
    except Timeout:
        if not wait:
            raise UsageError(
                f"{bundle} is locked by {holder(bundle)} (learn, merge or ros learn is "
                "writing it); try again later, or leave out --no-wait to wait"
            ) from None
        print(
            f"clfusion: waiting for the lock on {bundle} held by {holder(bundle)}",
            file=sys.stderr,
            flush=True,
        )
        lock.acquire()
    pid_file = path.with_suffix(".lock.pid")
    try:
        with naming(pid_file):
            pid_file.write_text(f"{os.getpid()}\n")
        yield
    finally:
        pid_file.unlink(missing_ok=True)  # before the release: the next holder writes its own
        lock.release()
