"""exFeCAM's pseudo-labelling: the temporary buffer, the cosine rule, and the prototype update."""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.common.prototypes import tukey
from clfusion_strategies.exfecam import ExFeCAM

from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.core.hookspecs import hookimpl
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import prepare
from clfusion.experiment.ssl import SSLConfig


def test_pseudo_labels_follow_the_cosine_rule_on_a_hand_made_case():
    """The paper's rule alone (``gate=0``)."""
    model = ExFeCAM(threshold=0.9, buffer_per_class=5, gate=0)
    # class 0 points along x, class 1 along y (non-negative, like ReLU features)
    X = np.array([[1.0, 0.0, 0.0], [2.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.1, 3.0, 0.0]])
    model.partial_fit(X, np.array([0, 0, 1, 1]), "d")
    assert {k: len(v) for k, v in model.buffer_.items()} == {("d", 0): 2, ("d", 1): 2}
    unlabeled = np.array(
        [
            [5.0, 0.0, 0.0],  # cos 1 with [1, 0, 0]        -> 0
            [0.0, 2.0, 0.1],  # cos ~0.9988 with [0, 1, 0]  -> 1
            [1.0, 1.0, 0.0],  # best cos ~0.74             -> rejected
            [0.0, 0.0, 1.0],  # cos 0 with all             -> rejected
            [1.0, 0.5, 0.0],  # best cos ~0.93 with [2, .1, 0] -> 0 (the most similar's label)
        ]
    )
    cos = (unlabeled / np.linalg.norm(unlabeled, axis=1, keepdims=True)) @ (
        X / np.linalg.norm(X, axis=1, keepdims=True)
    ).T
    expected = np.where(cos.max(1) >= 0.9, np.array([0, 0, 1, 1])[cos.argmax(1)], -1)
    assert expected.tolist() == [0, 1, -1, -1, 0]
    assert model.partial_fit_unlabeled(unlabeled, "d").tolist() == [0, 1, -1, -1, 0]
    # at the threshold exactly: accepted (cos([3, 4], [0, 1]) = 0.8 exactly in floating point)
    edge = ExFeCAM(threshold=0.8, gate=0)
    edge.partial_fit(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0, 1]), "d")
    assert edge.partial_fit_unlabeled(np.array([[3.0, 4.0], [3.1, 4.0]]), "d").tolist() == [1, -1]
    assert edge.partial_fit_unlabeled(np.array([[4.0, 3.0], [4.1, 2.9]]), "d").tolist() == [0, 0]
    edge = ExFeCAM(threshold=0.8000001, gate=0)
    edge.partial_fit(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0, 1]), "d")
    assert edge.partial_fit_unlabeled(np.array([[3.0, 4.0]]), "d").tolist() == [-1]


def test_a_class_that_returns_in_a_later_experience_is_buffered_afresh():
    """Class 0 is learned in experience 1 (12 rows, more than the buffer's 3) and again in
    experience 3 of the same domain (as ``clfusion learn`` adds rows of a class a model
    knows). The reservoir starts again from nothing: experience 3's buffer holds 3 of its own
    rows and labels its unlabeled rows. A reservoir count kept from experience 1 would index
    the emptied buffer (a KeyError) or leave the class unbuffered."""
    rng = np.random.default_rng(0)

    def along(axis: int, n: int, scale: float = 1.0) -> np.ndarray:
        """``n`` non-negative rows close to the ``axis`` direction (cosine above 0.95)."""
        rows = np.abs(rng.normal(scale=0.05, size=(n, 3)))
        rows[:, axis] = scale * (1.0 + rng.random(n))
        return rows

    model = ExFeCAM(threshold=0.9, buffer_per_class=3, gate=0, seed=0)
    first = np.vstack([along(0, 12), along(1, 12)])
    labels = np.repeat([0, 1], 12)
    order = np.arange(24).reshape(2, 12).T.ravel()  # 0, 12, 1, 13, ...: both in every batch
    for b in range(0, 24, 4):
        model.partial_fit(first[order[b : b + 4]], labels[order[b : b + 4]], "d")
    assert model.partial_fit_unlabeled(along(0, 2), "d").tolist() == [0, 0]
    model.end_experience("d")
    model.partial_fit(along(2, 6), np.full(6, 2), "d")
    model.end_experience("d")
    again = along(0, 8, scale=5.0)  # experience 3: class 0's new rows, told apart by scale
    for b in range(0, 8, 2):
        model.partial_fit(again[b : b + 2], np.zeros(2, dtype=np.int64), "d")
    assert list(model.buffer_) == [("d", 0)]
    buffered = model.buffer_[("d", 0)]
    assert len(buffered) == 3 and all((again == row).all(axis=1).any() for row in buffered)
    unlabeled = np.vstack([along(0, 3), along(1, 2)])  # class 1 is not in this experience
    assert model.partial_fit_unlabeled(unlabeled, "d").tolist() == [0, 0, 0, -1, -1]
    model.end_experience("d")
    assert model.buffer_ == {}


