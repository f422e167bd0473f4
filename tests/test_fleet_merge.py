"""A fleet's models merged (``clfusion merge A B C``, :mod:`clfusion.model.merging`): models
with the same extractors and different or overlapping class lists merge into the model fitted
on the union of their rows (exfecam: counts, means and scatter matrices within 1e-9, the same
predictions); other extractors and strategies that cannot merge exactly are one line."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from clfusion import Model
from clfusion.cli.main import main
from clfusion.core.errors import UsageError

FEATURES = {"pixels": "features"}


@pytest.fixture(scope="module")
def digits():
    from sklearn.datasets import load_digits

    X, y = load_digits(return_X_y=True)
    test = np.arange(len(y)) % 4 == 0
    return X[~test], y[~test].astype(str), X[test], y[test].astype(str)


def _fit(X, y, strategy="exfecam", **params) -> Model:
    # splits="train": rows declared, so fit carves no test rows it would learn anyway
    return Model.fit(
        strategy, X=X, y=y, domain="pixels", modalities=FEATURES, params=params, splits="train"
    )


def _moments(model: Model) -> dict:
    """exfecam's statistics per (domain, class name)."""
    return {
        (d, model.classes[c]): (m.n, m.mean, m.m2) for (d, c), m in model.strategy.moments_.items()
    }


def _same_as_union(merged: Model, union: Model, Xt: np.ndarray) -> None:
    got, want = _moments(merged), _moments(union)
    assert sorted(got) == sorted(want)
    for key, (n, mean, m2) in want.items():
        assert got[key][0] == n
        np.testing.assert_allclose(got[key][1], mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got[key][2], m2, rtol=0, atol=1e-9 * max(1.0, abs(m2).max()))
    assert (merged.predict(Xt) == union.predict(Xt)).all()
    order = [list(merged.classes_).index(c) for c in union.classes_]
    np.testing.assert_allclose(
        merged.decision_function(Xt)[:, order], union.decision_function(Xt), rtol=1e-6
    )


@pytest.mark.parametrize(
    "split",
    [
        # disjoint class lists: one robot learned 0-5, another 6-7
        lambda y, i: (np.isin(y, list("012345")), np.isin(y, list("67"))),
        # overlapping: both learned 4 and 5, from different rows
        lambda y, i: (
            np.isin(y, list("0123")) | (np.isin(y, list("45")) & (i % 2 == 0)),
            np.isin(y, list("67")) | (np.isin(y, list("45")) & (i % 2 == 1)),
        ),
    ],
    ids=["disjoint", "overlapping"],
)
def test_merge_equals_the_fit_on_the_union(digits, split):
    X, y, Xt, _ = digits
    a, b = split(y, np.arange(len(y)))
    union = _fit(X[a | b], y[a | b])
    first, second = _fit(X[a], y[a]), _fit(X[b], y[b])
    kept = copy.deepcopy(second.strategy.moments_)
    merged = first.merge(second)
    assert merged is first and sorted(merged.classes) == sorted(union.classes)
    _same_as_union(merged, union, Xt)
    assert second.strategy.moments_.keys() == kept.keys()  # the other model is left as it was
    # every class is unknown-calibrated, as in the union's fit
    assert set(merged.calibration["pixels"]) == set(range(len(merged.classes)))


def test_cli_merges_three_models(digits, tmp_path):
    X, y, Xt, yt = digits
    for name, keep in (("a", "0123"), ("b", "4567"), ("c", "89")):
        rows = np.isin(y, list(keep))
        _fit(X[rows], y[rows]).save(tmp_path / name)
    out = tmp_path / "fleet"
    models = [str(tmp_path / n) for n in "abc"]
    assert main(["merge", *models, "--out", str(out)]) == 0
    merged, union = Model.load(out), _fit(X, y)
    _same_as_union(merged, union, Xt)
    assert merged.score(Xt, yt) == union.score(Xt, yt)  # the fleet scores as the union's fit
    assert merged.history[-1] == {"merge": [1, 1, 1]}


def test_other_extractors_are_refused_naming_the_digests(digits, capsys, tmp_path):
    from clfusion.model.merging import extractor_digest

    X, y, _, _ = digits
    a = _fit(X[y < "5"], y[y < "5"])
    b = _fit(X[y >= "5"], y[y >= "5"])
    b.domains["pixels"].prep_state = {"scale": np.ones(64)}  # other preprocessing: other features
    want = (extractor_digest(a.domains["pixels"])[:12], extractor_digest(b.domains["pixels"])[:12])
    assert want[0] != want[1]
    before = copy.deepcopy(a.strategy.moments_)
    with pytest.raises(UsageError, match=rf"other extractors .*{want[0]}.*{want[1]}") as err:
        a.merge(b)
    assert "\n" not in str(err.value) and a.strategy.moments_.keys() == before.keys()
    a.save(tmp_path / "a")
    assert main(["merge", str(tmp_path / "a"), "--out", str(tmp_path / "x")]) == 2
    assert "at least two models" in capsys.readouterr().err


def test_a_domain_of_another_width_is_refused_naming_both(digits, capsys, tmp_path):
    """The identity extractor of both models has the same (empty) digest, so only the width
    tells them apart: was a 21-line broadcast ``ValueError`` from the prototypes' maths."""
    X, y, _, _ = digits
    a = _fit(X[y < "5"], y[y < "5"])
    b = _fit(X[y >= "5"][:, :40], y[y >= "5"])
    before = copy.deepcopy(a.strategy.moments_)
    want = "domain 'pixels' takes inputs 64 wide in model 1 and 40 wide in model 2"
    with pytest.raises(UsageError, match=want) as err:
        a.merge(b)
    assert "\n" not in str(err.value) and a.strategy.moments_.keys() == before.keys()
    a.save(tmp_path / "a"), b.save(tmp_path / "b")
    assert main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out",
                 str(tmp_path / "m")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"clfusion: error: cannot merge: {want}") and "\n" not in err
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize(
    ("strategy", "params", "message"),
    [
        ("fetril", {}, "strategy 'fetril' models cannot be merged exactly"),
        ("exfecam", {"mode": "paper"}, "mode=paper models cannot be merged exactly"),
    ],
)
def test_strategies_that_cannot_merge_exactly_say_so(digits, strategy, params, message):
    X, y, _, _ = digits
    a = _fit(X[y < "5"], y[y < "5"], strategy, **params)
    b = _fit(X[y >= "5"], y[y >= "5"], strategy, **params)
    with pytest.raises(UsageError, match=message) as err:
        a.merge(b)
    assert "\n" not in str(err.value)


def test_fecam_merges_other_classes_and_refuses_shared_ones(digits):
    X, y, Xt, _ = digits
    low, high = y < "5", y >= "5"
    merged = _fit(X[low], y[low], "fecam").merge(_fit(X[high], y[high], "fecam"))
    assert sorted(merged.learned_classes) == [str(d) for d in range(10)]
    with pytest.raises(UsageError, match="cannot be merged where both learned a class"):
        _fit(X[low], y[low], "fecam").merge(_fit(X, y, "fecam"))
