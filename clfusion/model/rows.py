"""The rows a saved model predicts: a manifest folder's rows or a folder of one modality's files,
every one checked before any is read, and the summary ``clfusion predict`` prints."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.core import registry
from clfusion.core.errors import DataError

if TYPE_CHECKING:
    from clfusion.model.model import Model

#: the columns of a folder's predictions (:func:`predict_folder`, ``clfusion predict``)
PREDICT_COLUMNS = (
    "path", "domain", "group", "label", "prediction", "score", "unknown", "p_known", "fused",
    "fused_unknown",
)  # fmt: skip


def load_row(modality: Any, row: dict[str, Any]) -> np.ndarray:
    """The row's decoded sample: read from its file, or an ``.npz`` row's own array."""
    from clfusion.experiment.decode import load_raw

    if "raw" in row:
        return row["raw"]
    return load_raw(modality, row["file"], row["origin"])


def read_rows(folder: Path, model: Model) -> list[dict[str, Any]]:
    """The rows of ``folder/manifest.csv`` to predict; every one checked before any is read."""
    from clfusion.experiment.data import MANIFEST, check_relative, read_manifest

    manifest = folder / MANIFEST
    if not manifest.is_file():
        raise DataError(f"{folder}: no {MANIFEST} in this folder")
    rows = []
    for line, cells in read_manifest(manifest):
        at = f"{manifest} row {line}"
        rel = check_relative(cells["path"], at)
        modality = cells["modality"].strip().lower()
        domain = cells["domain"].strip() or modality
        if domain not in model.domains:
            raise DataError(
                f"{at}: domain {domain!r} is not in the model (it has {', '.join(model.domains)})"
            )
        if modality != model.domains[domain].modality:
            raise DataError(
                f"{at}: domain {domain!r} is {model.domains[domain].modality} in the model, "
                f"this row says {modality!r}"
            )
        _check_extension(rel, modality, at)
        file = folder / rel
        if not file.is_file():
            raise DataError(f"{at}: {rel} does not exist (looked for {file})")
        rows.append(
            {
                "path": rel,
                "file": file,
                "domain": domain,
                "group": cells["group"].strip(),
                "label": cells["label"].strip(),
                "origin": f"{MANIFEST} row {line} ({rel})",
            }
        )
    return rows


def read_npz_rows(path: Path, model: Model) -> list[dict[str, Any]]:
    """The rows of an ``.npz`` (``fit --data X.npz``'s layout, labels optional), each with its
    feature vector; every row's domain checked against the model before any is predicted."""
    from clfusion.experiment.data import load_npz

    source = load_npz(path)
    rows = []
    for dom in source.domains:
        model._check_domain(dom.name, dom.modality)
        for i, raw in enumerate(dom.items):
            label = int(dom.labels[i])
            rows.append(
                {
                    "path": dom.origins[i],
                    "domain": dom.name,
                    "group": str(dom.groups[i]),
                    "label": source.classes[label] if label >= 0 else "",
                    "origin": dom.origins[i],
                    "raw": raw,
                }
            )
    return rows


def _check_extension(rel: str, modality: str, at: str) -> None:
    """The row's file has an extension its modality loads, as ``fit`` checks (a ``.png`` under
    ``features`` got numpy's "pickled data" message instead)."""
    loads = [str(e).strip().lower() for e in registry.lookup("modalities", modality).extensions]
    loads = [e if e.startswith(".") else f".{e}" for e in loads]
    ext = Path(rel).suffix.lower()
    if ext not in loads:
        raise DataError(
            f"{at}: {rel} has extension {ext or '(none)'!r}, which modality {modality!r} "
            f"does not load (it loads {', '.join(loads) or 'nothing'})"
        )


def read_files(folder: Path, model: Model, domain: str) -> list[dict[str, Any]]:
    """Every file in ``folder`` (recursively, sorted) that ``domain``'s modality reads, as
    unlabelled rows without groups: for a sensor's recordings without a manifest."""
    model._check_domain(domain)
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder")
    modality = registry.lookup("modalities", model.domains[domain].modality)
    wanted = {e.lower() for e in modality.extensions}
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in wanted)
    if not files:
        raise DataError(
            f"{folder}: no {model.domains[domain].modality} files ({', '.join(sorted(wanted))})"
        )
    return [
        {
            "path": str(f.relative_to(folder)),
            "file": f,
            "domain": domain,
            "group": "",
            "label": "",
            "origin": str(f),
        }
        for f in files
    ]


