"""A_D over a stream whose domains have different numbers of experiences, by hand.

A_D is the mean over domains of A_T, each A_T the mean of its domain's a_t (the paper's Eq. 1).
Where every domain has the same number of experiences that equals the mean of every a_t pooled;
here domain ``A`` has two experiences and ``B`` one, so the two differ (87.5 against 83.3).

The stream: classes 0-3; ``A`` has every class, ``B`` only 0 and 1; one train and one test row
per class, features ``(class, 0)``. The automatic plan (no ``--experiences``: two classes per
experience) gives ``A`` two experiences and ``B`` one.

The strategy answers right exactly for the classes of the experience it learned last in the
domain scored, and predicts every other row as the smallest of those classes.
"""

from __future__ import annotations

import numpy as np
import pytest

from clfusion.core.source import Source
from clfusion.core.strategy import Strategy
from clfusion.experiment.loop import run_seed, summarise
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.stream import DomainFeatures

CLASSES = {"A": [0, 1, 2, 3], "B": [0, 1]}


class LastExperienceOnly(Strategy):
    """Right on its domain's last experience's classes, wrong on every other row."""

    name = "last-experience-only"

    def __init__(self) -> None:
        self.last: dict[str, set[int]] = {}
        self.known: set[int] = set()
        self.current: set[int] = set()

    def partial_fit(self, X, y, domain):
        self.current |= {int(c) for c in y}
        return self

    def end_experience(self, domain):
        self.last[domain] = self.current
        self.known |= self.current
        self.current = set()

    @property
    def classes_(self):
        return np.array(sorted(self.known | self.current))

    def decision_function(self, X, domain):
        known = self.classes_
        last = self.last.get(domain, set())
        scores = np.zeros((len(X), len(known)))
        for row, c in enumerate(X[:, 0].astype(int)):
            pred = c if c in last else min(last or known)
            scores[row, np.flatnonzero(known == pred)[0]] = 1.0
        return scores

    def state_arrays(self):
        return {}

    def load_state_arrays(self, arrays):
        pass


def _domain(name: str) -> DomainFeatures:
    rows = np.array([[c, 0] for c in CLASSES[name]], dtype=np.float32)
    y = np.array(CLASSES[name], dtype=np.int64)
    X = {"train": rows, "test": rows.copy(), "unlabeled": np.zeros((0, 2), np.float32)}
    labels = {"train": y, "test": y.copy(), "unlabeled": np.zeros(0, np.int64)}
    groups = {"train": np.array([""] * len(y)), "test": np.array([""] * len(y))}
    groups["unlabeled"] = np.zeros(0, "<U1")
    return DomainFeatures(name, X, labels, groups, y.copy())


@pytest.mark.parametrize("seed", [0, 1])
def test_a_d_is_the_mean_over_domains_of_a_t_with_uneven_experiences(seed):
    source = Source("uneven", ["c0", "c1", "c2", "c3"], [])
    prepared = Prepared(source, {1: [_domain("A"), _domain("B")]}, {}, [], 0.0)
    result = run_seed(LastExperienceOnly(), prepared, seed, batch_size=2, progress=False)
    assert [e["domain"] for e in result["plan"]] == ["A", "A", "B"]
    # A after its first experience: 2 of its 2 test rows right; after its second: the 2 rows
    # of the second experience's classes right, the 2 of the first wrong. B: 2 of 2.
    assert result["a_t"] == {"A": [100.0, 50.0], "B": [100.0]}
    assert result["A_T"] == {"A": 75.0, "B": 100.0}
    assert result["A_D"] == 87.5  # (75 + 100) / 2; every a_t pooled would be 250 / 3
    summary = summarise("last-experience-only", "uneven", {}, [result], prepared)
    assert summary["A_D"] == {"mean": 87.5, "std": 0.0}
