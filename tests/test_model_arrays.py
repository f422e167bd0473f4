"""The saved model's estimator verbs over arrays (:mod:`clfusion.model.arrays`): ``fit`` /
``learn`` / ``partial_fit`` of decoded samples equal the same rows learned from a folder,
``predict`` / ``decision_function`` / ``score`` / ``classes_`` agree with each other and with
the per-domain ``classify``, and every wrong input is one ``DataError`` line naming the
domain, what was expected and what came."""

from __future__ import annotations

import numpy as np
import pytest
from featurefolder import rows_folder

from clfusion import Model
from clfusion.core import registry
from clfusion.core.errors import DataError, UsageError


@pytest.fixture(scope="module")
def digits():
    """scikit-learn's digits as feature vectors: every fourth row a test row."""
    from sklearn.datasets import load_digits

    X, y = load_digits(return_X_y=True)
    test = np.arange(len(y)) % 4 == 0
    return X, y.astype(str), test


def _rows(digits, classes, test=False):
    X, y, is_test = digits
    keep = np.isin(y, [str(c) for c in classes]) & (is_test == test)
    return X[keep], y[keep]


@pytest.fixture(scope="module")
def six(digits):
    X, y = _rows(digits, range(6))
    # splits="train": declared rows, so fit carves no test rows it would learn anyway (fast)
    return Model.fit(
        "exfecam", X={"pixels": X}, y=y, modalities={"pixels": "features"}, splits="train"
    )


def test_array_fit_and_learn_equal_the_folder_way(digits, tmp_path):
    X6, y6 = (a[::3] for a in _rows(digits, range(3)))  # few rows: one file per row
    X2, y2 = (a[::3] for a in _rows(digits, (3,)))
    Xt, yt = _rows(digits, range(4), test=True)
    kinds = {"pixels": "features"}
    arrays = Model.fit("exfecam", X=X6, y=y6, domain="pixels", modalities=kinds, splits="train")
    assert arrays.partial_fit(X2, y2) is arrays  # one domain: domain= may be left out
    folders = Model.fit("exfecam", data=rows_folder(tmp_path / "a", X6, y6))
    folders.learn(rows_folder(tmp_path / "b", X2, y2))
    assert list(arrays.classes_) == list(folders.classes_) == ["0", "1", "2", "3"]
    np.testing.assert_allclose(
        arrays.decision_function(Xt), folders.decision_function(Xt), rtol=1e-9
    )
    assert (arrays.predict(Xt) == folders.predict(Xt)).all()
    # and both are exfecam itself fed the same rows (class by class, one experience per call)
    strategy = registry.strategies()["exfecam"].from_params({})
    for X, y in ((X6, y6), (X2, y2)):
        for c in np.unique(y):
            strategy.partial_fit(X[y == c], np.full((y == c).sum(), int(c)), "pixels")
        strategy.end_experience("pixels")
    assert arrays.score(Xt, yt) == np.mean(strategy.predict(Xt, "pixels").astype(str) == yt)
    assert arrays.history[-1] == {"learn": "arrays"}


def test_predict_agrees_with_decision_function_and_classify(six, digits):
    Xt, yt = _rows(digits, range(8), test=True)
    scores = six.decision_function(Xt)
    names, unknown = six.predict(Xt, return_unknown=True)
    assert scores.shape == (len(Xt), 6) and unknown.dtype == bool and unknown.shape == (len(Xt),)
    assert list(names) == [six.classes_[i] for i in np.argmax(scores, axis=1)]
    low = six.classify("pixels", list(Xt))
    assert list(names) == low[0] and (unknown == low[2]).all()
    np.testing.assert_array_equal(scores, low[3])
    novel = ~np.isin(yt, [str(d) for d in range(6)])
    assert unknown[novel].mean() > unknown[~novel].mean()  # 6 and 7 were never learned
    assert six.score(Xt, yt) == pytest.approx(np.mean(names == yt))


