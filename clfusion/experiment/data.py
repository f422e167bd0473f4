"""Loaders of bring-your-own data: a folder with ``manifest.csv``, or one ``.npz`` file.

Both turn the user's declaration into a :class:`~clfusion.core.source.Source` and check
everything that can be checked before any network is trained, so a typo in row 900 fails in a
second with a one-line :class:`~clfusion.core.errors.DataError` naming the file and the row, not an
hour into a run. The loaders only *read* the declaration; how empty splits are divided and how
the stream is cut into experiences is the runner's business (:mod:`clfusion.experiment.stream`).

Layouts are documented in ``docs/data.md``.
"""

from __future__ import annotations

import csv
import re
import zipfile
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

from clfusion.core.errors import ClfusionError, DataError, UsageError
from clfusion.core.source import SPLITS, DomainData, Source

MANIFEST = "manifest.csv"
REQUIRED_COLUMNS = ("path", "label", "modality")
OPTIONAL_COLUMNS = ("group", "split", "domain")
#: the modality of every ``.npz`` domain (its items are already feature vectors)
NPZ_MODALITY = "features"
#: the domain of an ``.npz`` without a ``domain`` array
NPZ_DEFAULT_DOMAIN = "features"
#: label index of an unlabeled row whose label cell is empty
NO_LABEL = -1

