"""Vanilla FeCAM (Goswami et al., NeurIPS 2023), faithful to the published formulas.

Per (domain, class): mean and unbiased covariance of Tukey-transformed features, shrinkage
with the diagonal mean and the mean of the non-zero off-diagonal entries (gamma1 = gamma2 = 1 as
the official code applies it), correlation normalisation, Mahalanobis distance with the
pseudo-inverse between L2-normalised sample and mean, argmin. It is offline per experience: the
experience's features are kept until :meth:`FeCAM.end_experience`, then dropped.

On degenerate data the published shrinkage can be indefinite; this strategy keeps it so (that
is what a faithful baseline shows). The only guards are for 0/0: a one-sample class has a zero
covariance, and a zero variance is not divided by in the normalisation.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from clfusion.hookspecs import hookimpl
from clfusion.prototypes import (
    PrototypeScorer,
    normalize_cov,
    sample_covariance,
    shrink_published,
    tukey,
)
from clfusion.strategy import Strategy, check_features, check_labels


class FeCAM(Strategy):
    """Offline-per-experience FeCAM. Parameters as :class:`ExFeCAM`'s, without the modes."""

    name = "fecam"
    description = "vanilla FeCAM: offline per experience, published shrinkage, last layer"

    def __init__(
        self, layers: int = 1, beta: float = 0.5, gamma1: float = 1.0, gamma2: float = 1.0
    ) -> None:
        self.layers = layers
        self.beta = beta
        self.gamma1 = gamma1
        self.gamma2 = gamma2
        self.buffer_: dict[tuple[str, int], list[np.ndarray]] = {}
        self.scorer_ = PrototypeScorer()

    def partial_fit(self, X: Any, y: Any, domain: str) -> FeCAM:
        dim = self.scorer_.dim(domain)
        X = check_features(X, n_features=dim)
        y = check_labels(y, X.shape[0])
        for cls in np.unique(y):
            self.buffer_.setdefault((domain, int(cls)), []).append(X[y == cls])
        return self

    def end_experience(self, domain: str) -> None:
        for (dom, cls), parts in sorted(self.buffer_.items()):
            feats = tukey(np.concatenate(parts), self.beta)
            cov = shrink_published(sample_covariance(feats), self.gamma1, self.gamma2)
            inverse = np.linalg.pinv(normalize_cov(cov))
            self.scorer_.set(dom, cls, feats.mean(axis=0), inverse)
        self.buffer_.clear()

    @property
    def classes_(self) -> np.ndarray:
        return self.scorer_.classes()

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        if self.buffer_:
            self.end_experience(domain)
        X = check_features(X, n_features=self.scorer_.dim(domain))
        return self.scorer_.scores(X, domain, self.beta)

    def state_arrays(self) -> dict[str, np.ndarray]:
        if self.buffer_:
            self.end_experience("")
        return self.scorer_.arrays()

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.scorer_.load(arrays)


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [FeCAM]
