"""FeTrIL (Petit et al., WACV 2023): feature translation for exemplar-free incremental learning.

The extractor is frozen; of a past class only its mean feature is kept. When an experience
ends, each past class of the domain gets pseudo-features made from the real features of the
new class whose mean is closest to the past class's mean (Euclidean distance between class
means, as the official code's ``pairwise_distances``; ``similarity=cosine`` is offered too), by
translation

    f_pseudo = f_new - mean_new + mean_past

and a one-vs-rest linear SVC over every class of the domain is retrained on the new classes'
real features plus the pseudo-features, all L2-normalised (``LinearSVC(C=1, tol=1e-4,
dual=False)`` as the official configuration). Each domain (modality) has its own class means
and classifier, as exFeCAM's prototypes.

Like FeCAM it is offline per experience: the experience's features are held between
``partial_fit`` calls and dropped when the experience ends; afterwards only the class means and
the SVC weights remain.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from clfusion_strategies.common.prototypes import l2_normalize

from clfusion.core.errors import UsageError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import LAYERS, POSITIVE, Options
from clfusion.core.strategy import (
    Strategy,
    check_features,
    check_labels,
    class_scores,
    flatten_state,
    parse_state,
)

SIMILARITIES = ("euclidean", "cosine")


def closest_new_class(
    past_mean: np.ndarray, new_means: dict[int, np.ndarray], similarity: str = "euclidean"
) -> int:
    """The new class whose mean is most similar to ``past_mean`` (ties: the smallest index)."""
    classes = sorted(new_means)
    means = np.stack([new_means[c] for c in classes])
    if similarity == "euclidean":
        score = -np.linalg.norm(means - past_mean, axis=1)
    else:
        score = l2_normalize(means) @ l2_normalize(past_mean[None, :])[0]
    return classes[int(np.argmax(score))]


def pseudo_features(
    new_features: dict[int, np.ndarray],
    past_means: dict[int, np.ndarray],
    similarity: str = "euclidean",
) -> tuple[np.ndarray, np.ndarray, dict[int, int]]:
    """Pseudo-features of every past class by geometric translation of a new class's features.

    Returns the pseudo-features, their (past) labels, and which new class each past class was
    translated from.
    """
    new_means = {c: f.mean(axis=0) for c, f in new_features.items()}
    dim = next(iter(new_features.values())).shape[1]
    xs, ys, source = [np.zeros((0, dim))], [np.zeros(0, dtype=np.int64)], {}
    for past in sorted(past_means):
        src = closest_new_class(past_means[past], new_means, similarity)
        source[past] = src
        xs.append(new_features[src] - new_means[src] + past_means[past])
        ys.append(np.full(len(new_features[src]), past, dtype=np.int64))
    return np.concatenate(xs), np.concatenate(ys), source


class FeTrIL(Strategy):
    """Class means plus a linear SVC per domain, retrained on real + translated features.

    Parameters:
        layers: how many of the extractor's last blocks form the feature (default 1).
        C: SVC regularisation (official configuration: 1.0).
        tol: SVC tolerance (official configuration: 1e-4).
        similarity: how the closest new class is chosen: ``euclidean`` (official) or
            ``cosine`` between class means.
    """

    name = "fetril"
    description = "FeTrIL: class means, pseudo-features by translation, linear SVC per domain"
    parameter_constraints = {
        "layers": LAYERS,
        "C": POSITIVE,
        "tol": POSITIVE,
        "similarity": Options(SIMILARITIES),
    }

    def __init__(
        self, layers: int = 1, C: float = 1.0, tol: float = 1e-4, similarity: str = "euclidean"
    ) -> None:
        self.layers = layers
        self.C = C
        self.tol = tol
        self.similarity = similarity
        #: (domain, class) -> (number of real samples, mean)
        self.means_: dict[tuple[str, int], tuple[int, np.ndarray]] = {}
        #: domain -> (classes, coef (n_classes x d), intercept)
        self.svc_: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.buffer_: dict[str, dict[int, list[np.ndarray]]] = {}
        #: what the last retraining used, for inspection: domain -> {past: new class}
        self.last_source_: dict[str, dict[int, int]] = {}

    def _dim(self, domain: str) -> int | None:
        for (dom, _), (_, mean) in self.means_.items():
            if dom == domain:
                return mean.shape[0]
        parts = self.buffer_.get(domain)
        return next(iter(parts.values()))[0].shape[1] if parts else None

    # -- learning -------------------------------------------------------------------------
    def partial_fit(self, X: Any, y: Any, domain: str) -> FeTrIL:
        X = check_features(X, n_features=self._dim(domain))
        y = check_labels(y, X.shape[0])
        table = self.buffer_.setdefault(domain, {})
        for cls in np.unique(y):
            table.setdefault(int(cls), []).append(X[y == cls])
        return self

    def training_set(self, domain: str) -> tuple[np.ndarray, np.ndarray, dict[int, int]]:
        """Real features of the buffered (new) classes plus pseudo-features of the domain's
        past classes, before normalisation: what the SVC of ``domain`` is retrained on."""
        new = {c: np.concatenate(parts) for c, parts in sorted(self.buffer_[domain].items())}
        past = {c: m for (d, c), (_, m) in self.means_.items() if d == domain and c not in new}
        X_new = np.concatenate(list(new.values()))
        y_new = np.concatenate([np.full(len(f), c, dtype=np.int64) for c, f in new.items()])
        if not past:
            return X_new, y_new, {}
        X_p, y_p, source = pseudo_features(new, past, self.similarity)
        return np.concatenate([X_new, X_p]), np.concatenate([y_new, y_p]), source

    def finalise(self) -> None:
        """Retrain the SVC of every domain with buffered rows and fold the rows into the class
        means (mid-experience, as if the experience ended here)."""
        for dom in list(self.buffer_):
            X, y, source = self.training_set(dom)
            self.last_source_[dom] = source
            self.svc_[dom] = self._fit_svc(l2_normalize(X), y)
            for cls, parts in self.buffer_[dom].items():
                rows = np.concatenate(parts)
                n_old, old = self.means_.get((dom, cls), (0, np.zeros(rows.shape[1])))
                n = n_old + len(rows)
                self.means_[(dom, cls)] = (n, (old * n_old + rows.sum(axis=0)) / n)
        self.buffer_.clear()

    @property
    def finalised(self) -> bool:
        return not self.buffer_

    def _fit_svc(self, X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from sklearn.svm import LinearSVC

        classes = np.unique(y)
        if classes.size == 1:  # nothing to separate: the one class always wins
            return classes, np.zeros((1, X.shape[1])), np.zeros(1)
        svc = LinearSVC(C=self.C, tol=self.tol, dual=False, multi_class="ovr")
        svc.fit(X, y)
        coef, intercept = svc.coef_, svc.intercept_
        if classes.size == 2:  # sklearn keeps one hyperplane; one-vs-rest of two is +-it
            coef, intercept = np.vstack([-coef, coef]), np.concatenate([-intercept, intercept])
        return classes, coef.astype(np.float64), intercept.astype(np.float64)

    # -- prediction -----------------------------------------------------------------------
    @property
    def classes_(self) -> np.ndarray:
        seen = {c for _, c in self.means_}
        return np.array(sorted(seen), dtype=np.int64)

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        self.check_finalised("predicting")
        if domain not in self.svc_:
            known = ", ".join(sorted(self.svc_)) or "none"
            raise UsageError(f"domain {domain!r} has not been learned (learned: {known})")
        classes, coef, intercept = self.svc_[domain]
        X = check_features(X, n_features=coef.shape[1])
        return class_scores(l2_normalize(X) @ coef.T + intercept, classes, self.classes_)

    # -- state ----------------------------------------------------------------------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        domains: dict[str, dict[str, np.ndarray]] = {}
        for (dom, cls), (n, mean) in self.means_.items():
            domains.setdefault(dom, {})[f"mean|{cls}"] = mean
            domains[dom][f"n|{cls}"] = np.array([n], dtype=np.int64)
        for dom, (classes, coef, intercept) in self.svc_.items():
            fields = domains.setdefault(dom, {})
            fields["svc|classes"] = classes.astype(np.int64)
            fields["svc|coef"], fields["svc|intercept"] = coef, intercept
        return flatten_state(domains)

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        domains, _ = parse_state(arrays)
        for dom, fields in domains.items():
            for name, value in fields.items():
                field, _, cls = name.partition("|")
                if field == "mean":
                    self.means_[(dom, int(cls))] = (int(fields[f"n|{cls}"][0]), value.copy())
            if "svc|classes" in fields:
                self.svc_[dom] = tuple(
                    fields[f"svc|{part}"].copy() for part in ("classes", "coef", "intercept")
                )


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [FeTrIL]
