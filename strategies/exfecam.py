"""exFeCAM: FeCAM made online, batch-wise and per domain (the paper's method).

Nothing of the data is kept after an experience: each (domain, class) prototype is a running
summary. Two update modes:

* ``exact`` (default): streaming sufficient statistics (count, mean, scatter), so the
  prototypes equal offline FeCAM's on the same data for any batch size or order.
* ``paper``: the paper's rule: a new class stores the batch prototype, a seen class averages the
  stored prototype with the batch's (mean and processed covariance), giving recent batches more
  weight.

Covariances use :func:`~clfusion.prototypes.shrink_definite`, which cannot become indefinite on
degenerate robot data (dead channels, fewer samples than dimensions, one-sample classes), where
the published shrinkage lets negative distances win every argmin.

Pseudo-labelling (the paper's semi-supervised part): during an experience a few labeled
feature vectors per class (``buffer_per_class``, a seeded reservoir sample over the batches, so
it stays online) sit in a temporary buffer. Each unlabeled feature is compared with every
buffered one by cosine similarity (one batched matrix product); at or above ``threshold`` it
takes the label of the most similar buffered feature and updates that class's prototype by the
same rule as labeled data. The buffer is emptied when the experience ends and is never part of
the saved state, so no raw feature outlives its experience.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from clfusion.errors import UsageError
from clfusion.hookspecs import hookimpl
from clfusion.prototypes import (
    PrototypeScorer,
    RunningMoments,
    definite_inverse,
    l2_normalize,
    normalize_cov,
    parse_state_key,
    sample_covariance,
    shrink_definite,
    state_key,
    tukey,
)
from clfusion.strategy import Strategy, check_features, check_labels

MODES = ("exact", "paper")


class ExFeCAM(Strategy):
    """Online Gaussian prototypes per (domain, class), Mahalanobis argmin.

    Parameters:
        mode: ``exact`` or ``paper`` (see the module docstring).
        layers: how many of the extractor's last blocks form the feature (intra-layer feature
            representation); read by the runner when it extracts features.
        beta: Tukey exponent (FeCAM: 0.5).
        gamma1, gamma2: shrinkage weights of the diagonal and off-diagonal means (FeCAM's
            official code uses 1 and 1).
        floor: smallest eigenvalue kept, relative to the mean variance.
        threshold: cosine similarity at or above which an unlabeled feature is pseudo-labeled.
        buffer_per_class: labeled features per class of the current experience kept for
            pseudo-labelling (0 turns pseudo-labelling off: every unlabeled row is rejected).
        seed: seed of the buffer's reservoir sampling.
    """

    name = "exfecam"
    description = "exFeCAM: online batch-wise FeCAM per domain with intra-layer features"
    online = True

    def __init__(
        self,
        mode: str = "exact",
        layers: int = 2,
        beta: float = 0.5,
        gamma1: float = 1.0,
        gamma2: float = 1.0,
        floor: float = 1e-4,
        threshold: float = 0.8,
        buffer_per_class: int = 10,
        seed: int = 0,
    ) -> None:
        self.mode = mode
        self.layers = layers
        self.beta = beta
        self.gamma1 = gamma1
        self.gamma2 = gamma2
        self.floor = floor
        self.threshold = threshold
        self.buffer_per_class = buffer_per_class
        self.seed = seed
        if mode not in MODES:
            raise UsageError(f"exfecam mode must be one of {', '.join(MODES)}, got {mode!r}")
        if int(layers) < 1:
            raise UsageError(f"exfecam layers must be at least 1, got {layers!r}")
        if (
            isinstance(threshold, bool)
            or not isinstance(threshold, (int, float))
            or not -1.0 <= float(threshold) <= 1.0
        ):
            raise UsageError(
                f"exfecam threshold is a cosine similarity in [-1, 1], got {threshold!r}"
            )
        if (
            isinstance(buffer_per_class, bool)
            or not isinstance(buffer_per_class, int)
            or buffer_per_class < 0
        ):
            raise UsageError(
                f"exfecam buffer_per_class must be a whole number >= 0, got {buffer_per_class!r}"
            )
        if not isinstance(seed, int):
            raise UsageError(f"exfecam seed must be an integer, got {seed!r}")
        self.moments_: dict[tuple[str, int], RunningMoments] = {}
        self.paper_: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}
        self.scorer_ = PrototypeScorer()
        self._dirty: set[tuple[str, int]] = set()
        # the temporary pseudo-labelling buffer: raw labeled features of the current
        # experience per (domain, class), and how many rows each reservoir has seen
        self.buffer_: dict[tuple[str, int], np.ndarray] = {}
        self._buffer_seen: dict[tuple[str, int], int] = {}
        self._rng = np.random.default_rng(seed)

    # -- learning -------------------------------------------------------------------------
    def _process(self, cov: np.ndarray) -> np.ndarray:
        return normalize_cov(shrink_definite(cov, self.gamma1, self.gamma2, self.floor))

    def partial_fit(self, X: Any, y: Any, domain: str) -> ExFeCAM:
        X = check_features(X, n_features=self.scorer_.dim(domain) or self._dim(domain))
        y = check_labels(y, X.shape[0])
        self._remember(X, y, domain)
        self._learn(tukey(X, self.beta), y, domain)
        return self

    def _remember(self, X: np.ndarray, y: np.ndarray, domain: str) -> None:
        """Reservoir-sample labeled rows into the buffer (Vitter's algorithm R per class), so
        every labeled row of the experience is equally likely to be a reference, whatever the
        batching, without holding more than ``buffer_per_class`` rows per class."""
        k = self.buffer_per_class
        if k == 0:
            return
        for row, cls in zip(X, y, strict=True):
            key = (domain, int(cls))
            seen = self._buffer_seen.get(key, 0)
            if seen < k:
                buf = self.buffer_.get(key)
                self.buffer_[key] = row[None] if buf is None else np.vstack([buf, row])
            else:
                j = int(self._rng.integers(0, seen + 1))
                if j < k:
                    self.buffer_[key][j] = row
            self._buffer_seen[key] = seen + 1

    def partial_fit_unlabeled(self, X: Any, domain: str) -> np.ndarray:
        """Pseudo-label a batch by cosine similarity to the buffer and learn the accepted rows
        (see the module docstring); returns the pseudo-labels, -1 where rejected."""
        X = check_features(X, n_features=self.scorer_.dim(domain) or self._dim(domain))
        keys = sorted(key for key in self.buffer_ if key[0] == domain)
        pseudo = np.full(X.shape[0], -1, dtype=np.int64)
        if not keys:
            return pseudo
        refs = np.concatenate([self.buffer_[key] for key in keys])
        ref_labels = np.concatenate([np.full(len(self.buffer_[key]), key[1]) for key in keys])
        sims = l2_normalize(X) @ l2_normalize(refs).T  # (n, m): every pair at once
        best = np.argmax(sims, axis=1)
        take = sims[np.arange(X.shape[0]), best] >= self.threshold
        pseudo[take] = ref_labels[best[take]]
        if take.any():
            self._learn(tukey(X[take], self.beta), pseudo[take], domain)
        return pseudo

    def _learn(self, Xt: np.ndarray, y: np.ndarray, domain: str) -> None:
        """The prototype update of one batch of Tukey-transformed rows (labeled or
        pseudo-labeled alike)."""
        for cls in np.unique(y):
            key = (domain, int(cls))
            rows = Xt[y == cls]
            if self.mode == "exact":
                self.moments_.setdefault(key, RunningMoments(rows.shape[1])).update(rows)
            else:
                mean_b = rows.mean(axis=0)
                cov_b = self._process(sample_covariance(rows))
                if key in self.paper_:
                    mean_old, cov_old = self.paper_[key]
                    self.paper_[key] = ((mean_old + mean_b) / 2, (cov_old + cov_b) / 2)
                else:
                    self.paper_[key] = (mean_b, cov_b)
            self._dirty.add(key)

    def _dim(self, domain: str) -> int | None:
        store = self.moments_ if self.mode == "exact" else self.paper_
        for (dom, _), value in store.items():
            if dom == domain:
                return (
                    value.mean.shape[0] if isinstance(value, RunningMoments) else value[0].shape[0]
                )
        return None

    def prototype(self, domain: str, cls: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean and processed (shrunk, normalised) covariance of one class in one domain."""
        key = (domain, cls)
        if self.mode == "exact":
            moments = self.moments_[key]
            return moments.mean.copy(), self._process(moments.covariance())
        return self.paper_[key]

    def end_experience(self, domain: str) -> None:
        """Discard the pseudo-labelling buffer, and invert the covariances that changed, once,
        instead of at every prediction."""
        self.buffer_.clear()
        self._buffer_seen.clear()
        self._finalise()

    def _finalise(self) -> None:
        """Invert the covariances that changed since the last call."""
        for key in sorted(self._dirty):
            mean, cov = self.prototype(*key)
            self.scorer_.set(key[0], key[1], mean, definite_inverse(cov))
        self._dirty.clear()

    # -- prediction -----------------------------------------------------------------------
    @property
    def classes_(self) -> np.ndarray:
        return self.scorer_.classes()

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        if self._dirty:  # predicting mid-experience: the buffer stays
            self._finalise()
        X = check_features(X, n_features=self.scorer_.dim(domain))
        return self.scorer_.scores(X, domain, self.beta)

    # -- state ----------------------------------------------------------------------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        if self._dirty:
            self._finalise()
        out = self.scorer_.arrays()
        for (domain, cls), moments in self.moments_.items():
            out[state_key(domain, cls, "n")] = np.array([moments.n], dtype=np.int64)
            out[state_key(domain, cls, "m2")] = moments.m2
        for (domain, cls), (_, cov) in self.paper_.items():
            out[state_key(domain, cls, "cov")] = cov
        return out

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.scorer_.load(arrays)
        for key, value in arrays.items():
            domain, cls, field = parse_state_key(key)
            mean = arrays[state_key(domain, cls, "mean")]
            if field == "m2":
                moments = RunningMoments(mean.shape[0])
                moments.n = int(arrays[state_key(domain, cls, "n")][0])
                moments.mean, moments.m2 = mean.copy(), value.copy()
                self.moments_[(domain, cls)] = moments
            elif field == "cov":
                self.paper_[(domain, cls)] = (mean.copy(), value.copy())


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [ExFeCAM]
