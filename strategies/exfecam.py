"""exFeCAM: FeCAM made online, batch-wise and per domain (the paper's method).

Nothing of the data outlives its experience; three update modes:

* ``exact`` (default): streaming sufficient statistics (count, mean, scatter), so each
  prototype equals what the estimator gives offline on all the class's rows, for any batch
  size or order (a lossless improvement of the paper's rule), kept as a thin factor or a
  packed triangle (:class:`~clfusion_strategies.common.prototypes.RunningMoments`), and for
  prediction a float32 factor of the inverse (:meth:`ExFeCAM._factor`).
* ``paper``: a new class stores the batch prototype, a seen class averages the stored one with
  the batch's (mean and processed covariance), giving recent batches more weight.
* ``authors``: the procedure of the authors' published code (github.com/nilay121/
  Multimodal-Fusion-using-CL, ``train_test.py`` and ``utility.py``; docs/strategies.md cites
  each rule): rows L2-normalised before any statistic, no Tukey transform; a new class stores
  the mean and the covariance of its first batch (of at least two rows) shrunk once with
  gamma2 = 0 (``utility.shrink_cov``: ``cov + gamma1 * V1 * I``), normalised and
  pseudo-inverted; a seen class only averages its mean with the batch's, the covariance stays
  the first batch's (``prototype_training`` updates ``cov_mat`` but never ``shrink_cov_mat``);
  the mean is not re-normalised. Pseudo-labelling as :mod:`~clfusion_strategies.common.authors`:
  a buffer of one random row per labeled batch, at most 6 a class; buffer row i paired with
  unlabeled row i; threshold 0.6 (their ``random`` protocol; pass ``threshold=0.55`` for
  ``--ssl unseen``, their ``unique``); the accepted rows of a class update its mean once, when
  the experience ends. ``beta``, ``gamma2``, ``shrinkage`` and ``floor`` are fixed by the mode
  and must be left unset.

Covariance estimate (``exact``/``paper``):
:func:`~clfusion_strategies.common.prototypes.shrink_definite`
(FeCAM's shrinkage that cannot become indefinite on degenerate robot data), correlation
normalisation, and with ``shrinkage="oas"`` (default) a blend of the result towards the
identity by the OAS intensity of the class's sample correlation matrix and row count
(:func:`~clfusion_strategies.common.prototypes.oas_intensity`). Where rows are few or most features
are
constant within the class, the sample correlations carry no information and the intensity
reaches 1: the distance becomes nearest-class-mean's instead of falling below it; where rows
are plentiful the intensity is small and FeCAM's gain is kept. The intensity needs only the
correlation matrix and ``n``, which the streaming statistics hold exactly, so ``exact`` stays
online and exact. ``shrinkage="fixed"`` is the estimator without the blend.

The unit space and pooling (``exact`` mode, the default; issue 32, docs/strategies.md). With
``space="unit"`` the moments are of the L2-normalised Tukey rows, the rows the distance is
taken between, and a covariance is divided by its mean variance instead of turned into a
correlation matrix, so the metric keeps which directions vary little within the classes and
every class's metric has the same trace; each class's covariance is blended with its domain's
pooled one, ``(1 - a) S_c + a S_pooled`` (:mod:`~clfusion_strategies.common.pooling`: ``a`` is
``pool``, unset ``d / (d + n_c - 1)``), so a class of few rows (icub-grasp: about 15 in 1024
dimensions) borrows its domain's shape; the pooled scatter is a sum of the moments, exact and
never saved. The price: a feature constant within a class becomes ``value / |x|`` on the unit
sphere, and on such data the metric can fall below nearest-class-mean. ``space="tukey"`` is
FeCAM's space and correlation scale, where ``pool`` defaults to 0 (the estimate before pooling,
which keeps issue 23's guarantee of never falling below nearest-class-mean).

Pseudo-labelling (the paper's semi-supervised part): during an experience a few labeled
feature vectors per class (``buffer_per_class``, a seeded reservoir sample over the batches, so
it stays online) sit in a temporary buffer. Each unlabeled feature is compared with every
buffered one by cosine similarity (one batched matrix product); at or above ``threshold`` it
takes the label of the most similar buffered feature and updates that class's prototype by the
same rule as labeled data. The buffer is emptied when the experience ends and is never part of
the saved state, so no raw feature outlives its experience.

Rejecting rows of other classes (``gate``, ``exact`` mode). ReLU features make every cosine
similarity high, so the threshold alone lets rows of classes outside the buffer through. The
gate adds two checks: the candidate must be the row's nearest prototype among every class of
the domain, and the row's distance must not exceed the ``gate`` quantile of the candidate's
buffered rows' *held-out* distances (each half of the buffer against the class's statistics
without it, :mod:`~clfusion_strategies.common.holdout`): what an unseen row of the class looks
like. ``gate=0`` is the paper's rule alone; the other modes hold no statistics to take rows out
of, so there the default is off.
"""

