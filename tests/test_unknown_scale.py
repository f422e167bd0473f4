"""The unknown p-value's scale (docs/model.md, "Unknown objects"): per domain either each class
on its own scale or the raw scores pooled, chosen by a class-held-out check on the calibration
rows alone; the flag's false-positive rate on exchangeable known rows stays at most alpha under
either; the choice is saved, loaded, pooled by learn and merge, and an older bundle keeps the
class scale."""

from __future__ import annotations

import numpy as np
import pytest
from fakebundle import FakeBundle

from clfusion.core.errors import DataError
from clfusion.experiment import fusion
from clfusion.model.calibration import (
    calibrate_domain,
    choose_scale,
    pool_evidence,
    scale_evidence,
)


def test_pooled_pvalues_rank_rows_as_the_raw_best_score():
    cal = [np.array([-3.0, -2.0, -1.0]), np.array([-16.0, -12.0, -8.0])]
    rows = np.array([[-2.0, -14.0], [-5.0, -30.0], [-9.0, -8.5], [0.0, -20.0]])
    p = fusion.class_pvalues(rows, cal, per_class=False)
    pooled = np.sort(np.concatenate(cal))  # -16 -12 -8 -3 -2 -1
    expect = (1 + np.searchsorted(pooled, rows, side="right")) / (len(pooled) + 1)
    np.testing.assert_allclose(p, expect)
    best = fusion.known_pvalue(p)
    assert np.argsort(best, kind="stable").tolist() == np.argsort(rows.max(axis=1)).tolist()
    # the class scale ranks them otherwise: class 1's wide spread absorbs the row at -9 / -8.5
    z = fusion.known_pvalue(fusion.class_pvalues(rows, cal))
    assert z[2] > best[2]


@pytest.mark.parametrize("per_class", [True, False])
def test_known_rows_are_flagged_at_most_alpha_of_the_time(per_class):
    """Fresh rows of the known classes, drawn as their calibration rows were (exchangeable),
    are flagged alpha of the time, over draws of the calibration; under the pooled scale every
    class has the same score distribution (what pooling assumes), under the class scale each
    its own centre and spread."""
    rng = np.random.default_rng(0)
    centres, spreads = (
        ([-2.0, -10.0, -40.0], [1.0, 4.0, 15.0]) if per_class else ([0.0] * 3, [1.0] * 3)
    )
    for alpha in (0.05, 0.2):
        flags = []
        for _ in range(40):
            cal = [
                np.sort(c - s * rng.exponential(size=60))
                for c, s in zip(centres, spreads, strict=True)
            ]
            rows = np.full((3 * 300, 3), -np.inf)
            for j, (c, s) in enumerate(zip(centres, spreads, strict=True)):
                rows[j * 300 : (j + 1) * 300, j] = c - s * rng.exponential(size=300)
            flags.append(fusion.unknown_rows(rows, cal, alpha, per_class)[1].mean())
        # conformal: at most alpha (the p-value's grid of 1 / 181 rounds below it), and not far
        # below: the flag is calibrated, not merely conservative
        assert alpha - 0.015 <= np.mean(flags) <= alpha + 0.01, (alpha, np.mean(flags))


def test_scale_evidence_is_a_class_held_out_auroc():
    """Known: each row's scores; never seen: the same without its own class's column. Rows
    whose other classes score far below their own class are easy to tell apart (AUROC 1)."""
    y = np.repeat([0, 1], 5)
    S = np.full((10, 2), -100.0)
    S[np.arange(10), y] = -np.linspace(1.0, 2.0, 10)
    cal = [np.sort(S[y == c, c]) for c in (0, 1)]
    evidence = scale_evidence(S, y, cal)
    np.testing.assert_allclose(evidence, [1.0, 1.0, 10.0])
    # a row whose other class scores as high as its own one cannot be told apart
    S[:, :] = -1.5
    assert scale_evidence(S, y, [np.full(5, -1.5)] * 2)[1] == pytest.approx(0.5)
    assert scale_evidence(S[:, :1], y * 0, [np.full(10, -1.5)])[2] == 0.0  # one class


def test_choose_scale_and_pooling():
    assert choose_scale(None) is True  # bundles saved before the choice: the class scale
    assert choose_scale(np.array([0.9, 0.95, 10.0])) is False
    assert choose_scale(np.array([0.9, 0.9, 10.0])) is True  # a tie keeps the class scale
    assert choose_scale(np.array([0.5, 0.9, 0.0])) is True  # no rows: no evidence
    a, b = np.array([0.8, 0.6, 30.0]), np.array([0.5, 0.9, 10.0])
    np.testing.assert_allclose(pool_evidence(a, b), [0.725, 0.675, 40.0])
    assert pool_evidence(None, b) is b and pool_evidence(a, None) is a


