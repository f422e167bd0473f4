"""exFeCAM's pseudo-labelling of unlabeled rows, a mixin of
:class:`~clfusion_strategies.exfecam.ExFeCAM` (its module docstring gives the rule).

The ``exact`` mode holds what the gate lets through until the experience ends, then each class
takes only the ``pseudo_share`` of its experience's labeled row count that lie nearest its
labeled-only prototype (:func:`nearest_share`). Two failures at scarce labels (10% labeled,
av-digits, ``pool`` routing, docs/ssl.md) are what this answers:

* learned at once, every accepted row moved the prototypes the next batch was gated against,
  so a wrong row widened its class and let more wrong ones in;
* with a handful of labeled rows a class's held-out distances are wide, the gate lets nearly
  every candidate through (quantile 0.05 or 0.9: 216 or 254 rows of 1,134), and rows of classes
  not learned yet outnumber the labeled rows of the class they join.

Holding rows is the temporary buffer's bargain: they are the experience's own, kept as features
for its length only and never saved. A checkpoint is taken between experiences, when none is
held.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from clfusion_strategies.common.authors import paired_pseudo_labels
from clfusion_strategies.common.gate import distance_gate
from clfusion_strategies.common.prototypes import l2_normalize

from clfusion.core.strategy import check_features

#: by default a class takes at most this share of its experience's labeled row count in
#: pseudo-labels (``exact`` mode): ``clfusion tune`` on the validation split, 10% labeled,
#: 12 trials of (share 0-2, gate 0-0.9), best at 1.86-1.95, rounded (docs/ssl.md, "Scarce
#: labels")
DEFAULT_SHARE = 1.9

Key = tuple[str, int]


def nearest_share(
    labels: np.ndarray, distances: np.ndarray, labeled: dict[int, int], share: float
) -> np.ndarray:
    """Indices of the held rows each class keeps: per pseudo-label ``c``, its
    ``floor(share * labeled[c])`` rows of smallest distance to the class (ties by offer
    order), so pseudo-labels never outweigh a class's own labeled rows by more than
    ``share`` and the ones kept are those most like them."""
    kept = []
    for cls in np.unique(labels):
        rows = np.flatnonzero(labels == cls)
        count = int(np.floor(share * labeled.get(int(cls), 0)))
        kept.append(rows[np.argsort(distances[rows], kind="stable")[:count]])
    return np.sort(np.concatenate(kept)) if kept else np.zeros(0, dtype=np.int64)


class PseudoLabelling:
    """The unlabeled half of exFeCAM; it reads the strategy's ``buffer_``, ``_buffer_seen``,
    ``scorer_``, ``_features``, ``_learn``, ``_gate_limits``, ``finalise``, ``mode``,
    ``pseudo_share``, ``cosine_threshold`` and ``gate_quantile``."""

    @property
    def pseudo_share_in_force(self) -> float | None:
        """``pseudo_share``, else :data:`DEFAULT_SHARE` in ``exact`` mode; ``None`` in the
        other modes: every accepted row learned at once, the paper's rule."""
        if self.pseudo_share is not None:
            return float(self.pseudo_share)
        return DEFAULT_SHARE if self.mode == "exact" else None

    def partial_fit_unlabeled(self, X: Any, domain: str) -> np.ndarray:
        """Pseudo-label a batch by cosine similarity to the buffer, keep what the gate lets
        through and learn it, or hold it for :meth:`learn_held` (see the module docstring);
        returns the pseudo-labels, -1 where rejected."""
        X = check_features(X, n_features=self.scorer_.dim(domain) or self._dim(domain))
        keys = sorted(key for key in self.buffer_ if key[0] == domain)
        pseudo = np.full(X.shape[0], -1, dtype=np.int64)
        first = self._offered_rows
        self._offered_rows += X.shape[0]
        if not keys:
            return pseudo
        if self.mode == "authors":
            return self._authors_unlabeled(X, domain, keys, pseudo)
        refs = np.concatenate([self.buffer_[key] for key in keys])
        ref_labels = np.concatenate([np.full(len(self.buffer_[key]), key[1]) for key in keys])
        sims = l2_normalize(X) @ l2_normalize(refs).T  # (n, m): every pair at once
        best = np.argmax(sims, axis=1)
        candidate = ref_labels[best]
        take = sims[np.arange(X.shape[0]), best] >= self.cosine_threshold
        if self.gate_quantile > 0 and take.any():
            take &= self._passes_gate(X, candidate, domain, keys)
        pseudo[take] = candidate[take]
        if take.any():
            self._take(self._features(X[take]), pseudo[take], domain, first + np.flatnonzero(take))
        return pseudo

    def _take(self, rows: np.ndarray, labels: np.ndarray, domain: str, order: np.ndarray) -> None:
        """Learn accepted rows now, or (a share in force) hold them, with their offer order,
        and their distances to their class's labeled-only prototype, which stays what the
        gate scores against."""
        if self.pseudo_share_in_force is None:
            self._learn(rows, labels, domain)
            return
        self.finalise()
        dist, classes = self.scorer_.distances(rows, domain)
        mine = dist[np.arange(len(labels)), np.searchsorted(classes, labels)]
        self._held.setdefault(domain, []).append((rows, labels, mine, order))

    def learn_held(self) -> None:
        """Learn, per class, the held rows :func:`nearest_share` keeps, and drop the rest
        (called as the experience ends, before the buffer's counts are cleared); note per
        offered row what it was learned as (:meth:`kept_pseudo_labels`)."""
        self._kept = None
        if self.pseudo_share_in_force is not None:
            self._kept = np.full(self._offered_rows, -1, dtype=np.int64)
        for domain, parts in self._held.items():
            rows, labels, dist, order = (np.concatenate(p) for p in zip(*parts, strict=True))
            seen = {key[1]: n for key, n in self._buffer_seen.items() if key[0] == domain}
            kept = nearest_share(labels, dist, seen, self.pseudo_share_in_force or 0.0)
            if len(kept):
                self._learn(rows[kept], labels[kept], domain)
                self._kept[order[kept]] = labels[kept]
        self._held.clear()
        self._offered_rows = 0

    def kept_pseudo_labels(self) -> np.ndarray | None:
        """Per row offered in the experience that ended, its pseudo-label if it was learned,
        else -1; ``None`` where every accepted row was learned at once."""
        return self._kept

    def _authors_unlabeled(
        self, X: np.ndarray, domain: str, keys: list[Key], pseudo: np.ndarray
    ) -> np.ndarray:
        """The authors' rule: each buffered class takes the rows whose paired buffer row is
        similar enough (a row taken by two classes is returned with the later one, and counts
        for both); their sums wait for ``end_experience``."""
        refs = {key[1]: self.buffer_[key] for key in keys}
        taken = paired_pseudo_labels(X, refs, self._offered, self.cosine_threshold)
        self._offered += len(X)
        rows = self._features(X)
        for cls, mask in taken.items():
            self._pseudo.add((domain, cls), rows[mask])
            pseudo[mask] = cls
        return pseudo

    def _passes_gate(
        self, X: np.ndarray, candidate: np.ndarray, domain: str, keys: list[Key]
    ) -> np.ndarray:
        """Rows whose nearest prototype is their candidate, no farther than the candidate's
        held-out limit."""
        limits = self._gate_limits(keys)
        self.finalise()  # mid-experience, on purpose: the gate needs the current prototypes
        dist, cls = self.scorer_.distances(self._features(X), domain)
        return distance_gate(dist, cls, candidate, limits)
