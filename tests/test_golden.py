"""Golden values: a scripted strategy over a hand-built two-domain stream, through the runner.

The strategy's predictions are fixed by a script, so every number of results.json can be
worked out by hand (below, in the comments) and is checked to 1e-12: the plan, the accuracy
matrix, a_t, A_T, A_D, the final and fused accuracies, forgetting, and the mean and standard
deviation over seeds (sample standard deviation, ddof=1). The run goes through
``runner.run_seed`` and ``runner.summarise``, so a slip in the runner's bookkeeping (which test
rows an a_t counts, which row of the matrix an experience writes, how A_T and A_D average) fails
here, not only a slip in ``metrics.py``.

The stream. Classes 0-3; domain ``A`` has every class, domain ``B`` lacks class 3. Test samples
per class: A {0: 4, 1: 2, 2: 4, 3: 2}, B {0: 2, 1: 4, 2: 2}; sample p of class c has the
features (c, p) and the group "c-p" in both domains (so the fused accuracy pairs them). Two
experiences per domain; the class orders are ``default_rng(seed).permutation(4)``: seed 0
[2, 0, 1, 3], seed 1 [0, 1, 2, 3].

The script. A class's *age* is the number of experiences (of any domain) learned after the one
that taught it, in that domain. Test sample p of a class of age a is predicted right iff
p < K[a]; otherwise as the smallest known class other than its own. The strategy of seed 0 has
K = [3, 4, 1, 0] (it gets better once, then forgets), that of seed 1 K = [4, 3, 2, 1].
"""

from __future__ import annotations

import numpy as np
import pytest

from clfusion.core.source import Source
from clfusion.core.strategy import Strategy
from clfusion.experiment.loop import run_seed, summarise
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.stream import DomainFeatures

TEST_COUNTS = {"A": {0: 4, 1: 2, 2: 4, 3: 2}, "B": {0: 2, 1: 4, 2: 2}}
SCRIPTS = {0: [3, 4, 1, 0], 1: [4, 3, 2, 1]}
N = None  # a matrix cell of an experience not learned yet


class Scripted(Strategy):
    """Predicts from its script and the features (class, position); learns nothing else."""

    name = "scripted"

    def __init__(self, script: tuple[int, ...] = (1,)) -> None:
        self.script = script
        self.learned: list[tuple[str, set[int]]] = []
        self.current: set[int] = set()

    def partial_fit(self, X, y, domain):
        assert np.array_equal(X[:, 0].astype(int), y)  # the runner hands rows with their labels
        self.current |= {int(c) for c in y}
        return self

    def end_experience(self, domain):
        self.learned.append((domain, self.current))
        self.current = set()

    @property
    def classes_(self):
        return np.array(sorted(set().union(*(c for _, c in self.learned), self.current)))

    def decision_function(self, X, domain):
        known = self.classes_
        scores = np.zeros((len(X), len(known)))
        for row, (c, p) in enumerate(X.astype(int)):
            taught = [i for i, (d, cs) in enumerate(self.learned) if d == domain and c in cs]
            # a class not learned in this domain yet (only the fused accuracy scores it, and
            # drops it) is wrong
            age = len(self.learned) - 1 - taught[0] if taught else len(self.script)
            right = age < len(self.script) and p < self.script[age]
            pred = c if right else min(int(k) for k in known if k != c)
            scores[row, np.flatnonzero(known == pred)[0]] = 1.0
        return scores

    def state_arrays(self):
        return {"script": np.array(self.script)}

    def load_state_arrays(self, arrays):
        self.script = tuple(arrays["script"].tolist())


def _domain(name: str) -> DomainFeatures:
    X, y, groups = {}, {}, {}
    train = [(c, p) for c in TEST_COUNTS[name] for p in range(3)]
    test = [(c, p) for c, n in TEST_COUNTS[name].items() for p in range(n)]
    for split, rows in (("train", train), ("test", test)):
        X[split] = np.array(rows, dtype=np.float32)
        y[split] = np.array([c for c, _ in rows], dtype=np.int64)
        groups[split] = np.array([f"{c}-{p}" for c, p in rows])
    X["unlabeled"] = np.zeros((0, 2), np.float32)
    y["unlabeled"] = np.zeros(0, np.int64)
    groups["unlabeled"] = np.zeros(0, "<U1")
    return DomainFeatures(name, X, y, groups, np.unique(y["train"]))


