"""Saved prototype state read back must be whole before anything scores with it: a damaged
``strategy.safetensors`` is one ``DataError`` at loading, never a ``TypeError`` at the first
prediction (a class with a mean but no inverse covariance reached ``_stack`` that way)."""

from __future__ import annotations

import numpy as np
from clfusion_strategies.common.prototypes import PrototypeScorer

from clfusion.core.errors import DataError


def check_scorer(scorer: PrototypeScorer) -> None:
    """Per domain: every mean a 1-D float array of one width; every class with an inverse
    covariance factor of that width, or none with one."""
    for domain, table in scorer.means.items():
        means = list(table.values())
        shapes = {m.shape for m in means}
        if len(shapes) != 1 or means[0].ndim != 1 or not all(_floating(m) for m in means):
            raise DataError(f"domain {domain!r}: the {scorer.field} arrays are not one width")
        dim = means[0].shape[0]
        factors = [scorer.factors.get(domain, {}).get(c) for c in table]
        if any(f is None for f in factors) and any(f is not None for f in factors):
            raise DataError(f"domain {domain!r}: some classes lack their inverse covariance")
        if not all(f is None or _factor_fits(f, dim) for f in factors):
            raise DataError(f"domain {domain!r}: an inverse covariance factor is damaged")


def _floating(array: np.ndarray) -> bool:
    return np.issubdtype(array.dtype, np.floating)


def _factor_fits(factor: tuple[np.ndarray, ...], dim: int) -> bool:
    """``(W, signs[, inv_diag])`` with ``W`` (dim, r), ``signs`` (r,), ``inv_diag`` (dim,)."""
    weights, signs = factor[0], factor[1]
    return (
        weights.ndim == 2
        and weights.shape[0] == dim
        and signs.shape == (weights.shape[1],)
        and (len(factor) == 2 or np.shape(factor[2]) == (dim,))
    )