_NUMBER = re.compile(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?")


def class_sort_key(label: str) -> tuple[int, float, str]:
    """Order labels so numeric-looking ones compare as numbers ("2" < "10").

    Users name classes 0..N-1 far more often than not, and a lexicographic order would put
    class "10" between "1" and "2", which makes every per-class table confusing. Non-numeric
    labels follow the numeric ones, in string order.
    """
    if _NUMBER.fullmatch(label):
        return (0, float(label), label)
    return (1, 0.0, label)


def registered_modalities() -> dict[str, tuple[str, ...]]:
    """The modality names and file extensions of the installed modality registry.

    Imported lazily: the plugin registry loads every entry point, which benchmark modules must
    not trigger at import time (they are themselves loaded as entry points).
    """
    from clfusion.core import registry

    return {name: tuple(mod.extensions) for name, mod in registry.modalities().items()}


#: a modality's optional ``expand(path)``: the samples a multi-sample file holds, or ``None``
Expander = Callable[[Path], "list[np.ndarray] | None"]


def registered_expanders() -> dict[str, Expander]:
    """The ``expand`` hooks of the installed modality plugins that have one (lazy, as
    :func:`registered_modalities`)."""
    from clfusion.core import registry

    return {
        name: mod.expand
        for name, mod in registry.modalities().items()
        if callable(getattr(mod, "expand", None))
    }


def load_folder(
    path: Path, modalities: Mapping[str, Sequence[str]], name: str | None = None
) -> Source:
    """Load ``--data PATH``: a folder with ``manifest.csv``, or a ``.npz`` file.

    ``modalities`` maps each known modality name to the file extensions it loads (see
    :func:`registered_modalities`).
    """
    path = Path(path)
    if path.is_dir():
        return load_manifest(path, modalities, name)
    if path.is_file() and path.suffix.lower() == ".npz":
        if NPZ_MODALITY not in modalities:
            raise DataError(
                f"{path}: a .npz file needs the {NPZ_MODALITY!r} modality plugin, which is not "
                f"loaded (loaded: {', '.join(sorted(modalities)) or 'none'})"
            )
        return load_npz(path, name)
    if not path.exists():
        raise DataError(
            f"{path} does not exist (expected a folder with manifest.csv or a .npz file)"
        )
    raise DataError(f"{path} is neither a folder with manifest.csv nor a .npz file")


# --------------------------------------------------------------------------------------------
# manifest.csv


def load_manifest(
    folder: Path,
    modalities: Mapping[str, Sequence[str]],
    name: str | None = None,
    expanders: Mapping[str, Expander] | None = None,
) -> Source:
    """Read ``folder/manifest.csv`` (columns ``path,label,modality[,group,split,domain]``).

    ``modalities`` maps modality names to the file extensions they load; a row naming another
    modality, or a file its modality cannot load, is rejected here rather than when the file
    is first decoded. Domains keep the order in which the manifest first names them, because
    that order is the stream order.

    ``expanders`` maps modality names to their ``expand(path)`` hook (default: those of the
    installed plugins, :func:`registered_expanders`). A row whose hook returns samples (a
    video's frames) becomes one sample per element, all with the row's label and split, the
    row's group or else the file's path as their group (so no split divides the file), and
    origins ``manifest.csv row 5 (clip.mp4) frame 12``.
    """
    folder = Path(folder)
    manifest = folder / MANIFEST
    if not manifest.is_file():
        raise DataError(f"{folder}: no {MANIFEST} in this folder")
    known = {
        str(mod).strip().lower(): tuple(_norm_ext(e) for e in exts)
        for mod, exts in modalities.items()
    }
    root = folder.resolve()
    if expanders is None:
        expanders = registered_expanders()

    rows = read_manifest(manifest)
    where = str(manifest)

    # per domain, in order of first appearance
    domains: dict[str, dict[str, Any]] = {}
    seen_paths: dict[str, int] = {}
    for line, cells in rows:
        at = f"{where} row {line}"
        rel, modality, split, label = _check_row(cells, at, line, known, seen_paths)
        item = root / rel
        if not item.is_file():
            raise DataError(f"{at}: {rel} does not exist (looked for {item})")
        domain = _manifest_domain(domains, cells["domain"].strip() or modality, modality, line, at)
        samples = _expand(expanders.get(modality), item, rel, at)
        group = cells["group"].strip()
        if samples is None:
            samples, group_of_file, origins = [item], group, [f"{MANIFEST} row {line} ({rel})"]
        else:
            group_of_file = group or rel
            origins = [f"{MANIFEST} row {line} ({rel}) frame {k}" for k in range(len(samples))]
        for sample, origin in zip(samples, origins, strict=True):
            _add_sample(domain, sample, label, group_of_file, split, origin, f"row {line}")

    return _build_source(name or folder.name, where, domains)


def _check_row(
    cells: dict[str, str],
    at: str,
    line: int,
    known: Mapping[str, Sequence[str]],
    seen_paths: dict[str, int],
) -> tuple[str, str, str, str]:
    """Check one manifest row's path, modality, extension, split and label (in that order),
    recording its path in ``seen_paths``; return ``(relative path, modality, split, label)``."""
    rel = check_relative(cells["path"], at)
    if rel in seen_paths:
        raise DataError(f"{at}: {rel} is already listed in row {seen_paths[rel]}")
    seen_paths[rel] = line

    modality = cells["modality"].strip().lower()
    if not modality:
        raise DataError(f"{at}: empty modality")
    if modality not in known:
        raise DataError(
            f"{at}: unknown modality {modality!r} (known: {', '.join(sorted(known)) or 'none'})"
        )
    ext = PurePosixPath(rel).suffix.lower()
    if ext not in known[modality]:
        raise DataError(
            f"{at}: {rel} has extension {ext or '(none)'!r}, which modality {modality!r} "
            f"does not load (it loads {', '.join(known[modality]) or 'nothing'})"
        )

    split = cells["split"].strip().lower()
    if split not in SPLITS:
        allowed = ", ".join(repr(s) for s in SPLITS)
        raise DataError(f"{at}: unknown split {cells['split']!r} (allowed: {allowed})")

    label = cells["label"].strip()
    if not label and split != "unlabeled":
        raise DataError(f"{at}: empty label (only rows with split 'unlabeled' may omit it)")
    return rel, modality, split, label


def _manifest_domain(
    domains: dict[str, dict[str, Any]], domain_name: str, modality: str, line: int, at: str
) -> dict[str, Any]:
    """The domain a manifest row adds to, created at its first row; one modality per domain."""
    domain = domains.get(domain_name)
    if domain is None:
        domain = domains[domain_name] = _new_domain(modality)
        domain["first"] = line
    elif domain["modality"] != modality:
        raise DataError(
            f"{at}: domain {domain_name!r} has modality {domain['modality']!r} (row "
            f"{domain['first']}) but this row says {modality!r}; a domain has one modality"
        )
    return domain


def _new_domain(modality: str) -> dict[str, Any]:
    """An empty domain being gathered: its modality and one list per per-sample column."""
    return {
        "modality": modality,
        "items": [],
        "labels": [],
        "groups": [],
        "splits": [],
        "origins": [],
        "lines": [],
    }


def _add_sample(
    domain: dict[str, Any], item: Any, label: str, group: str, split: str, origin: str, line: str
) -> None:
    """Append one sample's columns to a domain being gathered (``line``: ``"row N"``)."""
    domain["items"].append(item)
    domain["labels"].append(label)
    domain["groups"].append(group)
    domain["splits"].append(split)
    domain["origins"].append(origin)
    domain["lines"].append(line)


def _expand(expander: Expander | None, item: Path, rel: str, at: str) -> list[Any] | None:
    """Run a modality's ``expand`` hook on one file, naming the manifest row on failure."""
    if expander is None:
        return None
    try:
        samples = expander(item)
    except UsageError:  # a bad setting (e.g. the frame rate), not a bad row
        raise
    except ClfusionError as exc:
        raise DataError(f"{at}: {exc}") from None
    except Exception as exc:  # a decoder's own exception still names the row
        raise DataError(f"{at}: cannot read {rel}: {exc}") from None
    if samples is not None and len(samples) == 0:
        raise DataError(f"{at}: {rel} holds no samples")
    return None if samples is None else list(samples)


def read_manifest(manifest: Path) -> list[tuple[int, dict[str, str]]]:
    """Parse the CSV into ``(line number, cells)`` with every known column present.

    Line numbers are those of the file (header = line 1), so users can jump to them in an
    editor; a quoted cell spanning several lines is numbered by the line it starts on.
    Shared: :func:`clfusion.model.rows.read_rows` reads the manifest of the data to predict.
    """
    where = str(manifest)
    try:
        with open(manifest, newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            records: list[tuple[int, list[str]]] = []
            next_line = 1
            for record in reader:
                records.append((next_line, record))
                next_line = reader.line_num + 1
    except UnicodeDecodeError as exc:
        raise DataError(f"{where}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise DataError(f"{where} row {next_line}: cannot parse CSV ({exc})") from None

    records = [(line, rec) for line, rec in records if any(c.strip() for c in rec)]
    if not records:
        raise DataError(
            f"{where}: empty manifest (expected a header line "
            f"{','.join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)} and one row per file)"
        )
    header_line, header = records[0]
    columns = [c.strip().lower() for c in header]
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise DataError(
            f"{where} row {header_line}: missing required column {', '.join(missing)} "
            f"(header is {','.join(header)!r}; required: {','.join(REQUIRED_COLUMNS)})"
        )
    for col, n in Counter(columns).items():  # linear in a header of any width
        if col and n > 1:
            raise DataError(f"{where} row {header_line}: column {col!r} appears twice")
    index = {c: columns.index(c) for c in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS) if c in columns}

    rows: list[tuple[int, dict[str, str]]] = []
    for line, record in records[1:]:
        if len(record) > len(columns) and any(c.strip() for c in record[len(columns) :]):
            raise DataError(
                f"{where} row {line}: {len(record)} cells but the header has {len(columns)} "
                "(a comma inside a cell needs quotes)"
            )
        cells = {
            col: (record[index[col]] if col in index and index[col] < len(record) else "")
            for col in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS)
        }
        rows.append((line, cells))
    if not rows:
        raise DataError(f"{where}: empty manifest (a header but no rows)")
    return rows


def check_relative(cell: str, at: str) -> str:
    """Return the manifest path as a normalised relative POSIX path, or raise.

    Manifests must stay valid when the folder is moved or copied to another machine, so only
    paths inside the folder are accepted; the check is lexical (``..`` may not climb above the
    folder) so that symbolic links inside the folder keep working. Shared:
    :func:`clfusion.model.rows.read_rows` checks the paths of the data to predict.
    """
    raw = cell.strip()
    if not raw:
        raise DataError(f"{at}: empty path")
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in raw):
        # a line break or NUL in a path cell is a broken CSV (a stray quote), not a file name
        raise DataError(f"{at}: path {raw!r} holds a control character (a stray quote?)")
    if (
        PurePosixPath(raw).is_absolute()
        or PureWindowsPath(raw).is_absolute()
        or (PureWindowsPath(raw).drive or raw.startswith(("/", "\\")))
    ):
        raise DataError(f"{at}: absolute path {raw!r}; paths must be relative to the folder")
    parts: list[str] = []
    for part in PurePosixPath(raw.replace("\\", "/")).parts:
        if part == "..":
            if not parts:
                raise DataError(f"{at}: path {raw!r} leads outside the folder")
            parts.pop()
        elif part not in (".", ""):
            parts.append(part)
    if not parts:
        raise DataError(f"{at}: path {raw!r} names the folder itself, not a file")
    return "/".join(parts)


