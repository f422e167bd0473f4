"""Vanilla FeCAM (Goswami et al., NeurIPS 2023) as its official code computes it.

Read from dipamgoswami/FeCAM (``models/fecam.py``, ``models/base.py``,
``utils/maha_utils.py``, ``exps/FeCAM_cifar100.json``), per (domain, class):

* mean: the mean of the **raw** features (``_build_protos``); Tukey's transform is applied to
  that mean only when scoring (``_mahalanobis``), so the prototype is ``tukey(mean(x))``, not
  ``mean(tukey(x))`` (Avalanche's ``FeCAMClassifier`` takes the latter).
* covariance: ``np.cov`` (unbiased) of the Tukey-transformed raw features (``compute_new_cov``),
  shrunk with the diagonal mean and the mean of the non-zero off-diagonal entries
  (alpha1 = alpha2 = 1) **twice** (once in ``compute_new_cov``, again in ``_train``), then
  normalised to ``cov / (sd sd^T)`` (``normalize_cov``).
* distance: the test feature is L2-normalised, Tukey-transformed, and both it and the
  Tukey-transformed mean are L2-normalised again (``_eval_maha``, ``_mahalanobis``); the
  distance uses ``torch.linalg.pinv`` of the normalised matrix (SVD, default tolerance), argmin.
* first task (``_cur_task == 0``): no covariance and no Tukey: the distance is the Euclidean
  one between the L2-normalised feature and the L2-normalised weight of the trained cosine
  linear head (``_init_protos``). clfusion has no head, so the closest faithful thing is the
  class mean of raw features, which is exactly what the official code writes into that head
  for every later task (``_update_fc``): while only one experience has been learned, this
  strategy scores by nearest-class-mean on L2-normalised features; from the second experience
  on (any domain: the official task counter is global) by the Mahalanobis distance above.
  The covariances are computed in the first task too and used from the second on.

clfusion's Tukey keeps the sign (``torch.pow`` would give NaN on the negative features of a
LeakyReLU extractor; on non-negative features the two agree). The feature is the extractor's
last block (``layers=1``), as FeCAM uses the penultimate-layer embedding.

On degenerate data the published shrinkage can be indefinite; this strategy keeps it so (that
is what a faithful baseline shows). The only guards are for 0/0: a one-sample class has a zero
covariance, and a zero variance is not divided by in the normalisation. It is offline per
experience: the experience's features are kept until :meth:`FeCAM.end_experience`, then
dropped.

Merging (:meth:`FeCAM.merge`, ``clfusion merge``): two models' prototypes are united where no
(domain, class) is in both, which is exact. Where both learned one, an exact merge would need
each side's row count, raw mean and unshrunk covariance of the Tukey-transformed rows; FeCAM
keeps only the raw mean and the pseudo-inverse of the twice-shrunk, normalised covariance
(shrinkage, normalisation by the standard deviations and ``pinv`` cannot be undone), so that is
refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from clfusion_strategies.common.prototypes import (
    PrototypeScorer,
    l2_normalize,
    normalize_cov,
    official_pinv,
    sample_covariance,
    shrink_official,
    tukey,
    unique_nbytes,
)
from clfusion_strategies.common.state_checks import check_scorer

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import LAYERS, NON_NEGATIVE
from clfusion.core.strategy import (
    Strategy,
    check_features,
    check_labels,
    flatten_state,
    parse_state,
)

TASKS_KEY = "tasks"


class FeCAM(Strategy):
    """Offline-per-experience FeCAM.

    Parameters:
        layers: extractor blocks that form the feature (FeCAM: the last one).
        beta: Tukey exponent (official: 0.5).
        gamma1, gamma2: the official ``alpha1``/``alpha2`` shrinkage weights (1 and 1).
    """

    name = "fecam"
    description = "vanilla FeCAM as the official code: offline per experience, shrunk twice"
    parameter_constraints = {
        "layers": LAYERS,
        "beta": NON_NEGATIVE,
        "gamma1": NON_NEGATIVE,
        "gamma2": NON_NEGATIVE,
    }

    def __init__(
        self, layers: int = 1, beta: float = 0.5, gamma1: float = 1.0, gamma2: float = 1.0
    ) -> None:
        self.layers = layers
        self.beta = beta
        self.gamma1 = gamma1
        self.gamma2 = gamma2
        self.buffer_: dict[tuple[str, int], list[np.ndarray]] = {}
        self.tasks_ = 0  # experiences ended (the official ``_cur_task + 1``)
        self.scorer_ = PrototypeScorer()  # tukey(mean of raw) and pinv of the processed cov
        self.ncm_ = PrototypeScorer("rawmean")  # mean of raw features, identity metric
        self._built: set[tuple[str, int]] = set()

    def partial_fit(self, X: Any, y: Any, domain: str) -> FeCAM:
        dim = self.scorer_.dim(domain) or self._pending_dim(domain)
        X = check_features(X, n_features=dim)
        y = check_labels(y, X.shape[0])
        for cls in np.unique(y):
            key = (domain, int(cls))
            self.buffer_.setdefault(key, []).append(X[y == cls])
            self._built.discard(key)
        return self

    def _pending_dim(self, domain: str) -> int | None:
        for (dom, _), parts in self.buffer_.items():
            if dom == domain:
                return parts[0].shape[1]
        return None

    def finalise(self) -> None:
        """Prototypes of the classes buffered in this experience (kept buffered: a prediction
        in the middle of an experience must not lose its rows)."""
        for key in sorted(set(self.buffer_) - self._built):
            raw = np.concatenate(self.buffer_[key])
            cov = sample_covariance(tukey(raw, self.beta))
            cov = shrink_official(cov, self.gamma1, self.gamma2)
            mean = raw.mean(axis=0)
            self.scorer_.set(*key, tukey(mean, self.beta), official_pinv(normalize_cov(cov)))
            self.ncm_.set(*key, mean, None)
            self._built.add(key)

    @property
    def finalised(self) -> bool:
        return not set(self.buffer_) - self._built

    def end_experience(self, domain: str) -> None:
        self.finalise()
        self.buffer_.clear()
        self._built.clear()
        self.tasks_ += 1

    @property
    def classes_(self) -> np.ndarray:
        return self.scorer_.classes()

    def _first_task(self) -> bool:
        return self.tasks_ + (1 if self.buffer_ else 0) <= 1

    def _transform(self, X: np.ndarray) -> np.ndarray:
        """The official test-time order: L2-normalise, then Tukey (the scorer normalises
        again)."""
        return tukey(l2_normalize(X), self.beta)

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        self.check_finalised("predicting")
        X = check_features(X, n_features=self.scorer_.dim(domain))
        if self._first_task():
            return self.ncm_.scores(X, domain, l2_normalize)
        return self.scorer_.scores(X, domain, self._transform)

    def state_arrays(self) -> dict[str, np.ndarray]:
        # a model saved mid-experience (after finalise) counts the experience as learned
        tasks = self.tasks_ + (1 if self.buffer_ else 0)
        domains = self.scorer_.state()
        for domain, fields in self.ncm_.state().items():
            domains.setdefault(domain, {}).update(fields)
        return flatten_state(domains, {TASKS_KEY: np.array([tasks], dtype=np.int64)})

    def memory_bytes(self) -> int:
        """Bytes held: the saved state and the scorers' stacked copies (the factors are views
        of them once a domain has been scored), each buffer counted once."""
        arrays = [*self.state_arrays().values(), *self.scorer_.workspace(), *self.ncm_.workspace()]
        return unique_nbytes(arrays)

    def merge(self, other: Strategy, classes: Mapping[int, int] | None = None) -> None:
        """The union of the two models' prototypes, where no (domain, class) is in both: a
        prototype depends only on its class's rows of the experience that learned it, so the
        union (and the experiences counted together) is what one learner that learned both
        models' experiences holds. Where both learned a class in a domain, no exact merge is
        possible from what FeCAM keeps (module docstring, ``docs/model.md``): refused."""
        from clfusion.core.errors import UsageError

        if not isinstance(other, FeCAM) or other.get_params() != self.get_params():
            raise UsageError("fecam models merge only with a fecam model of the same parameters")
        self.check_finalised("merging")
        other.check_finalised("merging")
        mapping = classes or {}
        both = sorted(
            f"{domain} {cls}"
            for domain, table in other.scorer_.means.items()
            for cls in table
            if mapping.get(cls, cls) in self.scorer_.means.get(domain, {})
        )
        if both:
            raise UsageError(
                f"fecam models cannot be merged where both learned a class in a domain "
                f"({', '.join(both[:5])}{', ...' if len(both) > 5 else ''}): FeCAM keeps per "
                "class its mean and its shrunk, normalised, pseudo-inverted covariance, not the "
                "row count or raw covariance the rows of both would need"
            )
        for mine, theirs in ((self.scorer_, other.scorer_), (self.ncm_, other.ncm_)):
            for domain, table in theirs.means.items():
                for cls, mean in table.items():
                    mine.set_factor(
                        domain, mapping.get(cls, cls), mean, theirs.factors[domain][cls]
                    )
        self.tasks_ += other.tasks_

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        domains, shared = parse_state(arrays)
        self.scorer_.load(domains)
        self.ncm_.load(domains)
        check_scorer(self.scorer_)
        check_scorer(self.ncm_)
        self.tasks_ = int(shared[TASKS_KEY][0])


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [FeCAM]