def _prepared() -> Prepared:
    source = Source("golden", ["c0", "c1", "c2", "c3"], [])
    return Prepared(source, {1: [_domain("A"), _domain("B")]}, {}, ["a note"], 2.5)


@pytest.fixture
def golden() -> dict:
    prepared = _prepared()
    per_seed = [
        run_seed(Scripted(tuple(SCRIPTS[s])), prepared, s, n_experiences=2, batch_size=3,
                 progress=False)
        for s in (0, 1)
    ]  # fmt: skip
    return summarise("scripted", "golden", {"script": "per seed"}, per_seed, prepared)


def _plan(a0, a1, b0, b1):
    return [
        {"index": 0, "domain": "A", "domain_index": 0, "classes": a0},
        {"index": 1, "domain": "A", "domain_index": 1, "classes": a1},
        {"index": 2, "domain": "B", "domain_index": 0, "classes": b0},
        {"index": 3, "domain": "B", "domain_index": 1, "classes": b1},
    ]


# Seed 0, K = [3, 4, 1, 0]; plan A[2, 0], A[1, 3], B[2, 0], B[1] (B lacks 3: 3 classes split
# into experiences of 2 and 1). Right answers per class after each experience, "right/test":
#   after 0: A{2: 3/4, 0: 3/4}                                   R[0] = [6/8]
#   after 1: A{2: 4/4, 0: 4/4} A{1: 2/2, 3: 2/2}                 R[1] = [8/8, 4/4]
#   after 2: A{2: 1/4, 0: 1/4} A{1: 2/2, 3: 2/2} B{2: 2/2, 0: 2/2}
#                                                                R[2] = [2/8, 4/4, 4/4]
#   after 3: A{2: 0, 0: 0} A{1: 1/2, 3: 1/2} B{2: 2/2, 0: 2/2} B{1: 3/4}
#                                                                R[3] = [0/8, 2/4, 4/4, 3/4]
# a_t(A) = [6/8, (8 + 4)/12], a_t(B) = [4/4, (4 + 3)/8]
SEED0 = {
    "plan": _plan([2, 0], [1, 3], [2, 0], [1]),
    "matrix": [
        [75.0, N, N, N],
        [100.0, 100.0, N, N],
        [25.0, 100.0, 100.0, N],
        [0.0, 50.0, 100.0, 75.0],
    ],  # fmt: skip
    "a_t": {"A": [75.0, 100.0], "B": [100.0, 87.5]},
    "A_T": {"A": 87.5, "B": 93.75},
    "A_D": 90.625,
    # final: A (0 + 1 + 0 + 1) / 12, B (2 + 3 + 2) / 8
    "final": {"A": 100 * 2 / 12, "B": 87.5},
    # forgetting of experience j: max over rows j..2 minus row 3:
    # (100 - 0) [not 75 - 0: the best row, not the first], (100 - 50), (100 - 100)
    "forgetting": 50.0,
    # fused over the groups both domains have, 0-0 0-1 1-0 1-1 2-0 2-1. The fusion's
    # temperatures are fitted on each domain's training rows (p = 0, 1, 2, scored in sample:
    # Scripted keeps the default held_out_scores): B's classes are of age 0 or 1 when fused,
    # K[0] = 3 and K[1] = 4 make B right on every training row, so B's temperature is the
    # search's floor (its spread / TEMPERATURE_RANGE) and A's, which errs on its old classes,
    # far above it: B decides every group it can score. B is right on all six after experience
    # 3, and on {0, 2} after experience 2 (its classes of age 0): 6/6 and 4/4.
    "fused": 100.0,
    "fused_a_t": {"B": [100.0, 100.0]},
}

