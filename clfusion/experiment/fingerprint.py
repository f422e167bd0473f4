"""What a checkpoint learned from, so that ``--resume`` never splices a run onto other data.

A fingerprint is computed from the built :class:`~clfusion.core.source.Source` (whatever
benchmark made it: a manifest folder, an ``.npz``, a vendored benchmark or a plugin's), so
every kind of data is covered by one rule: per domain, per sample, its origin (``manifest.csv
row 12 (a.png)``), its label's class name, its group, its split and its content (a file by its
size and modification time, an in-memory array by a hash of its bytes). Besides a digest of
each column, the fingerprint keeps a short digest per row and the labels themselves, so a
refusal can name the first row that differs and, for a label, what it was and is. Statting the
files costs milliseconds per thousand rows; no file is read.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

#: the layout of a checkpoint (``state.json`` and the strategy's arrays): a checkpoint of
#: another layout is refused, never interpreted
SCHEMA = 1
#: hex characters per row digest (a change shows in a row's digest but for 1 in 16^6)
ROW_DIGEST = 6
FIELDS = ("origin", "label", "group", "split", "content")


def _digest(text: str | bytes) -> str:
    raw = text.encode("utf-8", "surrogateescape") if isinstance(text, str) else text
    return hashlib.blake2b(raw, digest_size=16).hexdigest()


def _content(item: Any) -> str:
    """A sample's content, in a few bytes: a file's size and modification time, an array's
    dtype, shape and the hash of its bytes, anything else its ``repr``."""
    if isinstance(item, (str, Path)):
        try:
            st = Path(item).stat()
        except OSError:
            return f"{item}:missing"
        return f"{Path(item).name}:{st.st_size}:{st.st_mtime_ns}"
    if isinstance(item, np.ndarray):
        data = np.ascontiguousarray(item)
        return f"{data.dtype.str}{data.shape}:{_digest(data.tobytes())}"
    return repr(item)


def source_fingerprint(source: Any) -> dict[str, Any]:
    """The fingerprint of ``source`` (module docstring), as JSON."""
    from clfusion import __version__

    domains = {}
    for dom in source.domains:
        columns = {
            "origin": [str(o) for o in dom.origins],
            "label": [str(source.classes[int(c)]) for c in dom.labels],
            "group": [str(g) for g in dom.groups],
            "split": [str(s) for s in dom.splits],
            "content": [_content(item) for item in dom.items],
        }
        domains[dom.name] = {
            "modality": dom.modality,
            "samples": len(dom.items),
            "labels": [int(c) for c in dom.labels],
            "digests": {k: _digest("\0".join(v)) for k, v in columns.items()},
            "rows": {k: "".join(_digest(x)[:ROW_DIGEST] for x in v) for k, v in columns.items()},
        }
    return {
        "schema": SCHEMA,
        "clfusion": __version__,
        "source": source.name,
        "classes": [str(c) for c in source.classes],
        "domains": domains,
    }


def difference(saved: Any, now: dict[str, Any], source: Any) -> str | None:
    """What changed between the fingerprint ``saved`` (a checkpoint's) and ``now`` (of
    ``source``, whose origins name the rows), in one phrase; ``None`` when they agree."""
    if not isinstance(saved, dict) or saved.get("schema") != now["schema"]:
        schema = saved.get("schema") if isinstance(saved, dict) else None
        return f"its layout (schema {schema!r}) is not this clfusion's (schema {now['schema']})"
    if saved.get("clfusion") != now["clfusion"]:
        return f"it was written by clfusion {saved.get('clfusion')}, this is {now['clfusion']}"
    if saved.get("source") != now["source"]:
        return f"it learned from {saved.get('source')!r}, this run reads {now['source']!r}"
    old_domains = saved.get("domains") if isinstance(saved.get("domains"), dict) else {}
    if list(old_domains) != list(now["domains"]):
        return f"the data's domains changed ({_listed(list(old_domains), list(now['domains']))})"
    for dom in source.domains:  # a row first: it says where to look
        found = _domain_difference(dom, old_domains[dom.name], saved, now)
        if found is not None:
            return found
    if saved.get("classes") != now["classes"]:
        return f"the data's classes changed ({_listed(saved.get('classes'), now['classes'])})"
    return None


def _listed(old: Any, new: list[str]) -> str:
    old = [str(x) for x in old] if isinstance(old, list) else []
    gone, added = [x for x in old if x not in new], [x for x in new if x not in old]
    parts = ([f"gone: {', '.join(gone)}"] if gone else []) + (
        [f"new: {', '.join(added)}"] if added else []
    )
    return "; ".join(parts) or f"was {', '.join(old)}; now {', '.join(new)}"


def _domain_difference(dom: Any, old: Any, saved: dict, now_all: dict[str, Any]) -> str | None:
    """The first sample of domain ``dom`` that differs from the checkpoint's record ``old``,
    named by its origin."""
    name, now = dom.name, now_all["domains"][dom.name]
    if not isinstance(old, dict):
        return f"domain {name!r} is not in its record"
    if old.get("samples") != now["samples"]:
        return f"domain {name!r} has {now['samples']} samples, it had {old.get('samples')}"
    if old.get("modality") != now["modality"]:
        return f"domain {name!r} is of modality {now['modality']!r}, was {old.get('modality')!r}"
    old_digests = old.get("digests") if isinstance(old.get("digests"), dict) else {}
    old_rows = old.get("rows") if isinstance(old.get("rows"), dict) else {}
    for field in FIELDS:
        if old_digests.get(field) == now["digests"][field]:
            continue
        row = _first_row(str(old_rows.get(field, "")), now["rows"][field])
        at = dom.origins[row] if row < len(dom.origins) else f"sample {row}"
        if field == "label":
            labels = old.get("labels") if isinstance(old.get("labels"), list) else []
            classes = saved.get("classes") if isinstance(saved.get("classes"), list) else []
            was = labels[row] if row < len(labels) else None
            was_name = classes[was] if isinstance(was, int) and 0 <= was < len(classes) else was
            is_name = now_all["classes"][now["labels"][row]]
            return f"the label of {at} changed (was {was_name!r}, now {is_name!r})"
        if field == "content":
            return f"{at}: the file changed (its size or modification time)"
        return f"the {field} of {at} in domain {name!r} changed"
    return None


def _first_row(old: str, new: str) -> int:
    """The first row whose digest differs (0 where none does: a column digest alone)."""
    for i in range(0, len(new), ROW_DIGEST):
        if old[i : i + ROW_DIGEST] != new[i : i + ROW_DIGEST]:
            return i // ROW_DIGEST
    return 0
