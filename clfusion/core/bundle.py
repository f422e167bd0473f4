"""A model bundle on disk: one folder of safetensors and JSON files plus a checked manifest.

``manifest.json`` names the format version, the clfusion, torch and numpy versions that wrote
the bundle and the SHA-256 of every other file. Reading checks all of it before anything is
parsed, so a truncated file, a changed byte, a missing file, a newer format or a pickle is one
:class:`~clfusion.core.errors.DataError` naming the file, never a half-loaded model. Nothing read
here executes code: JSON through :mod:`json`, arrays through :mod:`safetensors`.

Writing is atomic for the whole folder: every file goes into a sibling temporary folder, is
fsynced with the folder itself, and only then does the folder replace the old bundle (an atomic
exchange where the OS has one, ``renameat2(RENAME_EXCHANGE)`` on Linux), so a crash at any
point leaves the old bundle or the new one, each complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import shutil
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core.errors import DataError, UsageError
from clfusion.core.files import (
    exchange_paths,
    fsync_path,
    naming,
    run_writer,
    sweep_litter,
    temporary_sibling,
)

FORMAT = 1
MANIFEST = "manifest.json"
#: first bytes of a pickle stream (protocol 2+) and of a zip (torch.save): never loaded
_PICKLE_MAGIC = (b"\x80", b"PK\x03\x04")
#: bounds of a bundle's JSON files (a real model.json is kilobytes, nested a few levels)
MAX_JSON_BYTES = 16 << 20
MAX_JSON_DEPTH = 64
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def versions() -> dict[str, str]:
    import torch

    from clfusion import __version__

    return {"clfusion": __version__, "torch": torch.__version__, "numpy": np.__version__}


# -- writing ------------------------------------------------------------------------------


class BundleWriter:
    """Collects the files of one bundle in a temporary folder beside ``path``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if os.path.lexists(self.path) and not self.path.is_dir():  # a file, a device, a FIFO
            raise DataError(f"{self.path} exists and is not a folder; a model is not written there")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        sweep_litter(self.path)
        self.tmp = temporary_sibling(self.path)
        with naming(self.path, self.tmp):  # a read-only folder: the model asked for, named
            self.tmp.mkdir()
        self.files: list[str] = []

    def json(self, name: str, obj: Any, *, sort_keys: bool = True) -> None:
        """Write ``obj`` as JSON; ``sort_keys=False`` keeps the order of its keys where that
        order means something (the stream order of a checkpoint's domains)."""
        text = json.dumps(obj, indent=1, sort_keys=sort_keys)
        self._write(name, lambda p: p.write_text(text))

    def arrays(self, name: str, arrays: dict[str, np.ndarray], meta: dict | None = None) -> None:
        from safetensors.numpy import save_file

        clean = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
        bad = first_non_finite(clean)
        if bad is not None:  # a learn or merge gone wrong never reaches the disk
            raise DataError(
                f"{self.path / name}: tensor {bad!r} would hold NaN or infinite values; "
                f"not written ({self.path} is left as it was)"
            )
        self._write(name, lambda p: save_file(clean, str(p), metadata=meta))

    def _write(self, name: str, write: Callable[[Path], object]) -> None:
        target = self.tmp / name
        target.parent.mkdir(parents=True, exist_ok=True)
        run_writer(write, target, self.path / name)  # safetensors' disk errors as OSError
        self.files.append(name)

    def commit(self) -> Path:
        """Write the manifest, fsync everything and put the folder in place."""
        manifest = {
            "format": FORMAT,
            "versions": versions(),
            "files": {name: sha256(self.tmp / name) for name in sorted(self.files)},
        }
        text = json.dumps(manifest, indent=1, sort_keys=True)
        run_writer(lambda p: p.write_text(text), self.tmp / MANIFEST, self.path / MANIFEST)
        for name in [*self.files, MANIFEST]:
            fsync_path(self.tmp / name)
        for folder in sorted({(self.tmp / n).parent for n in self.files}, reverse=True):
            fsync_path(folder)
        fsync_path(self.tmp)
        _swap_in(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def _swap_in(tmp: Path, path: Path) -> None:
    if not path.exists():
        os.replace(tmp, path)
    elif not path.is_dir() or not (path / MANIFEST).is_file():
        shutil.rmtree(tmp, ignore_errors=True)
        raise DataError(f"{path} exists and is not a clfusion model folder; not replacing it")
    elif exchange_paths(tmp, path):
        shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the old bundle
    else:  # no atomic exchange: the old bundle is moved aside for the shortest possible time
        old = path.with_name(f".{path.name}.old-{secrets.token_hex(4)}")
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    fsync_path(path.parent)


def first_non_finite(arrays: dict[str, np.ndarray]) -> str | None:
    """The name of the first float array holding a NaN or an infinity, or ``None``. One
    ``inf`` in a packed prototype made every row of its domain one class with score ``nan``,
    and a NaN mean made its class never predicted, both with exit 0: so no float array of a
    bundle is written or read so. An old bundle's per-class ``cuts`` may hold ``+inf`` (no
    cut: its class is never flagged), which is what it meant."""
    for key in sorted(arrays):
        a = arrays[key]
        if a.dtype.kind not in "fc" or np.isfinite(a).all():
            continue
        if key.rsplit("|", 1)[-1] == "cuts" and not np.isnan(a).any() and (a > -np.inf).all():
            continue
        return key
    return None


# -- reading ------------------------------------------------------------------------------


def json_depth(raw: bytes) -> int:
    """The deepest nesting of ``[`` and ``{`` in JSON text, brackets inside strings left out;
    counted without recursion, so a crafted file nested 200,000 deep is measured, not run."""
    brackets = np.frombuffer(_JSON_STRING.sub(b'""', raw), dtype=np.uint8)
    steps = np.zeros(brackets.shape, dtype=np.int64)
    steps[(brackets == ord("[")) | (brackets == ord("{"))] = 1
    steps[(brackets == ord("]")) | (brackets == ord("}"))] = -1
    return int(np.cumsum(steps).max(initial=0))


def read_json(file: Path, fault: str = "not valid JSON") -> Any:
    """A bundle's JSON file, bounded in size and depth; any fault is one ``DataError``
    (``fault`` and the parser's reason)."""
    size = file.stat().st_size
    if size > MAX_JSON_BYTES:
        raise DataError(f"{file}: {size} bytes, over the {MAX_JSON_BYTES} a model's JSON may have")
    raw = file.read_bytes()
    if json_depth(raw) > MAX_JSON_DEPTH:
        raise DataError(f"{file}: JSON nested deeper than {MAX_JSON_DEPTH} levels; not read")
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"{file}: {fault} ({first})") from None