def test_exact_mode_prototype_equals_offline_prototype_of_labeled_and_accepted_rows():
    rng = np.random.default_rng(0)
    means = np.eye(6)[:2] * 3 + 0.5
    y = np.repeat([0, 1], 40)
    X = np.abs(means[y] + rng.normal(scale=0.4, size=(80, 6)))
    U = np.abs(means[np.repeat([0, 1], 30)] + rng.normal(scale=0.6, size=(60, 6)))
    # the Tukey space, where a prototype is the Tukey rows' own mean and processed covariance
    model = ExFeCAM(threshold=0.95, buffer_per_class=6, seed=3, space="tukey")
    order = rng.permutation(80)
    for b in range(0, 80, 16):  # online: labeled batches in random order
        model.partial_fit(X[order[b : b + 16]], y[order[b : b + 16]], "d")
    pseudo = np.concatenate(
        [model.partial_fit_unlabeled(U[i : i + 13], "d") for i in range(0, 60, 13)]
    )
    assert 0 < (pseudo >= 0).sum() < 60  # the threshold both accepts and rejects here
    model.end_experience("d")
    for cls in (0, 1):  # offline: one pass over the labeled rows and the rows accepted as cls
        rows = tukey(np.vstack([X[y == cls], U[pseudo == cls]]), model.beta)
        mean, cov = model.prototype("d", cls)
        assert model.moments_[("d", cls)].n == len(rows)
        np.testing.assert_allclose(mean, rows.mean(0), rtol=1e-10)
        np.testing.assert_allclose(
            cov, model._process(np.cov(rows, rowvar=False), len(rows)), rtol=1e-8
        )


def test_paper_mode_learns_pseudo_labeled_rows_as_a_batch():
    X = np.array([[1.0, 0.1], [0.9, 0.2], [1.1, 0.0]])
    model = ExFeCAM(mode="paper", threshold=0.9)
    model.partial_fit(X, np.zeros(3, dtype=np.int64), "d")
    before = model.paper_[("d", 0)][0].copy()
    U = np.array([[2.0, 0.1], [3.0, 0.3]])
    assert model.partial_fit_unlabeled(U, "d").tolist() == [0, 0]
    batch_mean = tukey(U, 0.5).mean(0)
    np.testing.assert_allclose(model.paper_[("d", 0)][0], (before + batch_mean) / 2)


def test_buffer_is_a_bounded_seeded_reservoir_and_is_not_saved(tmp_path):
    rng = np.random.default_rng(1)
    X = rng.uniform(size=(200, 4))
    y = np.repeat([0, 1], 100)
    order = rng.permutation(200)
    models = [ExFeCAM(buffer_per_class=7, seed=s) for s in (5, 5, 6)]
    for model in models:
        for b in range(0, 200, 23):
            model.partial_fit(X[order[b : b + 23]], y[order[b : b + 23]], "d")
    a, b, c = (m.buffer_ for m in models)
    assert all(len(v) == 7 for v in a.values())
    assert all(np.array_equal(a[k], b[k]) for k in a)  # same seed, same sample
    assert any(not np.array_equal(a[k], c[k]) for k in a)  # another seed, another sample
    for k, rows in a.items():  # buffered rows are real rows of that class
        assert all(any(np.array_equal(r, x) for x in X[y == k[1]]) for r in rows)
    # the buffer is state of the experience, not of the model
    models[0].finalise()
    arrays = models[0].state_arrays()
    assert not any("buffer" in key for key in arrays)
    size = models[0].memory_bytes()
    models[0].end_experience("d")
    assert models[0].buffer_ == {} and models[0].memory_bytes() == size
    # predicting mid-experience (after an explicit finalise) does not drop the buffer
    models[1].finalise()
    models[1].predict(X[:3], "d")
    assert len(models[1].buffer_) == 2
    path = tmp_path / "m.safetensors"
    models[1].save(path)
    from clfusion.core.strategy import load_strategy

    loaded = load_strategy(path, registry.strategies())
    assert loaded.buffer_ == {} and loaded.cosine_threshold == 0.8


