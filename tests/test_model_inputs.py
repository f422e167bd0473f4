"""Predict's inputs are fit's: ``predict --data X.npz`` as ``fit --data X.npz``; array labels
are checked once (a whole float is that integer, a fractional float or ``None`` is one line),
and a label spelled otherwise than the model's class (``3.0`` beside ``3``) is refused, so ten
digits never become twenty classes."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from clfusion import Model
from clfusion.cli.main import main
from clfusion.core.errors import DataError, UsageError

FEATURES = {"pixels": "features"}


@pytest.fixture(scope="module")
def digits():
    from sklearn.datasets import load_digits

    X, y = load_digits(return_X_y=True)
    return X[::3], y[::3]


def test_predict_reads_the_npz_fit_read(digits_npz, tmp_path, capsys):
    model = tmp_path / "m"
    assert (
        main(["fit", "--strategy", "exfecam", "--data", str(digits_npz), "--out", str(model)]) == 0
    )
    capsys.readouterr()
    out = tmp_path / "p.csv"
    assert (
        main(["predict", "--model", str(model), "--data", str(digits_npz), "--out", str(out)]) == 0
    )
    err = capsys.readouterr().err
    rows = list(csv.DictReader(io.StringIO(out.read_text())))
    with np.load(digits_npz) as data:
        y, domain = data["y"], data["domain"]
    assert len(rows) == len(y) and rows[0]["path"] == "digits.npz row 0"
    assert [r["label"] for r in rows] == [str(v) for v in y]
    assert [r["domain"] for r in rows] == list(domain)
    pixels = [r for r in rows if r["domain"] == "pixels"]
    accuracy = np.mean([r["prediction"] == r["label"] for r in pixels])
    assert accuracy > 0.5 and f"accuracy pixels: {100 * accuracy:.2f}%" in err


def test_whole_float_labels_are_the_integers(digits):
    X, y = digits
    floats = Model.fit("exfecam", X=X, y=y.astype(float), domain="pixels", modalities=FEATURES)
    ints = Model.fit("exfecam", X=X, y=y, domain="pixels", modalities=FEATURES)
    assert list(floats.classes_) == list(ints.classes_) == [str(d) for d in range(10)]
    floats.learn(X[:20], y[:20])  # int labels after float ones: the same ten classes
    assert len(floats.classes) == 10
    assert floats.score(X, y.astype(float)) == floats.score(X, y)


@pytest.mark.parametrize(
    ("labels", "message"),
    [
        (lambda y: np.where(y == 3, 3.5, y.astype(float)), r"label \d+ is 3.5, not a class name"),
        (lambda y: np.where(y == 3, np.nan, y.astype(float)), r"label \d+ is nan, not a class"),
        (lambda y: [None if v == 3 else int(v) for v in y], r"label \d+ is None"),
    ],
)
def test_fractional_float_and_none_labels_are_one_line(digits, labels, message):
    X, y = digits
    with pytest.raises(DataError, match=message) as err:
        Model.fit("exfecam", X=X, y=labels(y), domain="pixels", modalities=FEATURES)
    assert "\n" not in str(err.value)


def test_a_class_spelled_otherwise_is_refused(digits, tmp_path):
    """A model whose classes are ``'0.0'``..``'9.0'`` (a bundle of before): learning int
    labels is refused in one line, and the model is left as it was."""
    X, y = digits
    old = Model.fit("exfecam", X=X, y=[f"{v}.0" for v in y], domain="pixels", modalities=FEATURES)
    with pytest.raises(DataError, match=r"label '\d' is class '\d.0' spelled otherwise") as err:
        old.learn(X[:20], y[:20])
    assert "\n" not in str(err.value) and len(old.classes) == 10


def test_sample_rate_is_for_waveforms_only(digits):
    X, y = digits
    with pytest.raises(UsageError, match="domain 'pixels' is features: it takes no sample rate"):
        Model.fit(
            "exfecam", X={"pixels": X}, y=y, modalities=FEATURES, sample_rate={"pixels": 8000}
        )