def check_entries(root: Path) -> None:
    """Every entry under ``root`` is a plain folder or a regular file: a symlink (which
    could lead outside the bundle), a FIFO, a socket or a device is refused, naming it.
    Links are never followed (``lstat`` through :func:`os.scandir`)."""
    folders = [root]
    while folders:
        with os.scandir(folders.pop()) as entries:
            for entry in entries:
                mode = entry.stat(follow_symlinks=False).st_mode
                if stat.S_ISDIR(mode):
                    folders.append(Path(entry.path))
                elif not stat.S_ISREG(mode):
                    kind = "a symlink" if stat.S_ISLNK(mode) else "not a regular file"
                    raise DataError(f"{entry.path}: {kind} inside the model; bundles hold files")


#: reads of a folder that changed under them before :func:`read_consistently` gives up
READ_TRIES = 200
#: the longest pause between two tries: a pause of random length, up to this, takes a read out
#: of step with a writer that swaps at a steady rate faster than one read (a loaded machine)
READ_PAUSE = 0.005


def _identity(path: Path) -> tuple[int, int, int] | None:
    """What tells one folder at ``path`` from the next one swapped in: device, inode and
    change time (a rename sets it, so a reused inode number still differs); ``None`` when
    nothing is there (between the two renames where no atomic exchange exists)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_ctime_ns


def read_consistently(path: str | Path, read: Callable[[], Any]) -> Any:
    """``read()`` of the bundle at ``path``, repeated while the folder there changed during it.

    Readers take no lock: a writer swaps a whole new folder in (``BundleWriter.commit``), so a
    read that began in the old folder may find the new one's files (a checksum that does not
    match, a missing file) or, worse, read some files of each. Where the folder at ``path`` is
    the same one before and after, the read saw one bundle and stands, error or not; where it
    changed, the read is thrown away and made again."""
    if not isinstance(path, (str, os.PathLike)):
        raise UsageError(f"a model path must be a str or pathlib.Path, got {type(path).__name__}")
    path = Path(path)
    for _ in range(READ_TRIES):
        before = _identity(path)
        try:
            result = read()
        except (DataError, OSError):
            if before is not None and _identity(path) == before:
                raise
            time.sleep(READ_PAUSE * secrets.randbelow(1000) / 1000)
            continue
        if before is not None and _identity(path) == before:
            return result
        time.sleep(READ_PAUSE * secrets.randbelow(1000) / 1000)
    raise DataError(
        f"{path}: the model changed while it was read, {READ_TRIES} times in a row (another "
        "process writes it without pause); try again"
    )


class BundleReader:
    """A bundle whose manifest, format and every file's SHA-256 have been checked."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise DataError(f"{self.path}: no model folder here")
        check_entries(self.path)
        self.manifest = self._manifest()
        for name, digest in self.manifest["files"].items():
            file = self._file(name)
            if not file.is_file():
                raise DataError(f"{file}: missing from the model (listed in {MANIFEST})")
            if sha256(file) != digest:
                raise DataError(
                    f"{file}: content does not match its SHA-256 in {MANIFEST} "
                    "(truncated or changed)"
                )
            with open(file, "rb") as fh:
                head = fh.read(9)
            # a safetensors file is an 8-byte header length then its JSON header's "{"
            looks_safe = head[8:9] == b"{"
            if name.endswith(".safetensors") and not looks_safe and head.startswith(_PICKLE_MAGIC):
                raise DataError(f"{file}: a pickle or torch.save file; pickles are never loaded")

    def _manifest(self) -> dict[str, Any]:
        where = self.path / MANIFEST
        if not where.is_file():
            raise DataError(f"{where}: missing (not a clfusion model folder?)")
        manifest = read_json(where, "not valid JSON, truncated or damaged")
        if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
            raise DataError(f"{where}: not a clfusion model manifest")
        fmt = manifest.get("format")
        if not isinstance(fmt, int) or fmt > FORMAT or fmt < 1:
            wrote = manifest.get("versions", {}).get("clfusion", "?")
            raise DataError(
                f"{where}: model format {fmt!r} (written by clfusion {wrote}); this clfusion "
                f"reads format {FORMAT} or older: upgrade clfusion"
            )
        return manifest

    def _file(self, name: str) -> Path:
        if ".." in Path(name).parts or Path(name).is_absolute():
            raise DataError(f"{self.path / MANIFEST}: file name {name!r} leads outside the model")
        return self.path / name

    def has(self, name: str) -> bool:
        return isinstance(name, str) and name in self.manifest["files"]

    def json(self, name: str) -> Any:
        return read_json(self._need(name))

    def arrays(self, name: str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
        from safetensors import SafetensorError, safe_open

        file = self._need(name)
        try:
            with safe_open(str(file), framework="numpy") as fh:
                meta = fh.metadata() or {}
                arrays = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
        except (SafetensorError, OSError, ValueError) as exc:
            raise DataError(f"{file}: not a safetensors file ({exc})") from None
        bad = first_non_finite(arrays)
        if bad is not None:
            raise DataError(f"{file}: tensor {bad!r} holds NaN or infinite values (damaged)")
        return arrays, meta

    def _need(self, name: str) -> Path:
        if not isinstance(name, str) or name not in self.manifest["files"]:
            raise DataError(f"{self.path / MANIFEST}: does not list {name}, which the model needs")
        return self._file(name)
