"""What mutation testing of ``clfusion/model/merging.py`` found untested (docs/reliability.md,
"Mutation testing"): each refusal's exact phrase and model numbers, a check that reads every
domain, the digest of the preprocessing values, and what the merge adds besides the strategy's
state (a new domain, calibration scores, the scale evidence, pre-training classes) without
changing the first model. Expected values are written out by hand or with numpy."""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest

from clfusion import Model
from clfusion.core.errors import UsageError
from clfusion.model.merging import check_mergeable, extractor_digest, merge_models


@pytest.fixture(scope="module")
def models():
    from sklearn.datasets import load_digits

    X, y = load_digits(return_X_y=True)
    keep = np.isin(y, [0, 1, 2, 3])
    X, y = X[keep][:160], y[keep][:160].astype(str)

    def fit(rows, strategy="exfecam"):
        return Model.fit(strategy, X=X[rows], y=y[rows], domain="pixels",
                         modalities={"pixels": "features"}, splits="train")  # fmt: skip

    low, high = np.isin(y, ["0", "1"]), np.isin(y, ["1", "2", "3"])
    return fit(low), fit(high), fit(low, "fecam")


def test_too_few_models_is_one_line():
    with pytest.raises(UsageError) as err:
        merge_models([None])
    assert str(err.value) == "merge takes at least two models"


def test_another_strategy_is_named_with_its_model_number(models):
    a, b, other = models
    with pytest.raises(UsageError) as err:
        check_mergeable([a, other])
    assert str(err.value) == "cannot merge: model 2 learned with fecam, model 1 with exfecam"


def test_another_modality_is_named_with_both_model_numbers(models):
    a, b, _ = models
    c = copy.deepcopy(b)
    c.domains["pixels"].modality = "image"
    with pytest.raises(UsageError) as err:
        check_mergeable([a, b, c])
    assert (
        str(err.value)
        == "cannot merge: domain 'pixels' is features in model 1 and image in model 3"
    )


def test_other_extractors_name_both_models_and_twelve_digits(models):
    a, b, _ = models
    c = copy.deepcopy(b)
    c.domains["pixels"].prep_state = {"scale": np.ones(64)}
    with pytest.raises(UsageError) as err:
        check_mergeable([a, b, c])
    message = str(err.value)
    digests = re.findall(r"\(sha256 (\w+)\)", message)
    assert [len(d) for d in digests] == [12, 12]
    assert message == (
        f"cannot merge: domain 'pixels' has other extractors in model 1 (sha256 {digests[0]}) "
        f"and model 3 (sha256 {digests[1]}): prototypes over different features do not add up "
        "(fit the fleet's models from the same pre-trained extractors)"
    )


def test_every_domain_of_a_model_is_checked_after_a_new_one(models):
    a, b, _ = models
    first = copy.deepcopy(a)  # a new domain first, then the shared one
    first.domains = {"extra": copy.deepcopy(a.domains["pixels"]), "pixels": a.domains["pixels"]}
    c = copy.deepcopy(b)
    c.domains["pixels"].prep_state = {"scale": np.ones(64)}
    with pytest.raises(UsageError, match="other extractors"):
        check_mergeable([first, c])


def test_the_digest_reads_the_preprocessing_values(models):
    part = copy.deepcopy(models[0].domains["pixels"])
    part.prep_state = {"scale": np.ones(64)}
    ones = extractor_digest(part)
    part.prep_state = {"scale": np.full(64, 2.0)}
    assert extractor_digest(part) != ones


def test_the_merge_adds_domains_calibration_evidence_and_pretraining_classes(models):
    a, b, _ = models
    a, b = copy.deepcopy(a), copy.deepcopy(b)
    a_classes, a_cal = list(a.classes), copy.deepcopy(a.calibration)
    b.domains["extra"] = copy.deepcopy(b.domains["pixels"])
    b.calibration["extra"] = {0: np.array([0.5, 0.25])}
    a.scale_evidence = {"pixels": np.array([0.8, 0.6, 100.0])}
    b.scale_evidence = {"pixels": np.array([0.9, 0.7, 300.0])}
    a.pretrain_classes, b.pretrain_classes = ["p"], ["q", "p", "0"]  # "0": a learned it
    merged = merge_models([a, b])
    assert merged.domains["extra"] is b.domains["extra"]
    # b's class "1" is a's class 1; its "2" and "3" come after a's classes
    assert merged.classes[: len(a_classes)] == a_classes and a.classes == a_classes
    one, two = merged.classes.index("1"), merged.classes.index("2")
    pooled = np.sort(np.concatenate([a_cal["pixels"][one], b.calibration["pixels"][0]]))
    np.testing.assert_array_equal(merged.calibration["pixels"][one], pooled)
    np.testing.assert_array_equal(merged.calibration["pixels"][two], b.calibration["pixels"][1])
    b_extra_index = merged.classes.index(b.classes[0])
    np.testing.assert_array_equal(merged.calibration["extra"][b_extra_index], [0.25, 0.5])
    # weighted by rows: (0.8*100 + 0.9*300) / 400, (0.6*100 + 0.7*300) / 400
    np.testing.assert_allclose(merged.scale_evidence["pixels"], [0.875, 0.675, 400.0])
    assert merged.pretrain_classes == ["p", "q"]
    assert a.calibration.keys() == a_cal.keys() and a.pretrain_classes == ["p"]