# Seed 1, K = [4, 3, 2, 1]; plan A[0, 1], A[2, 3], B[0, 1], B[2]:
#   after 0: A{0: 4/4, 1: 2/2}                                   R[0] = [6/6]
#   after 1: A{0: 3/4, 1: 2/2} A{2: 4/4, 3: 2/2}                 R[1] = [5/6, 6/6]
#   after 2: A{0: 2/4, 1: 2/2} A{2: 3/4, 3: 2/2} B{0: 2/2, 1: 4/4}
#                                                                R[2] = [4/6, 5/6, 6/6]
#   after 3: A{0: 1/4, 1: 1/2} A{2: 2/4, 3: 2/2} B{0: 2/2, 1: 3/4} B{2: 2/2}
#                                                                R[3] = [2/6, 4/6, 5/6, 2/2]
SEED1 = {
    "plan": _plan([0, 1], [2, 3], [0, 1], [2]),
    "matrix": [
        [100.0, N, N, N],
        [500 / 6, 100.0, N, N],
        [400 / 6, 500 / 6, 100.0, N],
        [200 / 6, 400 / 6, 500 / 6, 100.0],
    ],  # fmt: skip
    "a_t": {"A": [100.0, 100 * 11 / 12], "B": [100.0, 87.5]},
    "A_T": {"A": (100 + 100 * 11 / 12) / 2, "B": 93.75},
    "A_D": ((100 + 100 * 11 / 12) / 2 + 93.75) / 2,
    "final": {"A": 100 * 6 / 12, "B": 87.5},
    # (100 - 200/6), (100 - 400/6), (100 - 500/6)
    "forgetting": (300 - 1100 / 6) / 3,
    # B's classes are of age 0 or 1 when fused (K[0] = 4, K[1] = 3 >= its 3 training rows a
    # class): right on every training row, so B decides (seed 0's comment): B is right on all
    # groups after experience 3 and on {0, 1} after experience 2
    "fused": 100.0,
    "fused_a_t": {"B": [100.0, 100.0]},
}


def _close(got, want):
    if isinstance(want, dict):
        assert set(got) == set(want)
        for k in want:
            _close(got[k], want[k])
    elif isinstance(want, list):
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            _close(g, w)
    elif want is None:
        assert got is None
    elif isinstance(want, float):
        assert got == pytest.approx(want, abs=1e-12, rel=0)
    else:
        assert got == want


@pytest.mark.parametrize("seed, want", [(0, SEED0), (1, SEED1)])
def test_per_seed_values_are_the_hand_computed_ones(golden, seed, want):
    got = golden["per_seed"][seed]
    assert got["seed"] == seed
    for key, value in want.items():
        _close(got[key], value)


def _mean_std(a: float, b: float) -> dict:
    # two seeds: mean (a + b) / 2, sample standard deviation (ddof=1) |a - b| / sqrt(2)
    return {"mean": (a + b) / 2, "std": abs(a - b) / np.sqrt(2)}


def test_summary_is_mean_and_sample_std_over_seeds(golden):
    assert golden["seeds"] == [0, 1] and golden["domains"] == ["A", "B"]
    assert golden["classes"] == ["c0", "c1", "c2", "c3"] and golden["notes"] == ["a note"]
    _close(golden["A_D"], _mean_std(90.625, SEED1["A_D"]))
    # the seeds' A_D differ by 25/6: the std is 25/6/sqrt(2) = 2.946 (ddof=0 would give 2.083)
    assert golden["A_D"]["std"] == pytest.approx(25 / 6 / np.sqrt(2), abs=1e-12)
    _close(golden["A_T"], {d: _mean_std(SEED0["A_T"][d], SEED1["A_T"][d]) for d in "AB"})
    _close(golden["final"], {d: _mean_std(SEED0["final"][d], SEED1["final"][d]) for d in "AB"})
    _close(golden["forgetting"], _mean_std(50.0, SEED1["forgetting"]))
    _close(golden["fused"], _mean_std(SEED0["fused"], SEED1["fused"]))
    _close(golden["a_t"], {d: [SEED0["a_t"][d], SEED1["a_t"][d]] for d in "AB"})
    _close(golden["fused_a_t"], {"B": [SEED0["fused_a_t"]["B"], SEED1["fused_a_t"]["B"]]})
    assert golden["memory_bytes"] == 4 * 8 and golden["prepare_seconds"] == 2.5


def test_one_seed_has_zero_std(golden):
    result = summarise("scripted", "golden", {}, golden["per_seed"][:1], _prepared())
    assert result["A_D"] == {"mean": 90.625, "std": 0.0}