def summarise_predictions(records: list[dict[str, Any]], classes: list[str]) -> dict[str, Any]:
    """Accuracy per domain and fused over labelled rows of known classes, and the unknown
    rates of labelled rows of known and of unknown classes."""
    out: dict[str, Any] = {"accuracy": {}, "rows": len(records)}
    labelled = [r for r in records if r["label"]]
    known = [r for r in labelled if r["label"] in classes]
    novel = [r for r in labelled if r["label"] not in classes]
    for name in dict.fromkeys(r["domain"] for r in known):
        mine = [r for r in known if r["domain"] == name]
        out["accuracy"][name] = 100.0 * np.mean([r["prediction"] == r["label"] for r in mine])
    if known:
        out["fused"] = 100.0 * np.mean([r["fused"] == r["label"] for r in known])
        out["unknown_rate_known"] = float(np.mean([r["unknown"] for r in known]))
    if novel:
        out["unknown_rate_unknown"] = float(np.mean([r["unknown"] for r in novel]))
    return out


def predict_folder(model: Model, data: Path, domain: str | None = None) -> list[dict[str, Any]]:
    """:meth:`Model.predict` of a folder: one record per sample of ``data/manifest.csv``
    (labels optional) or of an ``.npz`` as ``fit`` reads it (``path`` is ``FILE row I``), or
    with ``domain`` per file of that domain's modality in the folder
    (no manifest, no labels), with the columns of :data:`PREDICT_COLUMNS`."""
    if domain is None and data.is_file() and data.suffix.lower() == ".npz":
        rows = read_npz_rows(data, model)
    elif domain is None:
        rows = read_rows(data, model)
    else:
        rows = read_files(data, model, domain)
    out: list[dict[str, Any]] = [{} for _ in rows]
    scores_of: dict[int, np.ndarray] = {}
    for name in dict.fromkeys(r["domain"] for r in rows):
        mine = [i for i, r in enumerate(rows) if r["domain"] == name]
        modality = registry.lookup("modalities", model.domains[name].modality)
        raws = [load_row(modality, rows[i]) for i in mine]
        found = model.classify(name, raws, [rows[i]["origin"] for i in mine])
        for i, (label, score, unknown, scores) in zip(mine, zip(*found, strict=True), strict=True):
            scores_of[i] = scores
            r = rows[i]
            out[i] = {k: r[k] for k in ("path", "domain", "group", "label")}
            out[i].update(prediction=label, score=float(score), unknown=int(unknown))
            out[i]["p_known"] = float(model.known_pvalue(name, scores[None])[0])
    _fuse(model, out, scores_of)
    return out


def _fuse(model: Model, out: list[dict[str, Any]], scores_of: dict[int, np.ndarray]) -> None:
    """``fused``: per group with rows in several domains, the domains' scores of its rows
    fused by :meth:`Model.fuse` (the rule of ``bench``'s fused
    accuracy, over the domains the group has rows in), and ``fused_unknown`` by
    :meth:`Model.observation_unknown`; a row without such a group keeps its own prediction and
    flag."""
    groups: dict[str, list[int]] = {}
    for i, r in enumerate(out):
        r["fused"], r["fused_unknown"] = r["prediction"], r["unknown"]
        if r["group"]:
            groups.setdefault(r["group"], []).append(i)
    for members in groups.values():
        per_domain: dict[str, list[np.ndarray]] = {}
        for i in members:
            per_domain.setdefault(out[i]["domain"], []).append(scores_of[i])
        if len(per_domain) < 2:  # one sensor's rows of a group: not a fused observation
            continue
        fused = model.fuse({d: np.stack(v) for d, v in per_domain.items()}, one=True)[0]
        name = model.classes[int(model.strategy.classes_[int(np.argmax(fused))])]
        _, flag = model.observation_unknown({d: np.stack(v) for d, v in per_domain.items()})
        for i in members:
            out[i]["fused"], out[i]["fused_unknown"] = name, int(flag)