def _norm_ext(ext: str) -> str:
    ext = str(ext).strip().lower()
    return ext if ext.startswith(".") else f".{ext}"


# --------------------------------------------------------------------------------------------
# .npz


def load_npz(path: Path, name: str | None = None) -> Source:
    """Read one ``.npz`` with ``X`` (N x D features) and ``y`` (N labels).

    Optional arrays: ``domain`` (N strings; default one domain ``"features"``), ``group`` (N)
    and ``split`` (N strings, the manifest's values). Loaded with ``allow_pickle=False``: a
    data file must never be able to run code, so object arrays are refused.
    """
    path = Path(path)
    where = str(path)
    arrays = _read_npz(path, where)
    X = arrays["X"]
    if X.dtype.kind not in "iuf" or X.ndim != 2:
        raise DataError(
            f"{where}: X must be a 2-D numeric array (N x D), got shape {X.shape} dtype {X.dtype}"
        )
    n, d = X.shape
    if n == 0 or d == 0:
        raise DataError(f"{where}: X is empty (shape {X.shape})")
    labels = _strings(arrays["y"], "y", n, where, kinds="iuUS")
    domain_names = (
        _strings(arrays["domain"], "domain", n, where, kinds="US")
        if "domain" in arrays
        else [NPZ_DEFAULT_DOMAIN] * n
    )
    groups = (
        _strings(arrays["group"], "group", n, where, kinds="iuUSb")
        if "group" in arrays
        else [""] * n
    )
    splits = (
        [s.strip().lower() for s in _strings(arrays["split"], "split", n, where, kinds="US")]
        if "split" in arrays
        else [""] * n
    )

    items = _domain_columns(X, [d.strip() for d in domain_names], where)
    file_name = path.name
    domains: dict[str, dict[str, Any]] = {}
    for i in range(n):
        at = f"{where} row {i}"
        if splits[i] not in SPLITS:
            allowed = ", ".join(repr(s) for s in SPLITS)
            raise DataError(f"{at}: unknown split {splits[i]!r} (allowed: {allowed})")
        label = labels[i].strip()
        if not label and splits[i] != "unlabeled":
            raise DataError(f"{at}: empty label (only rows with split 'unlabeled' may omit it)")
        domain_name = domain_names[i].strip()
        if not domain_name:
            raise DataError(f"{at}: empty domain name")
        domain = domains.setdefault(domain_name, _new_domain(NPZ_MODALITY))
        origin = f"{file_name} row {i}"
        _add_sample(domain, items[i], label, groups[i].strip(), splits[i], origin, f"row {i}")

    return _build_source(name or path.stem, where, domains)


