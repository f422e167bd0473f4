"""Gaussian class prototypes as FeCAM (Goswami et al., NeurIPS 2023) builds them.

Shared by the strategies that model each class as N(mu, Sigma) over frozen features and
classify by the smallest Mahalanobis distance. The shrinkage variants live here side by side:
:func:`shrink_published` is the formula of the official FeCAM code (which applies it twice:
:func:`shrink_official`) and can produce an indefinite matrix on degenerate data;
:func:`shrink_definite` is the variant that cannot; :func:`shrink_to_identity` with
:func:`oas_intensity` blends a processed correlation matrix towards the identity by an amount
read from the data, so that few rows or dead features degrade the metric towards the
nearest-class-mean one instead of below it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from clfusion.core.errors import UsageError
from clfusion.core.strategy import class_scores


def tukey(x: np.ndarray, beta: float) -> np.ndarray:
    """Tukey's ladder of powers, which makes skewed (ReLU) features more Gaussian.

    FeCAM applies ``x ** beta`` to non-negative features (``log x`` for beta = 0). The sign is
    kept so that extractors with signed outputs (LeakyReLU) map monotonically; on non-negative
    input this is exactly the published transform.
    """
    if beta == 0:
        return np.log(np.maximum(x, 1e-12))
    return np.sign(x) * np.abs(x) ** beta


def l2_normalize(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero), as FeCAM compares directions.

    Each row is first divided by its largest magnitude, so that a row of tiny values (whose
    squares underflow to 0) still becomes a unit vector rather than a row of values near
    1e-220: such rows made liblinear (fetril's SVC) loop for minutes."""
    scale = np.max(np.abs(x), axis=-1, keepdims=True) if x.shape[-1] else np.zeros(x.shape[:-1])
    scale = np.asarray(scale).reshape(*x.shape[:-1], 1)
    y = x / np.where(scale > 0, scale, 1.0)
    norm = np.linalg.norm(y, axis=-1, keepdims=True)
    return np.where(scale > 0, y / np.where(norm > 0, norm, 1.0), 0.0)


