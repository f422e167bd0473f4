"""Writing files so that a crash never leaves half a file over a good one."""

from __future__ import annotations

import ctypes
import errno
import os
import re
import secrets
import shutil
import stat
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

Content = str | bytes | Callable[[Path], object]


def atomic_write(path: str | Path, data: Content) -> Path:
    """Write ``path`` through a temporary file beside it, flushed to disk, then renamed over.

    ``data`` is the content (``str`` is written as UTF-8) or a callback that writes a file at
    the path it is given (``fig.savefig``, ``safetensors.save_file``). Readers see the old file
    or the new one, never a mix; on an error the temporary file is removed and the old file
    stays. Parent folders are created. Returns ``path``.

    Only a regular file (or a missing one) is ever replaced: ``-`` is standard output, and a
    character device or a FIFO that is there already (``/dev/null``, a pipe) is written into
    as it is, never renamed over (as root, a rename would put a regular file in place of the
    system's ``/dev/null``). A folder, a socket or a block device is refused
    (:func:`write_into`).
    """
    if str(path) == "-":
        return write_into(Path("-"), data)
    path = Path(path)
    if not regular_or_missing(path):
        return write_into(path, data)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_litter(path)
    # unique per writer, so two processes writing the same file never share a temporary one
    tmp = temporary_sibling(path, ".tmp")
    try:
        if callable(data):
            run_writer(data, tmp, path)
        else:
            tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        discard(tmp)  # its own error (a read-only folder) never hides the real one
        raise named(exc, path, tmp) from None
    except BaseException:
        discard(tmp)
        raise
    fsync_path(path.parent)
    return path


def regular_or_missing(path: Path) -> bool:
    """Whether ``path`` (links followed) is a regular file or names nothing: what a rename
    may replace."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except FileNotFoundError:
        return True
    except OSError:  # a dangling link, a path through a file: the write says what is wrong
        return True


#: what is never written into nor replaced, by ``stat`` test, with why, for the one line
_REFUSED = (
    (stat.S_ISDIR, errno.EISDIR, "a folder, not a file"),
    (stat.S_ISSOCK, errno.EINVAL, "a socket, which clfusion never writes into nor replaces"),
    (stat.S_ISBLK, errno.EINVAL, "a block device (a disk), which clfusion never writes into"),
)


def write_into(path: Path, data: Content) -> Path:
    """Write ``data`` into what ``path`` already is (``-``: standard output; a character
    device or a FIFO) with no temporary file beside it and no rename: the node stays what it
    was. A folder, a socket or a block device is an ``OSError`` naming it (one line in the
    CLI). A callback writes into a private temporary folder first (it may rename its file,
    as the bag writer does), and the bytes are then copied in."""
    if str(path) != "-":
        mode = os.stat(path).st_mode
        for test, code, what in _REFUSED:
            if test(mode):
                raise OSError(code, what, str(path))
    if callable(data):
        with tempfile.TemporaryDirectory(prefix="clfusion-") as folder:
            tmp = Path(folder) / (path.name or "out")
            run_writer(data, tmp, path)
            _copy_into(path, tmp.read_bytes())
    else:
        _copy_into(path, data.encode("utf-8") if isinstance(data, str) else data)
    return path


def _copy_into(path: Path, raw: bytes) -> None:
    """``raw`` into standard output (``-``) or into the node ``path``, opened without
    ``O_CREAT`` so that a node removed meanwhile is an error, not a new regular file."""
    if str(path) == "-":
        sys.stdout.flush()
        sys.stdout.buffer.write(raw)
        sys.stdout.buffer.flush()
        return
    with naming(path):
        fd = os.open(path, os.O_WRONLY | getattr(os, "O_NOCTTY", 0))
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)


def discard(tmp: Path) -> None:
    """Remove a temporary file if it is there, quietly: a cleanup that fails (the folder is
    read-only) must not replace the error that made the write fail."""
    with suppress(OSError):
        tmp.unlink(missing_ok=True)


#: an OS error number inside another library's message (safetensors: ``I/O error: No space
#: left on device (os error 28)``, older ones ``IoError(Os { code: 28, ...``)
_OS_CODE = re.compile(r"\bOs \{ code: (\d+)|\(os error (\d+)\)")


def run_writer(write: Callable[[Path], object], tmp: Path, shown: Path | None = None) -> None:
    """Call ``write(tmp)``; a writer that reports an OS error its own way (safetensors raises
    ``SafetensorError("... IoError(Os { code: 28, ...")``) raises it as the ``OSError`` it is,
    naming ``shown`` (the file the user asked for), so the CLI can say what it is in one line."""
    try:
        with naming(shown or tmp):  # a failed write() names no file: name the one asked for
            write(tmp)
    except OSError:
        raise
    except Exception as exc:
        found = _OS_CODE.search(str(exc))
        if found is None:
            raise
        code = int(found.group(1) or found.group(2))
        raise OSError(code, os.strerror(code), str(shown or tmp)) from None


def named(exc: OSError, path: Path, temporary: Path | None = None) -> OSError:
    """``exc`` naming ``path`` (the file the user asked for) where it names no file (a full
    disk fails the write, not the open) or names ``temporary``, the file being written in its
    place; ``exc`` itself otherwise. The one place an ``OSError`` is given its path, so the
    CLI's one line says where (:func:`clfusion.cli.main.os_error_line`)."""
    own = (None,) if temporary is None else (None, str(temporary), temporary)
    if exc.errno is None or exc.filename not in own:
        return exc
    return OSError(exc.errno, exc.strerror, str(path))