from __future__ import annotations

from collections.abc import Mapping
from numbers import Real
from typing import Any

import numpy as np
from clfusion_strategies.common.authors import (
    ModeDefaults,
    PseudoMeans,
    remember_one,
)
from clfusion_strategies.common.estimates import (
    process_authors,
    process_covariance,
    processed_diagonal,
)
from clfusion_strategies.common.holdout import HoldOut
from clfusion_strategies.common.pooling import blend_pooled, pool_weight, pooled_scatter
from clfusion_strategies.common.prototypes import (
    PrototypeScorer,
    RunningMoments,
    definite_inverse,
    definite_inverse_factor,
    diagonal_low_rank_factor,
    inverse_factor,
    l2_normalize,
    official_pinv,
    sample_covariance,
    tukey,
    unique_nbytes,
)
from clfusion_strategies.common.pseudo import PseudoLabelling
from clfusion_strategies.common.state_checks import check_scorer

from clfusion.core.errors import UsageError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import LAYERS, NON_NEGATIVE, SEED, Interval, Options
from clfusion.core.strategy import (
    Strategy,
    check_features,
    check_labels,
    flatten_state,
    parse_state,
)

MODES = ("exact", "paper", "authors")
SHRINKAGES = ("oas", "fixed")
#: where ``exact`` mode's moments live and how a covariance is scaled (see :class:`ExFeCAM`)
SPACES = ("unit", "tukey")
#: parameters ``mode="authors"`` fixes, with the defaults they must keep
AUTHORS_FIXED = {"beta": 0.5, "gamma2": 1.0, "shrinkage": "oas", "floor": 1e-4}
#: saved fields of a class's streaming statistics (``m2``: models saved before the thin forms)
MOMENT_FIELDS = ("n", "factor", "packed", "m2")