def test_a_mapping_of_domains_is_fused_per_observation(digits):
    X, y = _rows(digits, range(4))
    Xt, yt = _rows(digits, range(4), test=True)
    both = {"left": X[:, :32], "right": X[:, 32:]}
    kinds = {"left": "features", "right": "features"}
    model = Model.fit("exfecam", X=both, y=y, modalities=kinds, splits="train")

    pair = {"left": Xt[:, :32], "right": Xt[:, 32:]}
    fused = model.decision_function(pair)
    parts = [
        model.decision_function(Xt[:, :32], "left"),
        model.decision_function(Xt[:, 32:], "right"),
    ]
    # by hand: each domain's log softmax(scores / T), summed, as probabilities
    temps = [np.exp(model.scale_evidence[d][3]) for d in ("left", "right")]
    logs = [
        p / t - np.log(np.exp(p / t).sum(axis=1, keepdims=True))
        for p, t in zip(parts, temps, strict=True)
    ]
    total = logs[0] + logs[1]
    want = np.exp(total) / np.exp(total).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(fused, want, rtol=1e-9)
    assert np.all(np.isfinite(parts[0])) and len(set(np.round(temps, 12))) == 2
    names, unknown = model.predict(pair, return_unknown=True)
    # an observation is judged on both domains at once, as a predict group or a ROS window
    left, right = parts
    judged = [
        model.observation_unknown({"left": left[i : i + 1], "right": right[i : i + 1]})[1]
        for i in range(len(left))
    ]
    assert unknown.tolist() == judged
    assert model.score(pair, yt) >= max(model.score(v, yt, d) for d, v in pair.items()) - 0.02
    with pytest.raises(DataError, match="as many in every domain, got left 10, right 9"):
        model.predict({"left": Xt[:10, :32], "right": Xt[:9, 32:]})


def test_learn_a_new_domain_from_arrays(digits):
    X, y = _rows(digits, range(3))
    model = Model.fit(
        "exfecam", X={"left": X[:, :32]}, y=y, modalities={"left": "features"}, splits="train"
    )
    model.learn({"right": X[:, 32:]}, y, modalities={"right": "features"})
    assert list(model.domains) == ["left", "right"]
    Xt, yt = _rows(digits, range(3), test=True)
    # the new domain is as if fitted alone (exfecam keeps one prototype per domain and class)
    alone = Model.fit(
        "exfecam", X={"right": X[:, 32:]}, y=y, modalities={"right": "features"}, splits="train"
    )
    np.testing.assert_array_equal(
        model.decision_function(Xt[:, 32:], "right"), alone.decision_function(Xt[:, 32:], "right")
    )
    assert model.score(Xt[:, 32:], yt, domain="right") == alone.score(Xt[:, 32:], yt, "right")


def test_varying_length_samples_are_a_list(tmp_path):
    """Series of varying length (tactile) go in as a list of ``(steps, channels)`` arrays."""
    from clfusion.core import registry

    modality = registry.lookup("modalities", "tactile")
    raws = [np.random.default_rng(i).normal(size=(20 + i, 3)) for i in range(6)]
    prepared = modality.prepare(raws, modality.fit_prepare(raws))
    from clfusion.model.arrays import sample_list

    got = sample_list("touch", raws)
    assert [s.shape for s in got] == [r.shape for r in raws] and len(prepared) == 6
    as_objects = np.empty(len(raws), dtype=object)
    as_objects[:] = raws
    assert [s.shape for s in sample_list("touch", as_objects)] == [r.shape for r in raws]