def test_no_buffer_means_no_pseudo_labels():
    model = ExFeCAM(buffer_per_class=0, threshold=-1.0)
    model.partial_fit(np.eye(3), np.arange(3), "d")
    assert model.partial_fit_unlabeled(np.eye(3), "d").tolist() == [-1, -1, -1]
    other = ExFeCAM()
    other.partial_fit(np.eye(3), np.arange(3), "d")
    assert other.partial_fit_unlabeled(np.eye(3), "e").tolist() == [-1, -1, -1]


@pytest.mark.parametrize(
    "params, message",
    [
        ({"threshold": 1.5}, "threshold is a cosine similarity"),
        ({"threshold": "high"}, "threshold is a cosine similarity"),
        ({"buffer_per_class": -1}, "buffer_per_class must be"),
        ({"buffer_per_class": 2.5}, "buffer_per_class must be"),
        ({"seed": "x"}, "seed must be an integer"),
    ],
)
def test_bad_pseudo_label_parameters(params, message):
    with pytest.raises(UsageError, match=message):
        ExFeCAM.from_params(params)


class BufferWatch:
    """A lifecycle plugin that looks at the strategy's buffer around every experience."""

    def __init__(self, model: ExFeCAM) -> None:
        self.model = model
        self.before: list[int] = []
        self.after: list[int] = []

    @hookimpl
    def clfusion_before_experience(self, run, experience):
        self.before.append(len(self.model.buffer_))

    @hookimpl
    def clfusion_after_experience(self, run, experience, metrics):
        self.after.append(len(self.model.buffer_))


def test_buffer_is_empty_after_each_experience_of_a_real_stream(digits_npz):
    source = registry.lookup("benchmarks", "folder").build(digits_npz)
    prepared = prepare(source, {2}, progress=False)
    model = ExFeCAM(threshold=0.9)
    seen: list[int] = []
    end = model.end_experience

    def spy(domain):  # the buffer is full right before the experience ends
        seen.append(len(model.buffer_))
        end(domain)

    model.end_experience = spy
    watch = BufferWatch(model)
    manager = registry.get_plugin_manager()
    manager.register(watch)
    try:
        result = run_seed(model, prepared, 0, progress=False, ssl=SSLConfig("random", 0.7))
    finally:
        manager.unregister(watch)
    assert seen == [2] * 10  # two classes buffered in every experience
    assert watch.before == [0] * 10 and watch.after == [0] * 10
    assert result["ssl"]["accepted"] > 0


def _clusters(rng: np.random.Generator, centres: np.ndarray, n: int) -> tuple:
    """Non-negative rows around each centre (ReLU-like features), ``n`` per class."""
    X = np.concatenate([np.abs(c + 0.15 * rng.normal(size=(n, centres.shape[1]))) for c in centres])
    return X, np.repeat(np.arange(len(centres)), n)


def test_gate_rejects_rows_of_classes_outside_the_buffer():
    """Classes 0 and 1 are being learned; the pool also holds classes 2 and 3, whose rows
    are as cosine-similar to the buffer as the threshold allows. The paper's rule alone takes
    them in; the gate keeps (nearly all of) them out and still takes most rows of 0 and 1."""
    rng = np.random.default_rng(0)
    centres = 1.0 + 0.6 * rng.random(size=(4, 8))  # all-positive: every cosine is high
    X, y = _clusters(rng, centres, 60)
    learned = y < 2
    pool, truth = _clusters(rng, centres, 30)
    outcome = {}
    for gate in (0, 0.9):
        model = ExFeCAM(threshold=0.9, buffer_per_class=10, gate=gate)
        model.partial_fit(X[learned], y[learned], "d")
        outcome[gate] = model.partial_fit_unlabeled(pool, "d")
    foreign = truth >= 2
    assert (outcome[0][foreign] >= 0).mean() > 0.8  # the cosine rule accepts other classes
    assert (outcome[0.9][foreign] >= 0).mean() <= 0.05
    own = outcome[0.9][~foreign]
    assert (own >= 0).mean() > 0.5 and (own[own >= 0] == truth[~foreign][own >= 0]).all()


