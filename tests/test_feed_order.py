"""The order in which a strategy is fed, observed by the strategy itself through the runner:
an experience's labeled rows and the unlabeled rows routed to it come shuffled (an online
learner's result may depend on the order, and sorted rows would show it one class at a time),
in an order drawn from the stream seed, so the same seed feeds the same order again.

Each row's first feature is its id; the ids increase in the data's order (sorted by class).
"""

from __future__ import annotations

import numpy as np
import pytest

from clfusion.core.source import Source
from clfusion.core.strategy import Strategy
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.ssl import SSLConfig
from clfusion.experiment.stream import DomainFeatures

N_CLASSES, TRAIN, TEST = 4, 8, 2


class Recording(Strategy):
    """Learns nothing, rejects every unlabeled row, records the ids of what it is fed."""

    name = "recording"

    def __init__(self) -> None:
        self.fed: list[dict[str, list[int]]] = [{"labeled": [], "unlabeled": []}]
        self.known: set[int] = set()

    def partial_fit(self, X, y, domain):
        self.fed[-1]["labeled"] += X[:, 0].astype(int).tolist()
        self.known |= {int(c) for c in y}
        return self

    def partial_fit_unlabeled(self, X, domain):
        self.fed[-1]["unlabeled"] += X[:, 0].astype(int).tolist()
        return np.full(len(X), -1, dtype=np.int64)

    def end_experience(self, domain):
        self.fed.append({"labeled": [], "unlabeled": []})

    @property
    def classes_(self):
        return np.array(sorted(self.known))

    def decision_function(self, X, domain):
        return np.zeros((len(X), len(self.known)))

    def state_arrays(self):
        return {}

    def load_state_arrays(self, arrays):
        pass


def _domain(name: str, offset: int) -> DomainFeatures:
    X, y, groups = {}, {}, {}
    for split, per_class, start in (("train", TRAIN, 0), ("test", TEST, 1000)):
        labels = np.repeat(np.arange(N_CLASSES), per_class)
        ids = offset + start + np.arange(len(labels))
        X[split] = np.stack([ids, labels], axis=1).astype(np.float32)
        y[split], groups[split] = labels, np.array([""] * len(labels))
    X["unlabeled"], y["unlabeled"] = np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
    groups["unlabeled"] = np.zeros(0, "<U1")
    return DomainFeatures(name, X, y, groups, np.arange(N_CLASSES))


def _fed(seed: int, ssl: SSLConfig | None) -> tuple[list[dict], list[dict]]:
    source = Source("order", [f"c{c}" for c in range(N_CLASSES)], [])
    prepared = Prepared(source, {1: [_domain("A", 0), _domain("B", 100)]}, {}, [], 0.0)
    strategy = Recording()
    result = run_seed(strategy, prepared, seed, batch_size=3, progress=False, ssl=ssl)
    return strategy.fed[:-1], result["plan"]


def _ids(domain: str, classes: list[int]) -> set[int]:
    offset = {"A": 0, "B": 100}[domain]
    return {offset + c * TRAIN + i for c in classes for i in range(TRAIN)}


@pytest.mark.parametrize("seed", [0, 1])
def test_labeled_rows_come_shuffled_and_seeded(seed):
    fed, plan = _fed(seed, None)
    assert len(fed) == len(plan) == 4
    for got, exp in zip(fed, plan, strict=True):
        rows = got["labeled"]
        assert sorted(rows) == sorted(_ids(exp["domain"], exp["classes"]))  # each row once
        assert rows != sorted(rows)  # not in the data's order
        assert got["unlabeled"] == []
    assert _fed(seed, None)[0] == fed  # the same seed: the same order
    assert _fed(seed + 2, None)[0] != fed


@pytest.mark.parametrize("routing", ["pool", "experience"])
def test_routed_unlabeled_rows_come_shuffled_and_seeded(routing):
    ssl = SSLConfig("random", labeled=0.5, unlabeled=routing)
    fed, plan = _fed(0, ssl)
    for got, exp in zip(fed, plan, strict=True):
        rows = got["unlabeled"]
        everything = _ids(exp["domain"], list(range(N_CLASSES)))
        own = _ids(exp["domain"], exp["classes"])
        # half of each class's rows lost their labels; pool offers them all, experience
        # only those of the experience's classes
        assert len(rows) == len(set(rows)) == (16 if routing == "pool" else 8)
        assert set(rows) <= (everything if routing == "pool" else own)
        assert not set(rows) & set(got["labeled"])
        assert rows != sorted(rows)  # not in the pool's order
        assert got["labeled"] != sorted(got["labeled"])
    assert _fed(0, ssl)[0] == fed
    assert _fed(1, ssl)[0] != fed
