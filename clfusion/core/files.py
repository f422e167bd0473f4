"""Writing files so that a crash never leaves half a file over a good one."""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path


def atomic_write(path: str | Path, data: str | bytes | Callable[[Path], object]) -> Path:
    """Write ``path`` through a temporary file beside it, flushed to disk, then renamed over.

    ``data`` is the content (``str`` is written as UTF-8) or a callback that writes a file at
    the path it is given (``fig.savefig``, ``safetensors.save_file``). Readers see the old file
    or the new one, never a mix; on an error the temporary file is removed and the old file
    stays. Parent folders are created. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # unique per writer, so two processes writing the same file never share a temporary one
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        if callable(data):
            data(tmp)
        else:
            tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(path.parent)
    return path


@contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if missing) for the duration, so that
    processes sharing a cache do one job once and the others wait for it, then reuse it.
    ``filelock`` (a dependency of torch already) rather than ``fcntl`` by hand: the same
    advisory lock on Linux, and a real one on Windows too."""
    from filelock import FileLock

    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(path):
        yield


def fsync_path(path: Path) -> None:
    """Flush a file, or a folder's entries (so a rename in it is durable), to disk; a no-op
    where it cannot be opened read-only (folders on Windows)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
