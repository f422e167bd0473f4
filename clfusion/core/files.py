"""Writing files so that a crash never leaves half a file over a good one."""

from __future__ import annotations

import os
import re
import secrets
import shutil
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
    sweep_litter(path)
    # unique per writer, so two processes writing the same file never share a temporary one
    tmp = temporary_sibling(path, ".tmp")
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


def temporary_sibling(path: Path, suffix: str = "") -> Path:
    """``.NAME.<pid>.<hex><suffix>`` beside ``path``: unique per writer, and naming the
    process, so a later writer can tell a dead one's leftover (:func:`sweep_litter`)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{suffix}")


def sweep_litter(path: Path) -> list[Path]:
    """Remove the temporary files and folders (:func:`temporary_sibling`) that a killed
    writer left beside ``path``: only those whose process is gone. Returns what went."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.(\d+)\.[0-9a-f]{{8}}(\.tmp)?")
    removed = []
    try:
        siblings = list(os.scandir(path.parent))
    except OSError:
        return removed
    for entry in siblings:
        found = pattern.fullmatch(entry.name)
        if found is None or _alive(int(found.group(1))):
            continue
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(entry.path, ignore_errors=True)
        else:
            Path(entry.path).unlink(missing_ok=True)
        removed.append(Path(entry.path))
    return removed


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs here (unknown counts as alive: nothing is removed)."""
    if pid == os.getpid():
        return True
    if os.name != "posix":  # os.kill(pid, 0) would terminate it on Windows
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True
    return True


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