class RunningMoments:
    """Count, mean and scatter matrix of a stream of rows, merged batch by batch.

    Uses Chan et al.'s pairwise update, so the result equals the two-pass mean and covariance
    of all rows seen, whatever the batch sizes and order, without keeping any row.

    The scatter ``m2`` is kept in whichever exact form is smaller: while it has low rank, as a
    thin float64 factor ``F`` with ``m2 = F^T F`` (``k x d``, ``k`` at most the rows seen plus
    one per batch: the scatter of ``n`` rows has rank below ``n``), kept triangular by a QR
    step that mixes the rows, so no row is kept; otherwise as its packed upper triangle
    (``d (d + 1) / 2`` floats). Both hold the scatter exactly, up to rounding.
    """

    __slots__ = ("n", "mean", "factor", "packed")

    def __init__(self, dim: int) -> None:
        self.n = 0
        self.mean = np.zeros(dim)
        self.factor: np.ndarray | None = np.zeros((0, dim))
        self.packed: np.ndarray | None = None

    @property
    def dim(self) -> int:
        return self.mean.shape[0]

    @property
    def m2(self) -> np.ndarray:
        """The scatter matrix, dense (computed from the kept form)."""
        if self.factor is not None:
            return self.factor.T @ self.factor
        return unpack_upper(self.packed, self.dim)

    def set_scatter(self, m2: np.ndarray) -> None:
        """Keep a dense scatter matrix (as its packed triangle)."""
        self.factor, self.packed = None, m2[upper_indices(self.dim)]

    def update(self, X: np.ndarray) -> None:
        nb = X.shape[0]
        if nb == 0:
            return
        mean_b = X.mean(axis=0)
        centred = X - mean_b
        n = self.n + nb
        delta = mean_b - self.mean
        weight = self.n * nb / n
        if self.factor is not None:
            parts = [self.factor, centred] + ([np.sqrt(weight) * delta[None]] if self.n else [])
            self.factor = np.linalg.qr(np.vstack(parts), mode="r")
            if 2 * self.factor.shape[0] >= self.dim + 1:  # the triangle is no larger now
                self.set_scatter(self.m2)
        else:  # the batch's scatter added to the kept triangle, never unpacked
            m2_b = centred.T @ centred + np.outer(delta, delta) * weight
            self.packed += m2_b[upper_indices(self.dim)]
        self.mean = self.mean + delta * (nb / n)
        self.n = n

    def merge(self, other: RunningMoments) -> None:
        """Add another stream's moments (Chan's pairwise merge): the result is the moments
        of both streams' rows, as if one learner had seen them all."""
        if other.n == 0:
            return
        n = self.n + other.n
        delta = other.mean - self.mean
        weight = self.n * other.n / n
        if self.factor is not None and other.factor is not None:
            shift = [np.sqrt(weight) * delta[None]] if self.n else []
            parts = [self.factor, other.factor, *shift]
            self.factor = np.linalg.qr(np.vstack(parts), mode="r")
            if 2 * self.factor.shape[0] >= self.dim + 1:
                self.set_scatter(self.m2)
        else:
            self.set_scatter(self.m2 + other.m2 + np.outer(delta, delta) * weight)
        self.mean = self.mean + delta * (other.n / n)
        self.n = n

    def without(self, X: np.ndarray) -> RunningMoments:
        """The moments of the rows seen except ``X`` (rows that were among them): the exact
        inverse of :meth:`update`, so a statistic can be judged on rows it was not made of."""
        out = RunningMoments(self.dim)
        n = self.n - X.shape[0]
        if n <= 0:
            return out
        mean_x = X.mean(axis=0)
        out.n = n
        out.mean = (self.n * self.mean - X.sum(axis=0)) / n
        centred = X - mean_x
        delta = mean_x - out.mean
        out.set_scatter(
            self.m2 - centred.T @ centred - np.outer(delta, delta) * (n * len(X) / self.n)
        )
        return out

    def covariance(self) -> np.ndarray:
        """Unbiased sample covariance (as ``np.cov``); zeros for a single row."""
        if self.n < 2:
            return np.zeros((self.dim, self.dim))
        return self.m2 / (self.n - 1)

    def state(self) -> dict[str, np.ndarray]:
        """What is kept: ``n``, and ``factor`` or ``packed`` (the mean is the caller's)."""
        kept = {"factor": self.factor} if self.factor is not None else {"packed": self.packed}
        return {"n": np.array([self.n], dtype=np.int64), **kept}

    @classmethod
    def from_state(cls, mean: np.ndarray, fields: dict[str, np.ndarray]) -> RunningMoments:
        """Restore :meth:`state` (or a dense ``m2`` of models saved before the thin forms)."""
        out = cls(mean.shape[0])
        out.n, out.mean = int(fields["n"][0]), mean.copy()
        if "factor" in fields:
            out.factor = fields["factor"].copy()
        elif "packed" in fields:
            out.factor, out.packed = None, fields["packed"].copy()
        else:
            out.set_scatter(fields["m2"])
        return out


def unique_nbytes(arrays: list[np.ndarray]) -> int:
    """Bytes of memory the arrays hold, each buffer counted once: a view counts the whole
    array it looks into (that memory stays allocated while the view lives), once."""
    held: dict[int, int] = {}
    for arr in arrays:
        root = arr
        while isinstance(root.base, np.ndarray):
            root = root.base
        held[id(root)] = root.nbytes
    return int(sum(held.values()))