@contextmanager
def naming(path: Path, temporary: Path | None = None) -> Iterator[None]:
    """Raise an ``OSError`` of the block as :func:`named` says (``path`` where it names none)."""
    try:
        yield
    except OSError as exc:
        renamed = named(exc, path, temporary)
        if renamed is exc:
            raise
        raise renamed from None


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
        if found is None or process_alive(int(found.group(1))):
            continue
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(entry.path, ignore_errors=True)
        elif entry.is_file(follow_symlinks=False):
            Path(entry.path).unlink(missing_ok=True)
        else:  # a link, a device, a FIFO under a litter name: not what a writer leaves
            continue
        removed.append(Path(entry.path))
    return removed


def process_alive(pid: int) -> bool:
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


def partial_folder(path: Path) -> Path:
    """``.NAME.partial`` beside ``path``: where a run writes its output folder until it is
    complete (:func:`swap_folder`). A stable name, not a per-process one, so that a killed
    run's partial folder (its checkpoint with it) is found again by ``--resume``; a run that
    does not resume removes it."""
    return path.with_name(f".{path.name}.partial")


def exchange_paths(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False where the OS or
    the file system has no such call."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    return rc == 0


def swap_folder(new: Path, path: Path) -> Path:
    """Put the finished folder ``new`` in place of ``path`` as a whole and remove what
    ``path`` held: readers (and a kill at any instant) see the old folder or the new one,
    never a mix. The old one goes through a :func:`temporary_sibling` name, so a kill while
    it is being removed leaves litter that :func:`sweep_litter` clears."""
    new, path = Path(new), Path(path)
    if os.path.lexists(path) and not path.is_dir():
        raise OSError(errno.ENOTDIR, "not a folder; a folder only replaces a folder", str(path))
    for folder in (new, *new.rglob("*")):
        if folder.is_dir():
            fsync_path(folder)
    sweep_litter(path)
    if not path.exists():
        os.replace(new, path)
    elif exchange_paths(new, path):  # new now holds the old folder
        old = temporary_sibling(path)
        os.replace(new, old)
        shutil.rmtree(old, ignore_errors=True)
    else:  # no atomic exchange: the old folder is moved aside for the shortest possible time
        old = temporary_sibling(path)
        os.replace(path, old)
        os.replace(new, path)
        shutil.rmtree(old, ignore_errors=True)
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
