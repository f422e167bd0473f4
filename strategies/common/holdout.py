"""What exFeCAM's exact statistics give a row held out of them: the gate's held-out distance
limits and the fusion's held-out scores. A class's moments minus some of its rows
(:meth:`~clfusion_strategies.common.prototypes.RunningMoments.without`) are exactly the moments
of a learner that never saw them, pooled scatter included, so no row has to be kept beyond the
ones the caller holds (the experience's buffer, or the runner's own training rows)."""

from __future__ import annotations

from typing import Any

import numpy as np
from clfusion_strategies.common.gate import calibrated_limit
from clfusion_strategies.common.prototypes import RunningMoments, mahalanobis

from clfusion.core.strategy import check_features, check_labels


class HoldOut:
    """A mixin of :class:`~clfusion_strategies.exfecam.ExFeCAM`: it reads the strategy's
    ``moments_``, ``buffer_``, ``_features``, ``_pooled``, ``_exact_prototype`` and
    ``_inverse``."""

    def _gate_limits(self, keys: list[tuple[str, int]]) -> dict[int, float]:
        """Per buffered class, the gate quantile of its buffered rows' distances to the
        class's statistics without them (two halves, each held out once). Cached for the
        experience: labeled learning is over when the unlabeled rows come."""
        if self._limits is not None and self._limits[0] == keys:
            return self._limits[1]
        limits = {}
        for key in keys:
            rows = self._features(self.buffer_[key])
            held_out = []
            for half in (rows[0::2], rows[1::2]):
                rest = self.moments_[key].without(half)
                if len(half) and rest.n >= 2:
                    pooled = self._pooled_without(key, rest)
                    cov, _ = self._exact_prototype(rest, pooled)
                    inverse = self._inverse(cov)
                    held_out.append(mahalanobis(half, rest.mean[None], inverse[None])[:, 0])
            found = np.concatenate(held_out) if held_out else np.zeros(0)
            limits[key[1]] = calibrated_limit(found, self.gate_quantile)
        self._limits = (keys, limits)
        return limits

    def _pooled_without(
        self, key: tuple[str, int], rest: RunningMoments
    ) -> tuple[np.ndarray, int] | None:
        """The domain's pooled scatter with class ``key``'s moments replaced by ``rest``
        (the class without held-out rows), so held-out rows are out of the pool too."""
        pooled = self._pooled(key[0])
        if pooled is None:
            return None
        scatter, dof = pooled
        full = self.moments_[key]
        if full.n >= 2:
            scatter, dof = scatter - full.m2, dof - (full.n - 1)
        return scatter + rest.m2, dof + rest.n - 1

    def held_out_scores(self, X: Any, y: Any, domain: str) -> np.ndarray:
        """:meth:`decision_function` of rows this model learned, each row's own-class score
        from its class's statistics without the half of the class's given rows it is in
        (:meth:`RunningMoments.without`, out of the pool too; the gate's two halves), so the
        fusion's temperature sees what a new row of the class gets. Exact mode only (the
        other modes keep no statistics to take rows out of: in-sample). The other classes'
        columns are the model's own: their prototypes never held these rows."""
        scores = np.array(self.decision_function(X, domain), dtype=np.float64)
        if self.mode != "exact":
            return scores
        y = check_labels(y, scores.shape[0])
        rows = self._features(check_features(X))
        columns = {int(c): j for j, c in enumerate(self.classes_)}
        for cls in np.unique(y):
            key = (domain, int(cls))
            mine = np.flatnonzero(y == cls)
            for half in (mine[0::2], mine[1::2]):
                rest = self.moments_[key].without(rows[half]) if key in self.moments_ else None
                if len(half) and rest is not None and rest.n >= 2:
                    cov, _ = self._exact_prototype(rest, self._pooled_without(key, rest))
                    inverse = self._inverse(cov)[None]
                    own = mahalanobis(rows[half], rest.mean[None], inverse)[:, 0]
                    scores[half, columns[int(cls)]] = -own
        return scores