class ExFeCAM(HoldOut, PseudoLabelling, ModeDefaults, Strategy):
    """Online Gaussian prototypes per (domain, class), Mahalanobis argmin.

    Parameters:
        mode: ``exact``, ``paper`` or ``authors`` (see the module docstring).
        layers: how many of the extractor's last blocks form the feature (intra-layer feature
            representation); read by the runner when it extracts features.
        beta: Tukey exponent (FeCAM: 0.5).
        gamma1, gamma2: shrinkage weights of the diagonal and off-diagonal means (FeCAM's
            official code uses 1 and 1).
        floor: smallest eigenvalue kept, relative to the mean variance.
        shrinkage: ``oas`` (blend towards the identity by the OAS intensity) or ``fixed``.
        threshold: cosine similarity at or above which an unlabeled feature is pseudo-labeled
            (default 0.8; 0.6 in ``authors`` mode).
        buffer_per_class: labeled features per class of the current experience kept for
            pseudo-labelling (0 turns pseudo-labelling off: every unlabeled row is rejected;
            default 10, 6 in ``authors`` mode).
        pool: weight of the domain's pooled within-class covariance in each class's, in
            [0, 1] (``exact`` mode; default: the rule ``d / (d + n - 1)`` with
            ``space=unit``, 0 otherwise; module docstring).
        space: ``tukey`` (default: moments of the Tukey rows, correlation-normalised) or
            ``unit`` (``exact`` mode: moments of the L2-normalised Tukey rows,
            trace-scaled; module docstring).
        pseudo_share: ``exact`` mode: the accepted unlabeled rows are held until the
            experience ends, then each class keeps at most this share of its experience's
            labeled row count, those nearest its labeled-only prototype (default 0.5;
            :mod:`~clfusion_strategies.common.pseudo`). Other modes learn every accepted
            row at once.
        seed: seed of the buffer's reservoir sampling.
    """

    name = "exfecam"
    description = "exFeCAM: online batch-wise FeCAM per domain with intra-layer features"
    parameter_constraints = {
        "mode": Options(MODES),
        "layers": LAYERS,
        "beta": NON_NEGATIVE,
        "gamma1": NON_NEGATIVE,
        "gamma2": NON_NEGATIVE,
        "floor": NON_NEGATIVE,
        "shrinkage": Options(SHRINKAGES),
        "threshold": Interval(Real, -1, 1, none=True, doc="is a cosine similarity in [-1, 1]"),
        "buffer_per_class": Interval(int, 0, None, none=True),
        "gate": Interval(Real, 0, 1, none=True, doc="is a quantile in [0, 1] (0: off)"),
        "pool": Interval(
            Real, 0, 1, none=True, doc="is a blend weight in [0, 1] (0: per-class) or None"
        ),
        "space": Options((None, *SPACES)),
        "pseudo_share": Interval(Real, 0, None, none=True, doc="is a share of labeled rows"),
        "seed": SEED,
    }

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> None:
        """The declared constraints, then the rules between parameters."""
        super().check_params(params)
        if params["mode"] == "authors":
            changed = [k for k, v in AUTHORS_FIXED.items() if params[k] != v]
            if changed:
                raise UsageError(
                    f"exfecam mode=authors fixes {', '.join(AUTHORS_FIXED)}; "
                    f"leave {', '.join(changed)} unset"
                )
        if params["pseudo_share"] is not None and params["mode"] != "exact":
            raise UsageError(
                f"exfecam pseudo_share needs mode=exact, got mode={params['mode']}; "
                "leave pseudo_share unset"
            )
        if params["gate"] and params["mode"] != "exact":
            raise UsageError(
                f"exfecam gate needs mode=exact (it holds rows out of the streaming statistics), "
                f"got mode={params['mode']}; leave gate unset or 0"
            )
        if params["pool"] and params["mode"] != "exact":
            raise UsageError(
                f"exfecam pool needs mode=exact (it sums the classes' streaming scatters), "
                f"got mode={params['mode']}; leave pool unset or 0"
            )
        if params["space"] == "unit" and params["mode"] != "exact":
            raise UsageError(
                f"exfecam space=unit needs mode=exact, got mode={params['mode']}; "
                "leave space unset or tukey"
            )

    def __init__(
        self,
        mode: str = "exact",
        layers: int = 2,
        beta: float = 0.5,
        gamma1: float = 1.0,
        gamma2: float = 1.0,
        floor: float = 1e-4,
        shrinkage: str = "oas",
        threshold: float | None = None,
        buffer_per_class: int | None = None,
        gate: float | None = None,
        pool: float | None = None,
        space: str | None = None,
        pseudo_share: float | None = None,
        seed: int = 0,
    ) -> None:
        self.mode = mode
        self.layers = layers
        self.beta = beta
        self.gamma1 = gamma1
        self.gamma2 = gamma2
        self.floor = floor
        self.shrinkage = shrinkage
        self.threshold = threshold
        self.buffer_per_class = buffer_per_class
        self.gate = gate
        self.pool = pool
        self.space = space
        self.pseudo_share = pseudo_share
        self.seed = seed
        self.moments_: dict[tuple[str, int], RunningMoments] = {}
        self.paper_: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}
        # float32 factors for prediction: a quarter of the float64 inverse's bytes with the
        # scatter's thin factor, and A_D within rounding of float64 (perf/README.md)
        # the authors' code scores against the stored mean as it is, not L2-normalised
        self.scorer_ = PrototypeScorer(dtype=np.float32, unit_means=mode != "authors")
        self._dirty: set[tuple[str, int]] = set()
        # the temporary pseudo-labelling buffer: raw labeled features of the current
        # experience per (domain, class), and how many rows each reservoir has seen
        self.buffer_: dict[tuple[str, int], np.ndarray] = {}
        self._buffer_seen: dict[tuple[str, int], int] = {}
        #: the gate's per-class limits for the current experience (``_gate_limits``)
        self._limits: tuple[list[tuple[str, int]], dict[int, float]] | None = None
        self._rng = np.random.default_rng(seed)
        # ``authors`` mode: the experience's pseudo-labeled sums, how many unlabeled rows it
        # has been offered (their pairing index), classes whose covariance awaits two rows
        self._pseudo = PseudoMeans()
        self._offered = 0
        self._pending: set[tuple[str, int]] = set()
        #: ``exact`` mode: the experience's accepted unlabeled rows, held (``learn_held``)
        self._held: dict[str, list[tuple[np.ndarray, ...]]] = {}
        self._offered_rows = 0
        self._kept: np.ndarray | None = None

    # -- learning -------------------------------------------------------------------------
    @property
    def unit_space(self) -> bool:
        """Whether the moments are of the L2-normalised Tukey rows and the covariance is
        trace-scaled (``space=unit``, ``exact`` mode only; see the class docstring)."""
        return self.mode == "exact" and (self.space or "unit") == "unit"

    def _process(self, cov: np.ndarray, n: float, mean: np.ndarray | None = None) -> np.ndarray:
        """The processed covariance of ``n`` rows whose sample covariance is ``cov`` and mean
        ``mean``."""
        if self.mode == "authors":
            return process_authors(cov, self.gamma1)
        return process_covariance(
            cov,
            n,
            gamma1=self.gamma1,
            gamma2=self.gamma2,
            floor=self.floor,
            shrinkage=self.shrinkage,
            mean=mean,
            scale="trace" if self.unit_space else "correlation",
        )

    def _features(self, X: np.ndarray) -> np.ndarray:
        """Rows in the space the prototypes are estimated in (and test rows scored in)."""
        if self.mode == "authors":
            return l2_normalize(X)
        if self.unit_space:  # the rows the distance is taken between
            return l2_normalize(tukey(X, self.beta))
        return tukey(X, self.beta)

    def _inverse(self, cov: np.ndarray) -> np.ndarray:
        # the authors' estimate can be singular (a class whose features are all constant)
        return official_pinv(cov) if self.mode == "authors" else definite_inverse(cov)

    def _factor(
        self, cov: np.ndarray, basis: tuple[np.ndarray, float, np.ndarray, int] | None = None
    ) -> tuple[np.ndarray, ...]:
        """:meth:`_inverse` of a prototype's processed ``cov``, factored for the scorer; in
        ``exact`` mode (``basis``: the unprocessed covariance, its row count and mean, and
        the rank the scatter behind it can have at most) with that rank under a third of the
        dimensions, as a diagonal plus a thin factor (about a tenth of the dense bytes). With
        pooling the rank is the domain's pooled degrees of freedom, not the class's rows."""
        if self.mode == "authors":
            return inverse_factor(official_pinv(cov))
        if basis is not None and 3 * (basis[3] + 1) < cov.shape[0]:
            raw, n, mean, _ = basis
            diagonal = processed_diagonal(
                raw,
                n,
                gamma1=self.gamma1,
                gamma2=self.gamma2,
                shrinkage=self.shrinkage,
                mean=mean,
                scale="trace" if self.unit_space else "correlation",
            )
            thin = diagonal_low_rank_factor(cov, diagonal)
            if thin is not None:
                return thin
        return definite_inverse_factor(cov)

    @property
    def pool_in_force(self) -> float | None:
        """``pool``, else by default the row-count rule (``None``) with ``space=unit`` and 0
        (per-class covariances) with ``space=tukey`` and in the other modes."""
        if self.pool is not None:
            return float(self.pool)
        return None if self.unit_space else 0.0

    @property
    def pooling(self) -> bool:
        """Whether a class's covariance is blended with its domain's pooled one (``exact``
        mode, pool in force not 0): then every class of a domain depends on all of them."""
        return self.mode == "exact" and self.pool_in_force != 0

    def _pooled(self, domain: str) -> tuple[np.ndarray, int] | None:
        """The domain's pooled within-class scatter and degrees of freedom, where pooling."""
        if not self.pooling:
            return None
        classes = [m for (dom, _), m in sorted(self.moments_.items()) if dom == domain]
        return pooled_scatter(classes, classes[0].dim) if classes else None

    def _estimate(
        self, moments: RunningMoments, pooled: tuple[np.ndarray, int] | None
    ) -> tuple[np.ndarray, float]:
        """A class's covariance before processing and the rows it is worth: its own, or
        (pooling) its blend with the pooled one (:func:`~clfusion_strategies.common.
        pooling.pool_weight`, :func:`~clfusion_strategies.common.pooling.blend_pooled`)."""
        if pooled is None:
            return moments.covariance(), moments.n
        weight = pool_weight(moments.n, pooled[1], moments.dim, self.pool_in_force)
        return blend_pooled(moments, pooled, weight)

    def _exact_prototype(
        self, moments: RunningMoments, pooled: tuple[np.ndarray, int] | None
    ) -> tuple[np.ndarray, tuple[np.ndarray, float, np.ndarray, int]]:
        """The processed covariance of an ``exact`` class and the ``basis`` :meth:`_factor`
        reads."""
        raw, n = self._estimate(moments, pooled)
        rank = moments.n if pooled is None else max(pooled[1], moments.n - 1) + 1
        return self._process(raw, n, moments.mean), (raw, n, moments.mean, rank)

    def partial_fit(self, X: Any, y: Any, domain: str) -> ExFeCAM:
        X = check_features(X, n_features=self.scorer_.dim(domain) or self._dim(domain))
        y = check_labels(y, X.shape[0])
        self._remember(X, y, domain)
        self._limits = None
        self._learn(self._features(X), y, domain)
        return self

    def _remember(self, X: np.ndarray, y: np.ndarray, domain: str) -> None:
        """Reservoir-sample labeled rows into the buffer (Vitter's algorithm R per class), so
        every labeled row of the experience is equally likely to be a reference, whatever the
        batching, without holding more than ``buffer_per_class`` rows per class; ``authors``
        mode: their one random row per batch (:func:`remember_one`)."""
        k = self.buffer_size
        if self.mode == "authors":
            remember_one(self.buffer_, X, y, domain, k, self._rng)
            return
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

    def _learn(self, Xt: np.ndarray, y: np.ndarray, domain: str) -> None:
        """The prototype update of one batch of transformed rows (labeled or pseudo-labeled
        alike)."""
        for cls in np.unique(y):
            key = (domain, int(cls))
            rows = Xt[y == cls]
            if self.mode == "exact":
                self.moments_.setdefault(key, RunningMoments(rows.shape[1])).update(rows)
            elif self.mode == "authors":
                self._learn_authors(key, rows)
            else:
                mean_b = rows.mean(axis=0)
                cov_b = self._process(sample_covariance(rows), rows.shape[0], mean_b)
                if key in self.paper_:
                    mean_old, cov_old = self.paper_[key]
                    self.paper_[key] = ((mean_old + mean_b) / 2, (cov_old + cov_b) / 2)
                else:
                    self.paper_[key] = (mean_b, cov_b)
            self._dirty.add(key)

    def _learn_authors(self, key: tuple[str, int], rows: np.ndarray) -> None:
        """``prototype_training``: a new class's first batch sets the mean and the shrunk
        covariance (a batch of one row leaves the covariance to the next batch); later
        batches average the mean only."""
        mean_b = rows.mean(axis=0)
        if key not in self.paper_ or (key in self._pending and len(rows) >= 2):
            mean = mean_b if key not in self.paper_ else (self.paper_[key][0] + mean_b) / 2
            self.paper_[key] = (mean, self._process(sample_covariance(rows), len(rows)))
            self._pending.discard(key)
            if len(rows) < 2:
                self._pending.add(key)
        else:
            self.paper_[key] = ((self.paper_[key][0] + mean_b) / 2, self.paper_[key][1])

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
            return moments.mean.copy(), self._exact_prototype(moments, self._pooled(domain))[0]
        return self.paper_[key]

    def end_experience(self, domain: str) -> None:
        """Discard the pseudo-labelling buffer, and invert the covariances that changed, once,
        instead of at every prediction; first learn the held pseudo-labeled rows kept."""
        self.learn_held()
        self.buffer_.clear()
        self._buffer_seen.clear()
        self._limits = None
        self._dirty.update(self._pseudo.apply(self.paper_))
        self._offered = 0
        self.finalise()

    def finalise(self) -> None:
        """Invert the covariances that changed since the last call (the buffer stays); with
        pooling, every class of a domain where any class changed (the pool moved)."""
        dirty = set(self._dirty)
        if self.pooling:
            domains = {domain for domain, _ in dirty}
            dirty |= {key for key in self.moments_ if key[0] in domains}
        pools: dict[str, tuple[np.ndarray, int] | None] = {}
        for key in sorted(dirty):
            if self.mode == "exact":
                moments = self.moments_[key]
                if key[0] not in pools:
                    pools[key[0]] = self._pooled(key[0])
                cov, basis = self._exact_prototype(moments, pools[key[0]])
                mean, factor = moments.mean.copy(), self._factor(cov, basis)
            else:
                mean, cov = self.prototype(*key)
                factor = self._factor(cov)
            self.scorer_.set_factor(key[0], key[1], mean, factor)
        self._dirty.clear()

    @property
    def finalised(self) -> bool:
        return not self._dirty

    # -- prediction -----------------------------------------------------------------------
    @property
    def classes_(self) -> np.ndarray:
        return self.scorer_.classes()

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        self.check_finalised("predicting")
        X = check_features(X, n_features=self.scorer_.dim(domain))
        return self.scorer_.scores(X, domain, self._features)

    # -- state ----------------------------------------------------------------------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        """The learned statistics; in ``exact`` mode without the inverses' factors, which
        :meth:`load_state_arrays` rebuilds from the moments (the same arithmetic as
        :meth:`finalise`, so the same predictions): the saved state is the moments, means and
        counts only, a quarter of a dense float64 scatter and inverse per class at most."""
        domains = self.scorer_.state(factors=self.mode != "exact")
        for (domain, cls), moments in self.moments_.items():
            fields = domains.setdefault(domain, {})
            for name, value in moments.state().items():
                fields[f"{name}|{cls}"] = value
        for (domain, cls), (_, cov) in self.paper_.items():
            domains.setdefault(domain, {})[f"cov|{cls}"] = cov
        return flatten_state(domains)

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        domains, _ = parse_state(arrays)
        self.scorer_.load(domains)
        for domain, fields in domains.items():
            for name, value in fields.items():
                field, _, cls = name.partition("|")
                if field == "n":
                    kept = {f: fields[k] for f in MOMENT_FIELDS if (k := f"{f}|{cls}") in fields}
                    moments = RunningMoments.from_state(fields[f"mean|{cls}"], kept)
                    self.moments_[(domain, int(cls))] = moments
                elif field == "cov":
                    self.paper_[(domain, int(cls))] = (fields[f"mean|{cls}"].copy(), value.copy())
        if self.mode == "exact":  # the factors are not saved (nor trusted where they were)
            self._dirty.update(self.moments_)
            self.finalise()
        check_scorer(self.scorer_)

    def memory_bytes(self) -> int:
        """Bytes held: the saved state (:meth:`state_arrays`) and the prediction workspace
        (the float32 factors, held once, as views of the scorer's stacked copy once a domain
        has been scored), each buffer counted once."""
        arrays = [*self.state_arrays().values(), *self.scorer_.workspace()]
        return unique_nbytes(arrays)

    def resume_state(self) -> dict[str, Any]:
        """The reservoir's generator: it draws across experiences (module docstring)."""
        return {"rng": self._rng.bit_generator.state}

    def restore_resume_state(self, state: dict[str, Any]) -> None:
        if "rng" in state:
            self._rng.bit_generator.state = state["rng"]

    def merge(self, other: Strategy, classes: Mapping[int, int] | None = None) -> None:
        """Exact mode: per (domain, class), Chan et al.'s pairwise merge of the two running
        moments (count, mean, scatter; ``other``'s class ``c`` is this one's ``classes[c]``),
        so the result equals one learner that saw the rows of both: the shrinkage and the
        inverses are computed from the moments afterwards (:meth:`finalise`), as after a fit.
        The other modes keep processed covariances, which do not add up: refused."""
        if not isinstance(other, ExFeCAM) or other.get_params() != self.get_params():
            raise UsageError(
                "exfecam models merge only with an exfecam model of the same parameters"
            )
        if self.mode != "exact":
            raise UsageError(
                f"exfecam mode={self.mode} models cannot be merged exactly (they keep processed "
                "covariances, not counts and scatter matrices); use mode=exact"
            )
        self.check_finalised("merging")
        mapping = classes or {}
        for (domain, cls), theirs in other.moments_.items():
            key = (domain, int(mapping.get(cls, cls)))
            self.moments_.setdefault(key, RunningMoments(theirs.dim)).merge(theirs)
            self._dirty.add(key)
        self.finalise()


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [ExFeCAM]
