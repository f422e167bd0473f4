"""The fusion rule on a case worked out by hand, through ``bench``'s results and ``Model``.

Two domains over two classes, one feature each. A nearest-class-mean learner scores a row by
minus its squared distance to each class mean, times 1 in domain ``a`` and 1000 in domain
``b``: the domains' raw scores differ about 1000x in scale.

* ``a``'s training rows are tight around the means 0 and 1: every one is nearest its own class,
  in or out of sample. ``b``'s are wide (class means 0.3 and 0.7, rows 1.0 either side): a third
  of them are nearer the other class. So ``a``'s temperature is at the search's floor and
  ``b``'s is large: a calibrated fusion lets ``a`` decide where the two disagree.
* Four test observations (one group each, one row a domain). Rows ``a = 0.4, b = 1.5``
  (class 0) and ``a = 0.6, b = -0.5`` (class 1): ``a`` is right with a margin of 0.2 raw units,
  ``b`` wrong with a margin of 800. Rows ``a = 0, b = 0`` (class 0) and ``a = 1, b = 1``
  (class 1): both right.

By hand: ``a`` alone 4/4, ``b`` alone 2/4. The raw sum follows ``b`` where they disagree
(800 against 0.2): 2/4. The min-max average ties where they disagree (each domain's scores
become [1, 0] and [0, 1]) and the tie goes to class 0: 3/4. The calibrated rule: 4/4.
"""

from __future__ import annotations

import numpy as np
import pytest

from clfusion import Model
from clfusion.core.source import Source
from clfusion.core.strategy import Strategy, check_features, check_labels
from clfusion.experiment import metrics
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.stream import DomainFeatures

TRAIN = {
    "a": {0: [-0.1, 0.0, 0.1] * 4, 1: [0.9, 1.0, 1.1] * 4},
    "b": {0: [-0.7, 0.3, 1.3] * 4, 1: [-0.3, 0.7, 1.7] * 4},
}
#: (class, a's feature, b's feature) of each test observation
TEST = [(0, 0.4, 1.5), (0, 0.0, 0.0), (1, 0.6, -0.5), (1, 1.0, 1.0)]


class ScaledMeans(Strategy):
    """Nearest class mean per domain, scored as ``-scale * squared distance``."""

    name = "scaled-means"

    def __init__(self, scale_b: float = 1000.0) -> None:
        self.scale_b = scale_b
        self.sums_: dict[tuple[str, int], np.ndarray] = {}
        self.counts_: dict[tuple[str, int], int] = {}

    def partial_fit(self, X, y, domain):
        X, y = check_features(X), None if y is None else check_labels(y, len(X))
        for c in np.unique(y):
            key = (domain, int(c))
            self.sums_[key] = self.sums_.get(key, 0.0) + X[y == c].sum(axis=0)
            self.counts_[key] = self.counts_.get(key, 0) + int((y == c).sum())
        return self

    def end_experience(self, domain):
        pass

    @property
    def classes_(self):
        return np.array(sorted({c for _, c in self.sums_}), dtype=np.int64)

    def decision_function(self, X, domain):
        X = check_features(X)
        scale = self.scale_b if domain == "b" else 1.0
        out = np.full((len(X), len(self.classes_)), -np.inf)
        for j, c in enumerate(self.classes_):
            if (domain, int(c)) in self.sums_:
                mean = self.sums_[(domain, int(c))] / self.counts_[(domain, int(c))]
                out[:, j] = -scale * np.sum((X - mean) ** 2, axis=1)
        return out

    def state_arrays(self):
        return {f"{d}|{c}": np.r_[s, self.counts_[(d, c)]] for (d, c), s in self.sums_.items()}

    def load_state_arrays(self, arrays):
        for key, value in arrays.items():
            d, c = key.split("|")
            self.sums_[(d, int(c))], self.counts_[(d, int(c))] = value[:-1], int(value[-1])


def _domain(name: str) -> DomainFeatures:
    rows = [(c, x) for c, xs in TRAIN[name].items() for x in xs]
    col = 1 if name == "a" else 2
    X = {
        "train": np.array([[x] for _, x in rows]),
        "test": np.array([[t[col]] for t in TEST]),
        "unlabeled": np.zeros((0, 1)),
    }
    y = {
        "train": np.array([c for c, _ in rows]),
        "test": np.array([t[0] for t in TEST]),
        "unlabeled": np.zeros(0, np.int64),
    }
    groups = {
        "train": np.array([""] * len(rows)),
        "test": np.array([f"o{i}" for i in range(len(TEST))]),
        "unlabeled": np.zeros(0, "<U1"),
    }
    return DomainFeatures(name, X, y, groups, np.array([0, 1]))


