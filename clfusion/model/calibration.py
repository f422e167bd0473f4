"""The unknown flag's calibration (``docs/model.md``, "Unknown objects"): per domain and class,
the class's own training rows scored out of sample, kept sorted so a row's conformal p-value is
a search (:func:`clfusion.experiment.fusion.class_pvalues`); per domain the evidence that picks
the p-value's scale (:func:`choose_scale`); and their layout in a bundle's
``unknown.safetensors``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.experiment import fusion

if TYPE_CHECKING:
    from clfusion.model.model import Model

#: folds of the unknown calibration: each scored by a learner of the other folds' rows (4/5 of
#: them: scores close to the full model's; with 2 folds half-data learners scored far looser)
CALIBRATION_FOLDS = 5

#: the p-value scales :func:`choose_scale` compares, in the order of a domain's evidence
SCALES = ("class", "pooled")
#: a domain's evidence: the two scales' AUROCs, its rows, its fusion temperature's log
ROWS, LOG_TEMPERATURE = 2, 3
EVIDENCE_FIELDS = 4


def calibrate(strategy: Any, domain: str, F: np.ndarray, y: np.ndarray) -> dict[int, np.ndarray]:
    """Per class, its rows' out-of-sample own-class scores, sorted (:func:`calibrate_domain`)."""
    return calibrate_domain(strategy, domain, F, y)[0]


def calibrate_domain(
    strategy: Any, domain: str, F: np.ndarray, y: np.ndarray
) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """Per class its rows' out-of-sample own-class scores, sorted, and the domain's evidence:
    what picks its p-values' scale (:func:`choose_scale`) and the log of its fusion temperature
    (:func:`clfusion.experiment.fusion.temperature` of the same out-of-sample scores).
    :data:`CALIBRATION_FOLDS` folds (every fifth row of each class), each scored by a fresh
    learner of the same parameters fitted on the other folds: in-sample scores would be
    optimistic (a prototype is closest to its own rows)."""
    classes = np.unique(y)
    fold = folds(y)
    S = np.full((len(y), len(classes)), -np.inf)  # every row's out-of-sample class scores
    for f in range(CALIBRATION_FOLDS):
        held = fold == f
        fitted = ~held
        if not held.any() or not fitted.any():
            continue
        helper = type(strategy).from_params(strategy.get_params())
        for c in np.unique(y[fitted]):
            helper.partial_fit(F[fitted & (y == c)], y[fitted & (y == c)], domain)
        helper.end_experience(domain)
        scores = np.asarray(helper.decision_function(F[held], domain), dtype=np.float64)
        ok = np.isin(helper.classes_, classes)
        cols = np.searchsorted(classes, helper.classes_[ok])
        S[np.ix_(np.flatnonzero(held), cols)] = scores[:, ok]
    col = np.searchsorted(classes, y)
    own = S[np.arange(len(y)), col]
    table = {int(c): np.sort(own[(y == c) & np.isfinite(own)]) for c in classes}
    evidence = scale_evidence(S, col, [table[int(c)] for c in classes])
    scored = np.isfinite(own)
    temp = fusion.temperature(S[scored], col[scored])
    return table, np.append(evidence, np.log(temp))


def folds(y: np.ndarray) -> np.ndarray:
    """Each row's calibration fold: every :data:`CALIBRATION_FOLDS`-th row of each class, in
    row order, so every fold holds about a fifth of every class."""
    fold = np.zeros(len(y), dtype=np.int64)
    for c in np.unique(y):
        mine = np.flatnonzero(y == c)
        fold[mine] = np.arange(len(mine)) % CALIBRATION_FOLDS
    return fold


def recalibrate(model: Model, domain: str, F: np.ndarray, y: np.ndarray) -> dict[int, np.ndarray]:
    """:func:`calibrate_domain` with the model's strategy; the domain's scale evidence pooled
    into the model's (:func:`pool_evidence`). Returns the classes' calibration scores."""
    table, evidence = calibrate_domain(model.strategy, domain, F, y)
    model.scale_evidence[domain] = pool_evidence(model.scale_evidence.get(domain), evidence)
    return table