def test_default_gate_rejects_every_row_of_a_class_not_learned_yet():
    """Under ``pool`` routing the rows of classes still to come are offered. They lie far from
    every learned class but are cosine-similar to the buffer (all-positive features): the
    paper's rule alone takes them, the default gate none, while rows of the classes being
    learned still pass."""
    rng = np.random.default_rng(5)
    centres = 1.0 + 2.0 * rng.random(size=(6, 8))
    X, y = _clusters(rng, centres, 60)
    pool, truth = _clusters(rng, centres, 40)
    outcome = {}
    for gate in (0, None):
        model = ExFeCAM(threshold=0.5, gate=gate)
        model.partial_fit(X[y < 2], y[y < 2], "d")
        model.end_experience("d")
        model.partial_fit(X[(y >= 2) & (y < 4)], y[(y >= 2) & (y < 4)], "d")
        outcome[gate] = model.partial_fit_unlabeled(pool, "d")
    future, current = truth >= 4, (truth >= 2) & (truth < 4)
    assert (outcome[0][future] >= 0).mean() > 0.5  # the cosine rule alone takes them
    pseudo = outcome[None]
    assert (pseudo[future] == -1).all() and (pseudo[truth < 2] == -1).all()
    taken = pseudo[current] >= 0
    assert taken.any() and (pseudo[current][taken] == truth[current][taken]).all()


def test_distance_gate_needs_the_nearest_class_and_a_distance_within_its_limit():
    from clfusion_strategies.common.gate import calibrated_limit, distance_gate

    dist = np.array([[1.0, 5.0], [4.0, 3.0], [2.0, 9.0], [0.5, 0.4]])
    classes = np.array([3, 8])
    candidate = np.array([3, 3, 3, 8])
    limits = {3: 1.5, 8: 0.3}
    # row 0 nearest 3 within 1.5; row 1 nearest 8; row 2 beyond 3's limit; row 3 beyond 8's
    assert distance_gate(dist, classes, candidate, limits).tolist() == [True, False, False, False]
    assert distance_gate(dist, classes, candidate, {8: 1.0}).tolist() == [False] * 3 + [True]
    assert calibrated_limit(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), 0.25) == 2.0
    assert calibrated_limit(np.zeros(0), 0.5) == 0.0


def test_gate_rejects_a_row_nearer_an_earlier_class():
    """A class learned in an earlier experience has no buffered rows, but its prototype
    still claims its rows: they are not pseudo-labeled as a current class."""
    rng = np.random.default_rng(1)
    centres = 1.0 + 0.6 * rng.random(size=(3, 8))
    X, y = _clusters(rng, centres, 60)
    model = ExFeCAM(threshold=0.5, buffer_per_class=10)
    model.partial_fit(X[y == 0], y[y == 0], "d")
    model.end_experience("d")
    model.partial_fit(X[y > 0], y[y > 0], "d")
    pool, truth = _clusters(rng, centres, 30)
    pseudo = model.partial_fit_unlabeled(pool, "d")
    assert (pseudo[truth == 0] == -1).all()
    # the default gate (the 0.25 quantile of held-out distances) still takes a share of the
    # current classes' rows, and labels them right
    taken = pseudo[truth > 0] >= 0
    assert taken.mean() > 0.2 and (pseudo[truth > 0][taken] == truth[truth > 0][taken]).all()


def test_the_threshold_still_rejects_when_the_gate_is_on():
    """The gate (on by default, 0.25) adds checks to the cosine rule, it does not replace it. A
    row at class 0's prototype (distance 0: nearest prototype, within every gate limit) but
    less cosine-similar to every buffered row than the threshold is rejected; a threshold
    just below its similarity takes it."""
    rng = np.random.default_rng(4)
    X, y = _clusters(rng, 1.0 + 0.6 * rng.random(size=(2, 6)), 10)
    # Tukey's beta = 0.5: this row's transform is the mean of class 0's transformed rows
    at_mean = np.mean(np.sqrt(X[y == 0]), axis=0, keepdims=True) ** 2
    unit = X / np.linalg.norm(X, axis=1, keepdims=True)
    best = float((unit @ (at_mean / np.linalg.norm(at_mean)).T).max())
    assert best < 0.9999
    outcome = {}
    for threshold in (best - 1e-6, (best + 1.0) / 2):
        model = ExFeCAM(threshold=threshold, buffer_per_class=10)
        assert model.gate_quantile == 0.8
        model.partial_fit(X, y, "d")  # every row buffered (10 per class)
        outcome[threshold] = model.partial_fit_unlabeled(at_mean, "d").tolist()
    assert list(outcome.values()) == [[0], [-1]]


