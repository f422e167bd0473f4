"""The Avalanche bridge's edges that the interop tests leave alone, each checked against a value
worked out by hand (written to kill what mutmut found surviving in ``interop/avalanche.py``):
the install message, ``to_avalanche``'s default ``k``, ``experience_of``'s dataset and stream
bookkeeping, ``arrays`` of an empty and of a one-row dataset, ``evaluate_on_avalanche``'s
default batch, its mismatch message, an experience with no test rows and a one-experience
stream's forgetting. Benchmarks here are plain objects (``train_stream``, ``test_stream``,
experiences with a ``dataset`` of ``(x, y)`` pairs), which is all the bridge reads."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from needs import installed

from clfusion.core.errors import UsageError
from clfusion.core.source import Source
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.stream import DomainFeatures, ExperienceInfo

pytestmark = installed("avalanche")


def _domain(width: int) -> DomainFeatures:
    """One domain of two classes, three train and two test rows each, ``width`` features."""
    y = {"train": np.array([0, 0, 0, 1, 1, 1]), "test": np.array([0, 0, 1, 1])}
    X = {
        s: np.arange(len(v) * width, dtype=np.float32).reshape(len(v), width) for s, v in y.items()
    }
    X["unlabeled"], y["unlabeled"] = np.zeros((0, width), np.float32), np.zeros(0, np.int64)
    groups = {s: np.array([""] * len(v)) for s, v in y.items()}
    return DomainFeatures("vision", X, y, groups, np.array([0, 1]))


class _Recorder:
    """A strategy that remembers its batch sizes and predicts class 0 everywhere."""

    def __init__(self) -> None:
        self.batches: list[int] = []

    def partial_fit(self, X: np.ndarray, y: np.ndarray, domain: str) -> None:
        self.batches.append(len(y))

    def end_experience(self, domain: str) -> None:
        pass

    def predict(self, X: np.ndarray, domain: str) -> np.ndarray:
        return np.zeros(len(X), np.int64)


def _bench(train: list[list[int]], test: list[list[int]]) -> SimpleNamespace:
    """Experiences whose datasets hold one feature row per label listed."""

    def exp(labels: list[int]) -> SimpleNamespace:
        return SimpleNamespace(dataset=[(torch.tensor([float(c)]), c) for c in labels])

    return SimpleNamespace(train_stream=[exp(t) for t in train], test_stream=[exp(t) for t in test])


def test_without_avalanche_the_message_says_how_to_install_it(monkeypatch):
    from clfusion.interop import avalanche, compat

    def missing():
        raise ImportError("No module named 'avalanche'")

    monkeypatch.setattr(compat, "import_avalanche", missing)
    with pytest.raises(UsageError) as err:
        avalanche.require_avalanche()
    want = "the Avalanche interop needs avalanche-lib: pip install 'clfusion[avalanche]'"
    assert str(err.value) == want


def test_to_avalanche_of_a_prepared_reads_its_features_of_one_layer_by_default():
    """A ``Prepared`` whose k=1 and k=2 features differ in width: the scenario holds k=1's."""
    from clfusion.interop.avalanche import to_avalanche

    prepared = Prepared(Source("p", ["a", "b"], []), {1: [_domain(2)], 2: [_domain(5)]}, {})
    plan = [ExperienceInfo(index=0, domain="vision", domain_index=0, classes=[0, 1])]
    for layers, width in ((None, 2), (2, 5)):
        args = () if layers is None else (layers,)
        exp = to_avalanche(prepared, plan, *args).train_stream[0]
        assert exp.dataset[0][0].shape == (width,)


def test_experience_of_builds_the_tensors_and_the_stream_bookkeeping():
    """Rows in float64 become float32 tensors, labels integer targets of task 0; the
    experience is the ``index``-th, its classes the last of ``history`` (of three, so the
    second is not the last), and the classes not seen yet (of ``outputs``) one last
    experience: 2 + 1 + 1 seen, 6 - 4 = 2 to come."""
    from clfusion.interop.avalanche import experience_of

    X = np.arange(12, dtype=np.float64).reshape(4, 3)
    y = np.array([2, 0, 1, 2], dtype=np.int32)
    exp = experience_of(X, y, index=2, history=[[1, 0], [3], [2]], outputs=6)
    x0 = exp.dataset[0][0]
    assert x0.dtype == torch.float32 and x0.tolist() == [0.0, 1.0, 2.0]
    assert [int(exp.dataset[i][1]) for i in range(4)] == [2, 0, 1, 2]
    assert list(exp.dataset.targets_task_labels) == [0, 0, 0, 0]
    assert len(exp.dataset) == 4
    assert exp.current_experience == 2 and exp.classes_in_this_experience == [2]
    assert exp.benchmark.n_classes_per_exp == [2, 1, 1, 2]
    assert exp.benchmark.classes_order == [1, 0, 3, 2, 4, 5]


def test_arrays_of_an_empty_and_of_a_one_row_dataset():
    from clfusion.interop.avalanche import arrays

    X, y = arrays([])
    assert X.shape == (0, 0) and X.dtype == np.float32
    assert y.shape == (0,) and y.dtype == np.int64
    X, y = arrays([(torch.tensor([1.5, 2.0]), torch.tensor(3))])
    assert X.tolist() == [[1.5, 2.0]] and y.tolist() == [3]


def test_evaluate_on_avalanche_learns_in_batches_of_32_by_default():
    from clfusion.interop.avalanche import evaluate_on_avalanche

    strategy = _Recorder()
    evaluate_on_avalanche(strategy, _bench([[0] * 40 + [1] * 30], [[0, 1]]))
    assert strategy.batches == [32, 32, 6]


def test_evaluate_on_avalanche_names_unpaired_experiences():
    from clfusion.interop.avalanche import evaluate_on_avalanche

    with pytest.raises(UsageError) as err:
        evaluate_on_avalanche(_Recorder(), _bench([[0], [1]], [[0]]))
    assert str(err.value) == (
        "the benchmark has 2 train and 1 test experiences; "
        "evaluate_on_avalanche pairs them position by position"
    )


@pytest.mark.filterwarnings("ignore:All-NaN slice:RuntimeWarning")  # forgetting of the None cell
def test_an_experience_without_test_rows_has_no_a_t_and_one_experience_forgets_nothing():
    """A first experience with no test rows: its a_t is NaN (no row to score) and its matrix
    cell None; the second, with two test rows of which the all-zeros strategy gets one, is 50.
    A stream of one experience has nothing to forget: 0.0, not the mean of nothing."""
    from clfusion.interop.avalanche import evaluate_on_avalanche

    got = evaluate_on_avalanche(_Recorder(), _bench([[0, 1], [2, 3]], [[], [0, 3]]))
    first, second = got["a_t"]["avalanche"]
    assert math.isnan(first) and second == 50.0
    assert got["matrix"] == [[None, None], [None, 50.0]]
    one = evaluate_on_avalanche(_Recorder(), _bench([[0, 1]], [[0, 1]]))
    assert one["forgetting"] == 0.0 and one["matrix"] == [[50.0]]
