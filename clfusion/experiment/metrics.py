"""Continual-learning metrics, all in percent.

a_t: accuracy after experience t of a domain on that domain's test samples of every class seen
so far in it; A_T: mean of a_t over a domain's experiences; A_D: mean of A_T over domains (the
paper's Eq. 1). The accuracy matrix R[i, j] is the accuracy on experience j's test samples after
learning experience i (NaN for j > i); forgetting of experience j is the largest drop from its
best earlier accuracy to its accuracy at the end of the stream.

Transfer (Lopez-Paz & Ranzato, 2017, over one domain's own accuracy matrix, see
``docs/results.md``): :func:`backward_transfer` (BWT) and :func:`forward_transfer` (FWT, which
needs a reference accuracy per experience). At the end of the stream:
:func:`confusion_matrix` and :func:`per_class_accuracy` on a domain's test rows. The metric
plugins (``metrics/``, entry-point group ``clfusion.metrics``) compute their values with these.
"""

from __future__ import annotations

import numpy as np


def accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    return float(100.0 * np.mean(y_true == y_pred)) if len(y_true) else float("nan")


def forgetting(matrix: np.ndarray) -> np.ndarray:
    """Per experience (all but the last): max over rows i in [j, T-1) of R[i, j] minus R[T-1, j]."""
    last = matrix.shape[0] - 1
    out = []
    for j in range(last):
        best = np.nanmax(matrix[j:last, j])
        out.append(best - matrix[last, j])
    return np.array(out)


def mean_std(values: list[float]) -> dict[str, float]:
    """Mean and sample standard deviation (0 for one value) over seeds."""
    arr = np.asarray(values, dtype=float)
    std = float(np.std(arr, ddof=1)) if arr.size > 1 else 0.0
    return {"mean": float(np.mean(arr)), "std": std}


def backward_transfer(matrix: np.ndarray) -> float:
    """Lopez-Paz & Ranzato's (2017) BWT of a square accuracy matrix of ``T`` experiences:
    the mean over ``j < T - 1`` of ``R[T-1, j] - R[j, j]``, each experience weighted alike
    (whatever its number of test rows), the last row being the end of this matrix's stream.
    Terms with an undefined cell (an experience without test rows) are left out; NaN when no
    term is defined (fewer than two experiences)."""
    matrix = np.asarray(matrix, dtype=float)
    last = matrix.shape[0] - 1
    if last < 1:
        return float("nan")
    terms = matrix[last, :last] - np.diag(matrix)[:last]
    return finite_mean(terms)


def domain_blocks(matrix: np.ndarray, domains: list[str]) -> dict[str, np.ndarray]:
    """Each domain's own accuracy matrix: the rows and columns of its experiences, where
    ``domains[i]`` is the domain of the stream's ``i``-th learned experience (in stream order).
    The one slicing BWT is computed on, from the evaluator's matrix (the ``bwt`` metric) as
    from a results file's stored one (the comparison table of a schema-1 file)."""
    matrix = np.asarray(matrix, dtype=float)
    blocks = {}
    for domain in dict.fromkeys(domains):
        idx = [i for i, d in enumerate(domains) if d == domain]
        blocks[domain] = matrix[np.ix_(idx, idx)]
    return blocks


def backward_transfer_by_domain(matrix: np.ndarray, domains: list[str]) -> dict[str, float]:
    """:func:`backward_transfer` of each domain's block (:func:`domain_blocks`)."""
    return {d: backward_transfer(b) for d, b in domain_blocks(matrix, domains).items()}


def forward_transfer(before: np.ndarray, reference: np.ndarray) -> float:
    """Lopez-Paz & Ranzato's (2017) FWT: the mean over ``j >= 1`` of ``before[j] -
    reference[j]``, where ``before[j]`` is the accuracy on experience ``j``'s test rows just
    before it is learned (``R[j-1, j]``) and ``reference[j]`` what a reference learner scores
    on them (their ``b_j``). Undefined terms are left out; NaN when none is defined."""
    terms = np.asarray(before, dtype=float)[1:] - np.asarray(reference, dtype=float)[1:]
    return finite_mean(terms)


def finite_mean(values: np.ndarray) -> float:
    """Mean of the finite values, NaN when there is none (no warning)."""
    arr = np.asarray(values, dtype=float)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else float("nan")


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """Counts, ``(n_classes, n_classes)``: row = true class, column = predicted class, so row
    ``c`` sums to the number of test rows of class ``c``. A prediction that is not a class
    index (``0 <= p < n_classes``) is counted in no column."""
    y_true = np.asarray(y_true, dtype=np.int64)
    y_pred = np.asarray(y_pred, dtype=np.int64)
    ok = (y_pred >= 0) & (y_pred < n_classes) & (y_true >= 0) & (y_true < n_classes)
    flat = y_true[ok] * n_classes + y_pred[ok]
    return np.bincount(flat, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def per_class_accuracy(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """Per class index, the accuracy on its test rows (percent), NaN for a class without any:
    the diagonal of :func:`confusion_matrix` over its row sums."""
    counts = confusion_matrix(y_true, y_pred, n_classes)
    rows = np.bincount(np.asarray(y_true, dtype=np.int64), minlength=n_classes)[:n_classes]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(rows > 0, 100.0 * np.diag(counts) / np.maximum(rows, 1), np.nan)


def summary_over_seeds(values: list) -> object:
    """Each number of per-seed values of one shape (nested dicts and lists of numbers) as
    ``{"mean", "std"}`` over the seeds where it is defined (:func:`mean_std`; ``None`` for
    both where no seed defines it): what a metric's per-seed values become in results.json."""
    first = values[0]
    if isinstance(first, dict):
        return {k: summary_over_seeds([v[k] for v in values]) for k in first}
    if isinstance(first, (list, tuple)):
        return [summary_over_seeds([v[i] for v in values]) for i in range(len(first))]
    defined = [float(v) for v in values if v is not None and np.isfinite(float(v))]
    return mean_std(defined) if defined else {"mean": None, "std": None}