def scale_evidence(S: np.ndarray, col: np.ndarray, cal: list[np.ndarray]) -> np.ndarray:
    """``[AUROC per-class scale, AUROC pooled scale, rows]`` of a class-held-out check on the
    calibration rows alone: each row's out-of-sample scores ``S`` (known) against the same
    scores with its own class's column removed (``col``), which is what a learner that never
    saw the class would give the row (a prototype depends on its own class's rows only). No row
    of a never-seen class is looked at. Fewer than two classes: no evidence (rows 0)."""
    if S.shape[1] < 2 or len(S) == 0:
        return np.array([0.5, 0.5, 0.0])
    novel = S.copy()
    novel[np.arange(len(S)), col] = -np.inf
    out = []
    for per_class in (True, False):
        known = fusion.known_pvalue(fusion.class_pvalues(S, cal, per_class))
        unseen = fusion.known_pvalue(fusion.class_pvalues(novel, cal, per_class))
        out.append(auroc(known, unseen))
    return np.array([*out, float(len(S))])


def auroc(known: np.ndarray, unseen: np.ndarray) -> float:
    """Probability that a never-seen row's p-value (or any score where higher means known) is
    below a known row's (ties count half)."""
    from scipy.stats import rankdata

    ranks = rankdata(np.r_[-known, -unseen])
    n, m = len(known), len(unseen)
    return float((ranks[n:].sum() - m * (m + 1) / 2) / (n * m)) if n and m else 0.5


def choose_scale(evidence: np.ndarray | None) -> bool:
    """Whether a domain's p-values put each class on its own scale (True: median and MAD of its
    calibration scores, :func:`clfusion.experiment.fusion.standardise`) or pool the raw scores
    (False): the scale whose class-held-out AUROC (:func:`scale_evidence`) is higher; the class
    scale where there is no evidence (bundles saved before the choice) or a tie."""
    if evidence is None or evidence[ROWS] <= 0:
        return True
    return not evidence[1] > evidence[0]


def pool_evidence(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    """Two evidences of one domain (a learn's new rows, a merged model's) as one: the AUROCs
    and the log temperatures averaged weighted by their rows (an approximation: neither the
    class-held-out check nor the temperature's fit is rerun over the union)."""
    if a is None or b is None:
        return b if a is None else a
    rows = a[ROWS] + b[ROWS]
    if rows <= 0:
        return a
    out = (a * a[ROWS] + b * b[ROWS]) / rows
    out[ROWS] = rows
    return out


def temperature(evidence: np.ndarray | None) -> float:
    """A domain's fusion temperature from its evidence (1 where it has none)."""
    return 1.0 if evidence is None else float(np.exp(evidence[LOG_TEMPERATURE]))


def calibration_state(model: Model) -> dict[str, dict[str, np.ndarray]]:
    """Per domain ``classes``, ``counts`` and ``scores`` (every class's calibration scores,
    concatenated in class order) and ``scale`` (:func:`scale_evidence`, where known) for
    ``unknown.safetensors``."""
    out = {}
    for name, table in model.calibration.items():
        keys = sorted(table)
        out[name] = {
            "classes": np.array(keys, dtype=np.int64),
            "counts": np.array([len(table[k]) for k in keys], dtype=np.int64),
            "scores": np.concatenate([np.zeros(0)] + [table[k] for k in keys]).astype(np.float64),
        }
        if name in model.scale_evidence:
            out[name]["scale"] = np.asarray(model.scale_evidence[name], dtype=np.float64)
    return out


def read_scale_evidence(domains: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per domain the saved evidence (``unknown.safetensors``' ``scale``: the
    :func:`scale_evidence` and the log fusion temperature); a domain saved without one has none
    (its p-values keep the class scale, its fusion temperature 1). A ``scale`` that is not four
    finite numbers with rows >= 0 is an error."""
    out = {}
    for name, arrays in domains.items():
        if "scale" not in arrays:
            continue
        value = np.asarray(arrays["scale"], dtype=np.float64).ravel()
        if value.shape != (EVIDENCE_FIELDS,) or not np.isfinite(value).all() or value[ROWS] < 0:
            raise ValueError(f"domain {name!r}: scale is not [auroc, auroc, rows, log temperature]")
        out[name] = value
    return out