def _blobs(rng, n: int, centres: np.ndarray, spread: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.repeat(np.arange(len(centres)), n)
    return centres[y] + spread[y, None] * rng.normal(size=(len(y), centres.shape[1])), y


def test_calibrate_domain_scores_out_of_sample():
    """Each class's calibration scores come from learners that did not see the row: looser
    than the full learner's in-sample scores of the same rows; the evidence covers every row."""
    from clfusion.core import registry

    rng = np.random.default_rng(1)
    centres = rng.normal(scale=6.0, size=(3, 4))
    F, y = _blobs(rng, 40, centres, np.array([0.5, 0.5, 3.0]))
    strategy = registry.lookup("strategies", "exfecam").from_params({})
    table, evidence = calibrate_domain(strategy, "d", F, y)
    assert sorted(table) == [0, 1, 2] and all(len(v) == 40 for v in table.values())
    assert all(np.all(np.diff(v) >= 0) and np.isfinite(v).all() for v in table.values())
    assert evidence[2] == 120 and 0.5 <= evidence[0] <= 1.0 and 0.5 <= evidence[1] <= 1.0
    # the fusion temperature: the minimum of the held-out rows' own-class NLL over a grid
    S, own = _held_out_matrix(strategy, F, y)
    grid = np.exp(np.linspace(np.log(1e-6), np.log(1e2), 4001))
    nll = [-np.mean(_log_softmax(S / t)[np.arange(len(own)), own]) for t in grid]
    assert np.exp(evidence[3]) == pytest.approx(grid[int(np.argmin(nll))], rel=0.01)
    for c in range(3):
        strategy.partial_fit(F[y == c], y[y == c], "d")
    strategy.end_experience("d")
    inside = strategy.decision_function(F, "d")[np.arange(len(y)), y]
    for c in range(3):
        assert np.median(table[c]) < np.median(inside[y == c])


def _log_softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=1, keepdims=True))


def _held_out_matrix(strategy, F, y):
    """Every row's scores by a learner of the other four fifths of each class (rows k, k+5, ...
    of a class held out together), computed here apart from calibrate_domain."""
    S = np.zeros((len(y), 3))
    for f in range(5):
        held = np.zeros(len(y), bool)
        for c in range(3):
            held[np.flatnonzero(y == c)[f::5]] = True
        learner = type(strategy).from_params({})
        for c in range(3):
            learner.partial_fit(F[~held & (y == c)], y[~held & (y == c)], "d")
        learner.end_experience("d")
        S[held] = learner.decision_function(F[held], "d")
    return S, y


def _digits_model(classes: list[str]):
    from sklearn.datasets import load_digits

    from clfusion import Model

    X, y = load_digits(return_X_y=True)
    y = y.astype(str)
    rows = np.isin(y, classes) & (np.arange(len(y)) % 4 == 1)  # a quarter: fast
    model = Model.fit("exfecam", X=X[rows], y=y[rows], domain="pixels",
                      modalities={"pixels": "features"})  # fmt: skip
    return model, X, y, int(rows.sum())


@pytest.mark.slow
def test_the_scale_is_saved_loaded_and_pooled_by_merge(tmp_path):
    from clfusion import Model

    model, X, y, n = _digits_model(["0", "1", "2", "3", "4", "5"])
    evidence = model.scale_evidence["pixels"]
    assert evidence.shape == (4,) and evidence[2] == n
    loaded = Model.load(model.save(tmp_path / "m"))
    np.testing.assert_array_equal(loaded.scale_evidence["pixels"], evidence)
    test = X[np.arange(len(y)) % 4 == 0]
    np.testing.assert_array_equal(
        loaded.predict(test, return_unknown=True)[1], model.predict(test, return_unknown=True)[1]
    )
    far = loaded.predict(np.full((1, 64), 100.0), return_unknown=True)[1]
    assert far.tolist() == [True]
    other, *_ = _digits_model(["6", "7"])
    merged = Model.load(tmp_path / "m").merge(other)
    np.testing.assert_allclose(
        merged.scale_evidence["pixels"],
        pool_evidence(evidence, other.scale_evidence["pixels"]),
    )
    again = Model.load(merged.save(tmp_path / "merged"))
    np.testing.assert_array_equal(again.scale_evidence["pixels"], merged.scale_evidence["pixels"])


def test_an_older_bundle_keeps_the_class_scale_and_a_damaged_scale_is_one_line():
    from clfusion.model.reading import read_scales

    old = {"d": {"classes": np.array([0]), "counts": np.array([2]), "scores": np.zeros(2)}}
    assert read_scales(FakeBundle(old)) == {}
    good = {"d": {**old["d"], "scale": np.array([0.7, 0.8, 2.0, -1.5])}}
    np.testing.assert_array_equal(read_scales(FakeBundle(good))["d"], [0.7, 0.8, 2.0, -1.5])
    bads = ([0.7, 0.8, 2.0], [0.7, np.nan, 2.0, 0.0], [0.7, 0.8, -1.0, 0.0], [0, 0, 2, np.inf])
    for bad in map(np.array, bads):
        with pytest.raises(DataError, match="unknown.safetensors: not the model's unknown"):
            read_scales(FakeBundle({"d": {**old["d"], "scale": bad}}))
