"""Pairing rows of several domains into observations, and what the runner hands a fusing
strategy: fused rows of every modality, at every experience, evaluated on fused test rows."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from clfusion_strategies.naive_concat import NaiveConcat

from clfusion.core.errors import DataError
from clfusion.experiment import pairing
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.stream import DomainFeatures


def test_by_group_pairs_the_rows_of_each_shared_group():
    ya, ga = np.array([0, 1, 1, 0]), np.array(["g0", "g1", "g2", "g3"])
    # the other domain holds the same grasps in another order, plus one of its own
    yb, gb = np.array([1, 0, 0, 1, 2]), np.array(["g2", "g3", "g0", "g1", "solo"])
    pairs = pairing.pair([ya, yb], [ga, gb], np.random.default_rng(0))
    assert pairs.groups.tolist() == ["g0", "g1", "g2", "g3"]
    assert (ga[pairs.index[0]] == gb[pairs.index[1]]).all()
    assert pairs.y.tolist() == [0, 1, 1, 0]
    with pytest.raises(DataError, match="group 'g1' holds rows of classes"):
        pairing.pair([ya, np.array([1, 0, 0, 0, 2])], [ga, gb], np.random.default_rng(0))


def test_by_class_is_seeded_uses_every_row_and_cycles_the_shorter_side():
    ya = np.array([0, 0, 0, 1, 1, 3])
    yb = np.array([1, 0, 1, 0, 1, 2])  # class 2 and 3 are each missing from one domain
    none = [np.full(len(ya), ""), np.full(len(yb), "")]
    pairs = pairing.pair([ya, yb], none, np.random.default_rng(4))
    assert (ya[pairs.index[0]] == pairs.y).all() and (yb[pairs.index[1]] == pairs.y).all()
    assert sorted(pairs.y.tolist()) == [0, 0, 0, 1, 1, 1]  # max(3, 2) of 0, max(2, 3) of 1
    assert set(pairs.index[0]) == {0, 1, 2, 3, 4} and set(pairs.index[1]) == {0, 1, 2, 3, 4}
    again = pairing.pair([ya, yb], none, np.random.default_rng(4))
    assert all((a == b).all() for a, b in zip(pairs.index, again.index, strict=True))
    draws = {
        tuple(pairing.pair([ya, yb], none, np.random.default_rng(s)).index[1]) for s in range(8)
    }
    assert len(draws) > 1


def _domain(name: str, dim: int, n_per_class: int, tag: float) -> DomainFeatures:
    """Rows whose first column is their class and last column says which domain they are."""
    y = {s: np.repeat(np.arange(4), n) for s, n in (("train", n_per_class), ("test", 3))}
    X = {}
    rng = np.random.default_rng(len(name))
    for s, labels in y.items():
        X[s] = rng.normal(0, 0.1, (len(labels), dim)).astype(np.float32)
        X[s][:, 0] = labels
        X[s][:, -1] = tag
    groups = {s: np.full(len(v), "") for s, v in y.items()}
    X["unlabeled"], y["unlabeled"], groups["unlabeled"] = (
        np.zeros((0, 0), np.float32),
        np.zeros(0, np.int64),
        np.zeros(0, str),
    )
    return DomainFeatures(name, X, y, groups, np.arange(4))


class _Spy(NaiveConcat):
    name = "spy"

    def __init__(self, seed: int | None = 0) -> None:
        super().__init__(hidden=8, epochs=2, seed=seed)
        self.batches: list[tuple[str, np.ndarray, np.ndarray]] = []

    def partial_fit(self, X, y, domain):
        self.batches.append((domain, np.asarray(X), np.asarray(y)))
        return super().partial_fit(X, y, domain)


def test_runner_hands_a_fusing_strategy_fused_rows_at_every_experience(one_thread):
    domains = [_domain("a", 3, 5, 1.0), _domain("b", 2, 4, 2.0)]
    source = SimpleNamespace(name="toy", classes=["0", "1", "2", "3"])
    prepared = Prepared(source, {1: domains}, {})
    spy = _Spy()
    result = run_seed(spy, prepared, 0, n_experiences=2, batch_size=4, progress=False)
    seen = {dom for dom, _, _ in spy.batches}
    assert seen == {"a", "b"}
    for dom, X, y in spy.batches:
        # every row, in either domain's experiences, is [x_a | x_b] of one class
        assert X.shape[1] == 5, f"{dom}: a row of one modality only"
        assert (X[:, 2] == 1.0).all() and (X[:, 4] == 2.0).all()
        assert (X[:, 0] == y).all() and (X[:, 3] == y).all()
    # each domain's two experiences hand max(5, 4) paired rows of each of its classes
    per_domain = {d: sum(len(y) for dd, _, y in spy.batches if dd == d) for d in ("a", "b")}
    assert per_domain == {"a": 20, "b": 20}
    assert spy.layout_ == {"a": 3, "b": 2}
    assert set(result["a_t"]) == {"a", "b"} and np.isfinite(result["fused"])