@functools.cache
def upper_indices(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(dim)``, made once per dimension (every update packs with it)."""
    return np.triu_indices(dim)


def unpack_upper(packed: np.ndarray, dim: int) -> np.ndarray:
    """The symmetric matrix whose upper triangle (row by row) is ``packed``."""
    out = np.empty((dim, dim))
    rows, cols = upper_indices(dim)
    out[rows, cols] = packed
    out[cols, rows] = packed
    return out


def sample_covariance(X: np.ndarray) -> np.ndarray:
    """``np.cov`` of rows, defined as zeros for a single row (np.cov would give NaN), and
    always ``(d, d)`` (np.cov of one feature is a 0-d scalar)."""
    if X.shape[0] < 2:
        return np.zeros((X.shape[1], X.shape[1]))
    return np.atleast_2d(np.cov(X, rowvar=False))


def _diag_offdiag(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = cov.shape[0]
    iden = np.eye(d)
    return iden, 1.0 - iden


def shrink_published(cov: np.ndarray, gamma1: float = 1.0, gamma2: float = 1.0) -> np.ndarray:
    """FeCAM's shrinkage as the official code applies it.

    ``cov + gamma1 * V1 * I + gamma2 * V2 * (1 - I)`` with V1 the mean of the diagonal and V2
    the mean of the *non-zero* off-diagonal entries. With negative or masked-out correlations
    (constant features, fewer samples than dimensions) the result can be indefinite.
    """
    iden, off = _diag_offdiag(cov)
    v1 = float(np.mean(np.diag(cov)))
    offdiag = cov * off
    mask = offdiag != 0.0
    v2 = float(offdiag[mask].mean()) if mask.any() else 0.0
    return cov + gamma1 * v1 * iden + gamma2 * v2 * off


def shrink_official(cov: np.ndarray, gamma1: float = 1.0, gamma2: float = 1.0) -> np.ndarray:
    """The published shrinkage applied twice, as the official code does.

    dipamgoswami/FeCAM shrinks each class covariance in ``utils/maha_utils.py``
    (``compute_new_cov``) and again in ``models/fecam.py`` (``_train``, "we apply covariance
    shrinkage 2 times"); Avalanche's ``apply_cov_transforms`` does the same. The second pass
    reads V1 and V2 off the already-shrunk matrix, so with gamma1 = 1 the diagonal gains
    3 * V1 in all: roughly gamma 3 applied once.
    """
    return shrink_published(shrink_published(cov, gamma1, gamma2), gamma1, gamma2)


def shrink_definite(
    cov: np.ndarray, gamma1: float = 1.0, gamma2: float = 1.0, floor: float = 1e-4
) -> np.ndarray:
    """FeCAM's shrinkage made safe for degenerate data: the result is always positive definite.

    V2 is the mean of *all* off-diagonal entries (not only the non-zero ones, which a dead
    sensor channel would bias); then the eigenvalues are clipped from below at
    ``floor * max(V1, 1e-8)``. On well-conditioned data the clip does nothing and the result
    equals :func:`shrink_published` wherever no covariance entry is exactly zero.
    """
    iden, off = _diag_offdiag(cov)
    d = cov.shape[0]
    v1 = float(np.mean(np.diag(cov)))
    v2 = float((cov * off).sum() / (d * d - d)) if d > 1 else 0.0
    shrunk = cov + gamma1 * v1 * iden + gamma2 * v2 * off
    lowest = floor * max(v1, 1e-8)
    try:  # a Cholesky factorisation is the cheap proof that no eigenvalue is below the floor
        np.linalg.cholesky(shrunk - lowest * iden)
        return shrunk
    except np.linalg.LinAlgError:
        vals, vecs = np.linalg.eigh((shrunk + shrunk.T) / 2)
        return (vecs * np.maximum(vals, lowest)) @ vecs.T


def normalize_cov(cov: np.ndarray) -> np.ndarray:
    """Correlation normalisation ``cov / (sd sd^T)``, so that classes with larger feature
    variance do not get systematically smaller distances. A zero variance (a class whose
    every feature is constant) is taken as 1 rather than divided by."""
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sd = np.where(sd > 0, sd, 1.0)
    return cov / np.outer(sd, sd)


#: a feature's variance at or below this share of the class's largest one is dead (see
#: :func:`dead_features`)
DEAD_RTOL = 1e-12
#: a feature whose standard deviation is within this many float64 ulps of its mean is dead
DEAD_ULPS = 1e3


def dead_features(variances: np.ndarray, mean: np.ndarray | None = None) -> np.ndarray:
    """Which features are constant (dead), judged relative to scale, not against zero.

    A constant feature's computed variance is rarely 0: the rounding of its mean leaves each
    deviation near ``eps * |value|``, so its variance is about ``(eps * value)**2`` (1.3e-32
    for a constant 0.55, 1e-28 for 31.6) and can be slightly negative where statistics are
    subtracted (:meth:`RunningMoments.without`). Two scale-free rules catch it: the variance
    is at most ``DEAD_RTOL`` (1e-12) times the largest variance of the class's features, a
    standard deviation a millionth of the largest, below the float32 resolution (6e-8) of
    values of that spread, so from a float32 extractor it is rounding, not signal; or, where
    the ``mean`` is given, the standard deviation is at most ``DEAD_ULPS`` (1e3) float64 ulps
    of the mean, which catches a constant of any magnitude whatever the other features do.
    Both rules are invariant to rescaling the features; a variance ``<= 0`` is always dead."""
    variances = np.asarray(variances, dtype=np.float64)
    dead = variances <= DEAD_RTOL * max(float(variances.max(initial=0.0)), 0.0)
    if mean is not None:
        dead |= variances <= (DEAD_ULPS * np.finfo(np.float64).eps * np.asarray(mean)) ** 2
    return dead


def correlation(cov: np.ndarray, mean: np.ndarray | None = None) -> np.ndarray:
    """Sample correlation matrix; a dead feature (:func:`dead_features`) is uncorrelated with
    unit variance, so its rounding noise adds no evidence of correlation and no 0/0."""
    corr = normalize_cov(cov)
    dead = dead_features(np.diag(cov), mean)
    corr[dead, :] = 0.0
    corr[:, dead] = 0.0
    corr[dead, dead] = 1.0
    return corr


def oas_intensity(corr: np.ndarray, n: int) -> float:
    """Oracle-approximating shrinkage intensity (Chen et al., 2010; scikit-learn's ``oas``)
    of a sample correlation matrix estimated from ``n`` rows, towards the identity.

    It needs only the matrix and the row count, which streaming sufficient statistics give
    exactly (Ledoit-Wolf's intensity would need fourth moments of the rows). It is 1 when the
    off-diagonal correlations are no larger than ``n`` samples of uncorrelated features would
    show, and falls towards 0 as the rows outnumber the dimensions.
    """
    p = corr.shape[0]
    mu = float(np.trace(corr)) / p
    alpha = float(np.mean(corr**2))
    den = (n + 1) * (alpha - mu**2 / p)
    if den <= 0:
        return 1.0
    return min((alpha + mu**2) / den, 1.0)


def shrink_to_identity(corr: np.ndarray, intensity: float) -> np.ndarray:
    """``(1 - intensity) * corr + intensity * I``: at intensity 1 the Mahalanobis distance
    between L2-normalised vectors is the squared Euclidean one of nearest-class-mean."""
    return (1.0 - intensity) * corr + intensity * np.eye(corr.shape[0])


def definite_inverse(cov: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive-definite matrix through its eigen-decomposition."""
    vals, vecs = np.linalg.eigh((cov + cov.T) / 2)
    return (vecs / vals) @ vecs.T


def definite_inverse_factor(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(W, signs)`` with ``W diag(signs) W^T`` the inverse of a symmetric positive-definite
    matrix (every sign +1): the eigen-decomposition :func:`definite_inverse` takes, unmultiplied."""
    vals, vecs = np.linalg.eigh((cov + cov.T) / 2)
    return vecs / np.sqrt(vals), np.ones(len(vals), dtype=np.int8)


def inverse_factor(inverse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(W, signs)`` with ``W diag(signs) W^T == inverse`` for any symmetric matrix, so that a
    Mahalanobis distance is a signed sum of squares of one product: a pseudo-inverse of an
    indefinite matrix (FeCAM's) keeps its negative directions as sign -1, and the zero ones
    as sign 0."""
    vals, vecs = np.linalg.eigh((inverse + inverse.T) / 2)
    return vecs * np.sqrt(np.abs(vals)), np.sign(vals).astype(np.int8)


def diagonal_low_rank_factor(
    matrix: np.ndarray, diagonal: np.ndarray, tol: float = 1e-10
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(W, signs, inv_diag)`` with ``diag(inv_diag) + W diag(signs) W^T`` the inverse of
    ``matrix = diag(diagonal) + R``, where ``R`` has low rank ``r`` (Woodbury's identity), so
    a distance costs ``d (r + 1)`` numbers instead of ``d^2``. ``None`` where ``R`` is not of
    rank below ``d / 3`` (then the dense factor is no larger). Directions of ``R`` below
    ``tol`` times the largest entry are dropped: that is the rounding of ``R`` itself."""
    dim = len(diagonal)
    rest = matrix - np.diag(diagonal)
    vals, vecs = np.linalg.eigh((rest + rest.T) / 2)
    scale = max(float(np.abs(vals).max(initial=0.0)), float(np.abs(diagonal).max()))
    keep = np.abs(vals) > tol * scale
    if 3 * int(keep.sum()) >= dim or (diagonal <= 0).any():
        return None
    basis, spectrum = vecs[:, keep], vals[keep]
    inv_diag = 1.0 / diagonal
    scaled = basis * inv_diag[:, None]  # Lambda^-1 B
    inner = np.diag(1.0 / spectrum) + basis.T @ scaled  # S^-1 + B^T Lambda^-1 B
    m_vals, m_vecs = np.linalg.eigh((inner + inner.T) / 2)
    weights = scaled @ m_vecs / np.sqrt(np.abs(m_vals))
    return weights, -np.sign(m_vals).astype(np.int8), inv_diag


def mahalanobis(X: np.ndarray, means: np.ndarray, inverses: np.ndarray | None) -> np.ndarray:
    """Squared Mahalanobis distances ``(n_samples, n_classes)`` as FeCAM scores them: sample
    and class mean are L2-normalised first, then ``(x - mu)^T Sigma^-1 (x - mu)``.
    ``inverses=None`` is the identity: nearest-class-mean on L2-normalised vectors.

    This is the direct formula, the reference that :func:`factor_distances` is tested against.
    """
    xn = l2_normalize(X)
    mn = l2_normalize(means)
    diff = xn[None, :, :] - mn[:, None, :]  # (C, n, d)
    left = diff if inverses is None else np.matmul(diff, inverses)  # (C, n, d)
    return np.einsum("cnd,cnd->nc", left, diff)


#: values of ``(x - mu) W`` per block of :func:`factor_distances` (8 MB of float32: the
#: block stays in cache whatever the classes and rank; 512 rows at D=384, C=10)
SCORE_BLOCK_VALUES = 2**21


def factor_distances(
    X: np.ndarray,
    weights: np.ndarray,
    signs: np.ndarray,
    inv_diag: np.ndarray | None = None,
    means: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`mahalanobis` with every inverse factored as ``diag(a) + W diag(s) W^T``.

    The distance to class ``c`` is ``sum_i a_i (x - mu)_i^2 + sum_j s_j ((x - mu) W_c)_j^2``.
    ``weights`` ``(d + 1, C * r)`` stacks every ``W_c`` over a last row ``-mu_c W_c``, so a
    block of rows, with a column of ones appended, against every class is one matrix product
    (for a dense factor the flops of the direct formula) giving ``(x - mu_c) W_c`` directly,
    then one fused pass squares and sums it. ``signs`` is ``(C, r)``; the product runs in
    ``weights``' dtype. The diagonal part ``inv_diag`` ``(C, d)``, with the L2-normalised
    ``means`` ``(C, d)``, is expanded in float64 (a product with ``C`` columns)."""
    n_cls, rank = signs.shape
    out = np.zeros((X.shape[0], n_cls), dtype=np.float64)
    inverse_norm = 1.0 / np.maximum(np.linalg.norm(X, axis=1), 1e-12)
    if inv_diag is not None:
        xn64 = X * inverse_norm[:, None]
        out += (xn64 * xn64) @ inv_diag.T - 2.0 * xn64 @ (means * inv_diag).T
        out += np.sum(means * means * inv_diag, axis=1)
    # one sign for every direction (padding's 0 aside: its columns give 0)
    used = np.unique(signs[signs != 0])
    uniform = float(used[0]) if len(used) == 1 else None
    signed = signs.astype(weights.dtype)
    step = max(1, SCORE_BLOCK_VALUES // max(1, n_cls * rank))
    block = np.ones((min(step, X.shape[0]), X.shape[1] + 1), dtype=weights.dtype)
    for start in range(0, X.shape[0] if rank else 0, step):
        stop = min(start + step, X.shape[0])
        rows = block[: stop - start]
        np.multiply(X[start:stop], inverse_norm[start:stop, None], out=rows[:, :-1])
        z = (rows @ weights).reshape(-1, n_cls, rank)
        if uniform is not None:  # one pass over z: a fused multiply and sum
            out[start:stop] += uniform * np.einsum("ncr,ncr->nc", z, z)
        else:  # numpy's three-operand einsum loops in C without vectorising: far slower
            z *= z
            z *= signed
            out[start:stop] += z.sum(axis=2)
    return out


def official_pinv(cov: np.ndarray) -> np.ndarray:
    """Pseudo-inverse as the official code's ``torch.linalg.pinv`` takes it: SVD, singular
    values below ``max(m, n) * eps`` of the largest dropped. The SVD keeps a negative
    eigenvalue (as a negative inverse eigenvalue), so an indefinite matrix stays indefinite."""
    return np.linalg.pinv(cov, rtol=max(cov.shape) * np.finfo(cov.dtype).eps)


class PrototypeScorer:
    """What prediction needs: per domain and class an L2-compared mean and an inverse
    covariance (``None`` everywhere for nearest-class-mean), stacked once per domain so scoring
    a batch is one matrix product. ``field`` names the mean in saved state, so a strategy can
    keep two scorers side by side.

    Each inverse is kept factored, ``W diag(signs) W^T`` (:func:`inverse_factor`), with ``W``
    in ``dtype``: float32 halves the memory and doubles the speed of scoring, float64 keeps a
    reference implementation's digits. :meth:`inverse` gives the product back. Once a domain
    is stacked for scoring, its classes' factors are views into the stack, so the factors are
    held once, not twice (:meth:`workspace` lists what is held, :func:`unique_nbytes` counts it).
    """

    def __init__(
        self, field: str = "mean", dtype: type = np.float64, unit_means: bool = True
    ) -> None:
        self.field = field
        self.dtype = np.dtype(dtype)
        #: whether a mean is L2-normalised before a distance (FeCAM's rule; the authors' code
        #: of the paper compares the L2-normalised row with the mean as it is)
        self.unit_means = unit_means
        self.means: dict[str, dict[int, np.ndarray]] = {}
        self.factors: dict[str, dict[int, tuple[np.ndarray, ...] | None]] = {}
        self._stacked: dict[str, tuple[np.ndarray, ...]] = {}

    def set(self, domain: str, cls: int, mean: np.ndarray, inverse: np.ndarray | None) -> None:
        self.set_factor(domain, cls, mean, None if inverse is None else inverse_factor(inverse))

    def set_factor(
        self,
        domain: str,
        cls: int,
        mean: np.ndarray,
        factor: tuple[np.ndarray, ...] | None,
    ) -> None:
        """Like :meth:`set`, with the inverse already factored as ``(W, signs)`` or
        ``(W, signs, inv_diag)`` (:func:`diagonal_low_rank_factor`)."""
        if factor is not None:
            factor = (
                np.asarray(factor[0], dtype=self.dtype),
                np.asarray(factor[1], np.int8),
                *factor[2:],
            )
        self.means.setdefault(domain, {})[cls] = mean
        self.factors.setdefault(domain, {})[cls] = factor
        self._stacked.pop(domain, None)

    def inverse(self, domain: str, cls: int) -> np.ndarray | None:
        """The inverse covariance kept for a class (float64 product of its factor)."""
        factor = self.factors[domain][cls]
        if factor is None:
            return None
        weights = factor[0].astype(np.float64)
        product = (weights * factor[1]) @ weights.T
        return product + np.diag(factor[2]) if len(factor) > 2 else product

    def classes(self) -> np.ndarray:
        seen = {c for table in self.means.values() for c in table}
        return np.array(sorted(seen), dtype=np.int64)

    def dim(self, domain: str) -> int | None:
        table = self.means.get(domain)
        return next(iter(table.values())).shape[0] if table else None

    def _stack(self, domain: str) -> tuple[np.ndarray, ...]:
        cls = np.array(sorted(self.means[domain]), dtype=np.int64)
        means = np.stack([self.means[domain][c] for c in cls])
        table = self.factors[domain]
        if table[cls[0]] is None:
            return cls, means
        factors = [table[c] for c in cls]
        rank = max(f[0].shape[1] for f in factors)  # thinner factors padded with sign 0
        padded = [np.pad(f[0], ((0, 0), (0, rank - f[0].shape[1]))) for f in factors]
        weights = np.concatenate(padded, axis=1)  # (d, C * r)
        unit = l2_normalize(means) if self.unit_means else means
        shifts = [-(m @ w.astype(np.float64)) for m, w in zip(unit, padded, strict=True)]
        weights = np.vstack([weights, np.concatenate(shifts)[None]]).astype(self.dtype)
        signs = np.stack([np.pad(f[1], (0, rank - len(f[1]))) for f in factors])
        self._share(domain, cls, weights, rank)
        if all(len(f) == 2 for f in factors):
            return cls, means, weights, signs
        zeros = np.zeros(means.shape[1])
        inv_diag = np.stack([f[2] if len(f) > 2 else zeros for f in factors])
        return cls, means, weights, signs, inv_diag, unit

    def _share(self, domain: str, cls: np.ndarray, weights: np.ndarray, rank: int) -> None:
        """Make each class's ``W`` a view of its columns in the stacked ``weights`` (the
        last row is the shifts), so the separate copies are freed."""
        table = self.factors[domain]
        dim = weights.shape[0] - 1
        for j, c in enumerate(cls):
            factor = table[int(c)]
            width = factor[0].shape[1]
            view = weights[:dim, j * rank : j * rank + width]
            table[int(c)] = (view, *factor[1:])

    def workspace(self) -> list[np.ndarray]:
        """Every array held for prediction: the factors and the stacked copies (views of
        one another once stacked, see :func:`unique_nbytes`)."""
        held = [a for table in self.factors.values() for f in table.values() if f for a in f]
        return held + [a for stacked in self._stacked.values() for a in stacked]

    def distances(self, X: np.ndarray, domain: str) -> tuple[np.ndarray, np.ndarray]:
        """Mahalanobis distances to the domain's classes, and those classes."""
        if domain not in self._stacked:
            self._stacked[domain] = self._stack(domain)
        cls, means, *factored = self._stacked[domain]
        if not factored:
            return mahalanobis(X, means, None), cls
        return factor_distances(X, *factored), cls

    def scores(
        self, X: np.ndarray, domain: str, transform: Callable[[np.ndarray], np.ndarray]
    ) -> np.ndarray:
        """Negative distances over :meth:`classes`; ``-inf`` where ``domain`` lacks a class.
        ``transform`` maps raw rows into the space the means live in (Tukey, L2, ...)."""
        if domain not in self.means:
            known = ", ".join(sorted(self.means)) or "none"
            raise UsageError(f"domain {domain!r} has not been learned (learned: {known})")
        dist, cls = self.distances(transform(X), domain)
        return class_scores(-dist, cls, self.classes())

    def state(self, factors: bool = True) -> dict[str, dict[str, np.ndarray]]:
        """Per domain, ``{field}|{class}`` for each mean and ``{field}|{class}|factor`` and
        ``|signs`` for each factored inverse (for :func:`~clfusion.core.strategy.flatten_state`);
        ``factors=False``: the means only, for a strategy that rebuilds the inverses from
        statistics it saves itself."""
        out: dict[str, dict[str, np.ndarray]] = {}
        for domain, table in self.means.items():
            fields = out.setdefault(domain, {})
            for cls, mean in table.items():
                fields[f"{self.field}|{cls}"] = mean
                factor = self.factors[domain][cls]
                if factor is not None and factors:
                    fields[f"{self.field}|{cls}|factor"] = factor[0]
                    fields[f"{self.field}|{cls}|signs"] = factor[1]
                    if len(factor) > 2:
                        fields[f"{self.field}|{cls}|diagonal"] = factor[2]
        return out

    def load(self, domains: dict[str, dict[str, np.ndarray]]) -> None:
        """Restore what :meth:`state` returned, or a dense ``|inverse`` of models saved before
        the factored form (other fields are left alone)."""
        for domain, fields in domains.items():
            for name, value in fields.items():
                parts = name.split("|")
                if len(parts) != 2 or parts[0] != self.field:
                    continue
                if f"{name}|factor" in fields:
                    factor = (fields[f"{name}|factor"], fields[f"{name}|signs"])
                    if f"{name}|diagonal" in fields:
                        factor = (*factor, fields[f"{name}|diagonal"])
                    self.set_factor(domain, int(parts[1]), value, factor)
                else:
                    self.set(domain, int(parts[1]), value, fields.get(f"{name}|inverse"))
