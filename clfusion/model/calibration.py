"""The unknown flag's calibration (``docs/model.md``, "Unknown objects"): per domain and class,
the class's own training rows scored out of sample, kept sorted so a row's conformal p-value is
a search (:func:`clfusion.experiment.fusion.class_pvalues`), and their layout in a bundle's
``unknown.safetensors``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from clfusion.model.model import Model

#: folds of the unknown calibration: each scored by a learner of the other folds' rows (4/5 of
#: them: scores close to the full model's; with 2 folds half-data learners scored far looser)
CALIBRATION_FOLDS = 5


def calibrate(strategy: Any, domain: str, F: np.ndarray, y: np.ndarray) -> dict[int, np.ndarray]:
    """Per class, its rows' out-of-sample own-class scores, sorted: :data:`CALIBRATION_FOLDS`
    folds (every fifth row of each class), each scored by a fresh learner of the same
    parameters fitted on the other folds. In-sample scores would be optimistic (a
    prototype is closest to its own rows)."""
    fold = np.zeros(len(y), dtype=np.int64)
    for c in np.unique(y):
        mine = np.flatnonzero(y == c)
        fold[mine] = np.arange(len(mine)) % CALIBRATION_FOLDS
    own = np.full(len(y), np.nan)
    for f in range(CALIBRATION_FOLDS):
        held = fold == f
        fitted = ~held
        if not held.any() or not fitted.any():
            continue
        helper = type(strategy).from_params(strategy.get_params())
        for c in np.unique(y[fitted]):
            helper.partial_fit(F[fitted & (y == c)], y[fitted & (y == c)], domain)
        helper.end_experience(domain)
        scores = helper.decision_function(F[held], domain)
        cols = np.searchsorted(helper.classes_, y[held])
        ok = cols < len(helper.classes_)
        ok[ok] &= helper.classes_[cols[ok]] == y[held][ok]
        rows = np.flatnonzero(held)
        own[rows[ok]] = scores[np.flatnonzero(ok), cols[ok]]
    return {int(c): np.sort(own[(y == c) & np.isfinite(own)]) for c in np.unique(y)}



def calibration_state(model: Model) -> dict[str, dict[str, np.ndarray]]:
    """Per domain ``classes``, ``counts`` and ``scores`` (every class's calibration scores,
    concatenated in class order) for ``unknown.safetensors``."""
    out = {}
    for name, table in model.calibration.items():
        keys = sorted(table)
        out[name] = {
            "classes": np.array(keys, dtype=np.int64),
            "counts": np.array([len(table[k]) for k in keys], dtype=np.int64),
            "scores": np.concatenate([np.zeros(0)] + [table[k] for k in keys]).astype(np.float64),
        }
    return out