def test_moments_without_rows_equal_the_moments_of_the_rest():
    from clfusion_strategies.common.prototypes import RunningMoments

    rng = np.random.default_rng(2)
    X = rng.normal(size=(40, 5))
    full = RunningMoments(5)
    full.update(X)
    rest = full.without(X[::3])
    keep = np.ones(40, dtype=bool)
    keep[::3] = False
    assert rest.n == keep.sum()
    assert np.allclose(rest.mean, X[keep].mean(axis=0))
    assert np.allclose(rest.covariance(), np.cov(X[keep], rowvar=False))


@pytest.mark.parametrize(
    "params, message",
    [
        ({"gate": 1.5}, "gate is a quantile in [0, 1]"),
        ({"gate": "yes"}, "gate is a quantile"),
        ({"mode": "paper", "gate": 0.9}, "gate needs mode=exact"),
    ],
)
def test_bad_gate(params, message):
    with pytest.raises(UsageError, match=message.replace("[", r"\[").replace("]", r"\]")):
        ExFeCAM(**params)
    assert ExFeCAM(mode="paper").gate_quantile == 0 and ExFeCAM().gate_quantile == 0.8


# -- held pseudo-labels, a share of the labeled rows (strategies/common/pseudo.py) -------------


def test_nearest_share_keeps_each_classes_nearest_rows():
    from clfusion_strategies.common.pseudo import nearest_share

    labels = np.array([0, 1, 0, 0, 1, 0, 2])
    dist = np.array([5.0, 1.0, 1.0, 3.0, 2.0, 2.0, 0.5])
    # class 0: 4 labeled rows, share 0.5 -> its 2 nearest (rows 2 and 5); class 1: 1 labeled
    # row -> none; class 2: no labeled row this experience -> none
    kept = nearest_share(labels, dist, {0: 4, 1: 1}, 0.5)
    np.testing.assert_array_equal(kept, [2, 5])
    np.testing.assert_array_equal(
        nearest_share(labels, dist, {0: 4, 1: 4}, 10.0), [0, 1, 2, 3, 4, 5]
    )
    assert nearest_share(labels, dist, {0: 4}, 0.0).size == 0


def _two_classes(seed=0, n=20, dim=6):
    """Two classes along two axes (cosine tells them apart), noise 0.5."""
    rng = np.random.default_rng(seed)
    y = np.repeat([0, 1], n)
    return 0.5 * rng.normal(size=(2 * n, dim)) + 4.0 * np.eye(dim)[y], y


def test_held_rows_wait_for_the_end_and_a_share_of_them_is_learned():
    X, y = _two_classes()
    model = ExFeCAM(pseudo_share=0.5, gate=0, threshold=-1.0).partial_fit(X[::2], y[::2], "d")
    model.finalise()
    before = {c: model.moments_[("d", c)].n for c in (0, 1)}
    scores = model.decision_function(X, "d")
    pseudo = model.partial_fit_unlabeled(X[1::2], "d")
    assert (pseudo >= 0).sum() == 20  # every row a candidate (threshold -1, no gate)
    np.testing.assert_array_equal(model.decision_function(X, "d"), scores)  # not learned yet
    assert {c: model.moments_[("d", c)].n for c in (0, 1)} == before
    model.end_experience("d")
    # 10 labeled rows a class this experience: at most 5 pseudo-labeled rows each join it
    assert {c: model.moments_[("d", c)].n - before[c] for c in (0, 1)} == {0: 5, 1: 5}
    assert not model._held


def test_held_rows_kept_are_the_nearest_to_the_labeled_prototype():
    X, y = _two_classes(seed=1)
    model = ExFeCAM(pseudo_share=0.1, gate=0, threshold=-1.0).partial_fit(X[::2], y[::2], "d")
    near, far = X[y == 0][1:2], X[y == 0][3:4] + [[0, 0, 0, 0, 0, 2.5]]  # off its axis
    mean = model.moments_[("d", 0)].mean.copy()
    assert list(model.partial_fit_unlabeled(np.vstack([far, near]), "d")) == [0, 0]
    model.end_experience("d")  # 10 labeled rows x 0.1: one row joins class 0, the near one
    learned = model.moments_[("d", 0)]
    expected = (10 * mean + model._features(near)[0]) / 11
    np.testing.assert_allclose(learned.mean, expected, atol=1e-12)


def test_pseudo_share_is_for_the_exact_mode():
    with pytest.raises(UsageError, match="pseudo_share needs mode=exact"):
        ExFeCAM(mode="paper", pseudo_share=0.5)
    assert ExFeCAM(mode="paper").pseudo_share_in_force is None
    assert ExFeCAM().pseudo_share_in_force == 1.9