@pytest.mark.parametrize(
    ("X", "domain", "error", "message"),
    [
        (np.zeros(64), "pixels", DataError, r"domain 'pixels': expected a batch .* shape \(64,\)"),
        (np.zeros((2, 60)), "pixels", DataError, r"domain 'pixels'.*\(60,\).*takes \(64,\)"),
        (np.array([["a"] * 64]), "pixels", DataError, r"domain 'pixels': sample 0: expected "
         r"real numbers .* got dtype <U1"),
        ([np.zeros(64), np.zeros(63)], "pixels", DataError, r"domain 'pixels'.*length 63"),
        ({"pixels": "abc"}, None, DataError, r"domain 'pixels': expected an array .* got str"),
        (np.zeros((0, 64)), "pixels", DataError, r"domain 'pixels': no samples"),
        (np.zeros((2, 64)), "camera", DataError, r"domain 'camera' is not in the model"),
        ({"pixels": np.zeros((2, 64))}, "pixels", UsageError, r"leave out domain="),
    ],
)  # fmt: skip
def test_wrong_input_is_one_line_naming_the_domain(six, X, domain, error, message):
    with pytest.raises(error, match=message) as err:
        six.predict(X, domain)
    assert "\n" not in str(err.value)


def test_wrong_labels_and_a_failed_learn_change_nothing(six, digits):
    import copy

    model = copy.deepcopy(six)
    X, y = _rows(digits, (8,))
    before = list(model.classes)
    with pytest.raises(DataError, match=r"domain 'pixels': expected \d+ labels .* got 3"):
        model.learn(X, y[:3])
    with pytest.raises(DataError, match=r"prepared inputs have shape \(60,\)"):
        model.learn(X[:, :60], y)  # fails after the new class was named: rolled back
    assert model.classes == before and list(model.classes_) == list(six.classes_)
    with pytest.raises(UsageError, match="needs y"):
        model.learn(X)
    with pytest.raises(UsageError, match=r"domain 'touch' is new to the model: say its modality"):
        model.learn({"touch": X}, y)


def test_a_folder_still_predicts_records(six, digits, tmp_path):
    Xt, yt = _rows(digits, range(6), test=True)
    records = six.predict(rows_folder(tmp_path / "t", Xt, yt))
    assert [r["prediction"] for r in records] == list(six.predict(Xt))
    with pytest.raises(UsageError, match="leave out return_unknown"):
        six.predict(tmp_path / "t", return_unknown=True)


@pytest.mark.parametrize(
    ("modality", "good", "bad", "message"),
    [
        ("tactile", np.zeros((20, 3)), np.zeros((20, 5)),
         r"domain 'd': d sample 1: 5 channels, but pre-training samples have 3 channels"),
        ("tactile", np.zeros((20, 3)), np.zeros((2, 3, 4)),
         r"domain 'd': d sample 1: expected a \(steps, channels\) array, got shape \(2, 3, 4\)"),
        ("vision", np.zeros((28, 28), np.uint8), np.zeros((28, 28, 5), np.uint8),
         r"domain 'd': vision sample 1: expected an \(H, W\).* got shape \(28, 28, 5\)"),
        ("audio", np.zeros(800, np.float32), np.zeros((800, 2), np.float32),
         r"domain 'd': audio sample 1: expected a 1-D waveform, got \(800, 2\)"),
    ],
)  # fmt: skip
def test_channel_counts_and_shapes_of_sensor_domains(modality, good, bad, message):
    """A sensor domain's samples are checked by its modality against what the model's
    preprocessing was fitted on: one line naming the domain, what was expected and what came
    (the extractor is left out here: the checks come before it)."""
    from clfusion_strategies.exfecam import ExFeCAM

    from clfusion.core import registry
    from clfusion.experiment.extractor import Extractor
    from clfusion.model.domain import DomainPart

    kind = registry.lookup("modalities", modality)
    state = kind.fit_prepare([good, good])
    shape = tuple(kind.prepare([good], state).shape[1:])
    part = DomainPart("d", modality, kind.config(), shape, 2, state, Extractor(modality, None))
    model = Model(ExFeCAM(), ["a", "b"], {"d": part})
    rate = 8000 if modality == "audio" else None  # a waveform comes with its rate
    with pytest.raises(DataError, match=message) as err:
        model.predict([good, bad], sample_rate=rate)
    assert "\n" not in str(err.value)