def _raw_and_minmax(strategy: Strategy) -> tuple[float, float]:
    """The two wrong rules' fused accuracies, from the learner's raw scores (numpy here)."""
    a = strategy.decision_function(_domain("a").X["test"], "a")
    b = strategy.decision_function(_domain("b").X["test"], "b")
    truth = np.array([t[0] for t in TEST])

    def minmax(s):
        return (s - s.min(axis=1, keepdims=True)) / np.ptp(s, axis=1, keepdims=True)

    raw = metrics.accuracy(truth, np.argmax(a + b, axis=1))
    return raw, metrics.accuracy(truth, np.argmax(minmax(a) + minmax(b), axis=1))


@pytest.mark.parametrize("scale_b", [1000.0, 1.0])
def test_bench_fuses_on_one_scale_whatever_the_domains_raw_scales(scale_b):
    prepared = Prepared(Source("hand", ["c0", "c1"], []), {1: [_domain("a"), _domain("b")]}, {})
    strategy = ScaledMeans(scale_b)
    strategy.layers = 1
    result = run_seed(strategy, prepared, 0, n_experiences=1, progress=False)
    assert result["final"] == {"a": 100.0, "b": 50.0}
    assert result["fused"] == 100.0
    raw, minmax = _raw_and_minmax(strategy)
    assert minmax == 75.0
    assert raw == 50.0  # b's margin (800 or 0.8) beats a's (0.2) in raw units


def test_model_predict_fuses_by_the_same_rule():
    X = {d: np.array([[x] for xs in TRAIN[d].values() for x in xs]) for d in "ab"}
    y = np.array([f"c{c}" for c in (0, 1) for _ in TRAIN["a"][c]])
    kinds = {"a": "features", "b": "features"}
    model = Model.fit(ScaledMeans, X=X, y=y, modalities=kinds, splits="train")
    test = {"a": np.array([[t[1]] for t in TEST]), "b": np.array([[t[2]] for t in TEST])}
    assert model.predict(test).tolist() == [f"c{t[0]}" for t in TEST]
    assert model.predict(test["b"], "b").tolist() == ["c1", "c0", "c0", "c1"]
    posterior = model.decision_function(test)
    np.testing.assert_allclose(posterior.sum(axis=1), 1.0)
    assert np.all(posterior[np.arange(4), [t[0] for t in TEST]] > 0.9)


# -- the rule's parts, against references computed here ---------------------------------------


def test_filled_gives_an_unscored_class_the_rows_lowest_score():
    from clfusion.experiment.fusion import filled

    S = np.array([[2.0, -np.inf, 5.0], [-np.inf, -np.inf, -np.inf], [1.0, 3.0, np.nan]])
    np.testing.assert_array_equal(filled(S), [[2.0, 2.0, 5.0], [0.0, 0.0, 0.0], [1.0, 3.0, 1.0]])


def test_spread_is_the_std_of_row_centred_scores():
    from clfusion.experiment.fusion import spread

    S = np.array([[0.0, 2.0], [1.0, 5.0]])
    assert spread(S) == pytest.approx(np.std([-1.0, 1.0, -2.0, 2.0]))
    assert spread(np.ones((3, 2))) == 1.0 and spread(np.zeros((0, 2))) == 1.0


def test_temperature_minimises_the_held_out_nll_and_follows_the_scores_scale():
    from clfusion.experiment.fusion import TEMPERATURE_RANGE, spread, temperature

    rng = np.random.default_rng(4)
    own = rng.integers(0, 3, 200)
    S = rng.normal(size=(200, 3))
    S[np.arange(200), own] += 1.5  # right more often than not, not always
    grid = np.exp(np.linspace(np.log(1e-3), np.log(1e3), 20001))
    z = S - S.max(axis=1, keepdims=True)
    nll = [-np.mean((z / t - np.log(np.exp(z / t).sum(1, keepdims=True)))[np.arange(200), own])
           for t in grid]  # fmt: skip
    best = grid[int(np.argmin(nll))]
    assert temperature(S, own) == pytest.approx(best, rel=2e-3)
    assert temperature(1000.0 * S, own) == pytest.approx(1000.0 * temperature(S, own), rel=1e-6)
    # always right by a wide margin: the search's floor, its spread over TEMPERATURE_RANGE
    sure = np.where(np.eye(3)[own] > 0, 50.0, 0.0)
    low = spread(sure) / TEMPERATURE_RANGE
    assert low <= temperature(sure, own) < 0.05 * spread(sure)


def test_posterior_is_the_softmax_of_the_fused_sum():
    from clfusion.experiment.fusion import posterior

    fused = np.array([[-1.0, -3.0, -2.0]])
    want = np.exp(fused) / np.exp(fused).sum()
    np.testing.assert_allclose(posterior(fused), want)
