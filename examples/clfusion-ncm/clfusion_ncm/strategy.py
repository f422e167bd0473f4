"""Nearest class mean: per domain and class, the running mean of its feature vectors.

It keeps a count and a sum per (domain, class), so it is exact online (any batch size or
order gives the same means) and two learners' models merge by adding them. It predicts the
class whose mean is nearest in Euclidean distance, after L2-normalising the features when
``normalize`` is true.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import Options
from clfusion.core.strategy import (
    Strategy,
    check_features,
    check_labels,
    class_scores,
    flatten_state,
    parse_state,
)


class NearestClassMean(Strategy):
    """Online nearest class mean per domain.

    Parameters:
        normalize: L2-normalise every feature vector before it is summed or scored.
    """

    name = "ncm"
    description = "nearest class mean per domain (clfusion-ncm example plugin)"
    parameter_constraints = {"normalize": Options((True, False))}

    def __init__(self, normalize: bool = True) -> None:
        self.normalize = normalize
        #: per domain, class index -> (count, sum of features)
        self.sums_: dict[str, dict[int, tuple[int, np.ndarray]]] = {}

    def _prepare(self, X: np.ndarray) -> np.ndarray:
        if not self.normalize:
            return X
        return X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)

    def partial_fit(self, X: np.ndarray, y: np.ndarray, domain: str) -> NearestClassMean:
        X = self._prepare(check_features(X))
        y = check_labels(y, X.shape[0])
        sums = self.sums_.setdefault(domain, {})
        for c in np.unique(y):
            n, total = sums.get(int(c), (0, np.zeros(X.shape[1])))
            sums[int(c)] = (n + int((y == c).sum()), total + X[y == c].sum(axis=0))
        return self

    @property
    def classes_(self) -> np.ndarray:
        return np.array(sorted({c for sums in self.sums_.values() for c in sums}), dtype=np.int64)

    def decision_function(self, X: np.ndarray, domain: str) -> np.ndarray:
        sums = self.sums_.get(domain, {})
        X = self._prepare(check_features(X))
        known = sorted(sums)
        if not known:
            return np.full((X.shape[0], len(self.classes_)), -np.inf)
        means = np.stack([sums[c][1] / sums[c][0] for c in known])
        distances = ((X[:, None, :] - means[None, :, :]) ** 2).sum(axis=2)
        return class_scores(-distances, known, self.classes_)

    def state_arrays(self) -> dict[str, np.ndarray]:
        domains = {
            domain: {
                "classes": np.array(sorted(sums), dtype=np.int64),
                "counts": np.array([sums[c][0] for c in sorted(sums)], dtype=np.int64),
                "sums": np.stack([sums[c][1] for c in sorted(sums)]),
            }
            for domain, sums in self.sums_.items()
        }
        return flatten_state(domains)

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        domains, _ = parse_state(arrays)
        self.sums_ = {
            domain: {
                int(c): (int(n), s)
                for c, n, s in zip(f["classes"], f["counts"], f["sums"], strict=True)
            }
            for domain, f in domains.items()
        }

    def merge(self, other: Strategy, classes: Mapping[int, int] | None = None) -> None:
        """Add counts and sums (exact); ``other``'s class ``c`` is this one's ``classes[c]``."""
        if not isinstance(other, NearestClassMean) or other.normalize != self.normalize:
            super().merge(other)  # the one-line refusal
        mapping = classes or {}
        for domain, sums in other.sums_.items():
            mine = self.sums_.setdefault(domain, {})
            for c, (n, total) in sums.items():
                n0, total0 = mine.get(mapping.get(c, c), (0, 0.0))
                mine[mapping.get(c, c)] = (n0 + n, total0 + total)


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [NearestClassMean]