def _read_npz(path: Path, where: str) -> dict[str, np.ndarray]:
    """The archive's ``X``, ``y`` and optional per-row arrays, read without pickle; a file that
    is not an ``.npz`` archive, an object array or a missing ``X``/``y`` is a DataError."""
    try:
        with open(path, "rb") as handle:
            magic = handle.read(6)
    except FileNotFoundError:
        raise DataError(f"{where}: file does not exist") from None
    except OSError as exc:
        raise DataError(f"{where}: cannot read ({_first_line(exc)})") from None
    if magic.startswith(b"\x93NUMPY"):
        raise DataError(f"{where}: a single .npy array, not an .npz archive with X and y")
    if not magic.startswith(b"PK"):
        raise DataError(f"{where}: not an .npz archive (save one with numpy.savez)")
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DataError(f"{where}: cannot read as .npz ({_first_line(exc)})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DataError(f"{where}: not an .npz archive (save one with numpy.savez)")
    with archive:
        arrays: dict[str, np.ndarray] = {}
        for key in ("X", "y", "domain", "group", "split"):
            if key not in archive.files:
                continue
            try:
                arrays[key] = archive[key]
            except ValueError as exc:
                raise DataError(
                    f"{where}: array {key!r} cannot be loaded without pickle (object arrays are "
                    f"not accepted; save strings as a numpy str array) ({_first_line(exc)})"
                ) from None
    for key in ("X", "y"):
        if key not in arrays:
            raise DataError(
                f"{where}: no array {key!r} (found: {', '.join(sorted(archive.files)) or 'none'};"
                " expected X (N x D features) and y (N labels))"
            )
    return arrays


def _domain_columns(X: np.ndarray, domain_names: list[str], where: str) -> list[np.ndarray]:
    """Each row of ``X`` as a float32 vector of its domain's columns. Domains of different
    widths share one ``X``: a domain leaves the columns it does not use NaN in every one of
    its rows, and they are dropped for it; any other NaN or infinity is an error."""
    X = X.astype(np.float64)
    names = np.array(domain_names)
    keep: dict[str, np.ndarray] = {}
    for name in dict.fromkeys(domain_names):
        rows = np.flatnonzero(names == name)
        used = ~np.isnan(X[rows]).all(axis=0)
        if not used.any():
            raise DataError(f"{where}: domain {name!r} has no column that is not NaN")
        bad = ~np.isfinite(X[rows][:, used]).all(axis=1)
        if bad.any():
            raise DataError(
                f"{where} row {int(rows[np.argmax(bad)])}: X has a non-finite value (nan/inf)"
            )
        keep[name] = used
    return [X[i, keep[domain_names[i]]].astype(np.float32) for i in range(len(X))]


def _strings(values: np.ndarray, key: str, n: int, where: str, kinds: str) -> list[str]:
    """Check a per-row array's length and kind and return its values as ``str``."""
    if values.ndim != 1 or len(values) != n:
        raise DataError(
            f"{where}: {key!r} has shape {values.shape} but X has {n} rows (expected ({n},))"
        )
    if values.dtype.kind not in kinds:
        wanted = "integers or strings" if "i" in kinds else "strings"
        raise DataError(f"{where}: {key!r} must hold {wanted}, got dtype {values.dtype}")
    if values.dtype.kind == "S":
        try:
            return [v.decode("utf-8") for v in values.tolist()]
        except UnicodeDecodeError:
            raise DataError(f"{where}: {key!r} holds bytes that are not UTF-8") from None
    return [str(v) for v in values.tolist()]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# --------------------------------------------------------------------------------------------
# shared


def _build_source(name: str, where: str, domains: dict[str, dict[str, Any]]) -> Source:
    """Index the labels, check every class has at least two samples per domain, build."""
    classes = sorted(
        {lab for d in domains.values() for lab in d["labels"] if lab}, key=class_sort_key
    )
    index = {label: i for i, label in enumerate(classes)}

    out: list[DomainData] = []
    for domain_name, d in domains.items():
        counts: dict[str, list[str]] = {}
        for label, line in zip(d["labels"], d["lines"], strict=True):
            if label:
                counts.setdefault(label, []).append(line)
        for label, lines in counts.items():
            if len(lines) < 2:
                raise DataError(
                    f"{where} {lines[0]}: class {label!r} has only 1 sample in domain "
                    f"{domain_name!r}; a class needs at least 2 samples in each domain "
                    "that has it (one to learn, one to test)"
                )
        out.append(
            DomainData(
                name=domain_name,
                modality=d["modality"],
                items=d["items"],
                labels=np.array(
                    [index[lab] if lab else NO_LABEL for lab in d["labels"]], dtype=np.int64
                ),
                groups=np.array(d["groups"], dtype=object),
                splits=np.array(d["splits"], dtype=object),
                origins=d["origins"],
            )
        )
    return Source(name=name, classes=classes, domains=out)
