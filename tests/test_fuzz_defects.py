"""The defects the fuzzing (``tests/test_fuzz.py``) found, one plain test each, so they stay
fixed whatever examples hypothesis draws next (``docs/reliability.md`` lists them)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from clfusion.core import registry
from clfusion.core.bundle import MANIFEST, sha256
from clfusion.core.errors import DataError
from clfusion.model.model import Model


def test_an_image_header_opencv_refuses_is_a_data_error(tmp_path, monkeypatch):
    data = bytearray(cv2.imencode(".bmp", np.zeros((8, 8, 3), np.uint8))[1].tobytes())
    data[20] = 0x7F  # the width field: now far beyond OpenCV's limit
    path = tmp_path / "x.bmp"
    path.write_bytes(bytes(data))
    with pytest.raises(DataError, match="over the limit of 50 megapixels"):  # clfusion's own
        registry.lookup("modalities", "vision").load(path)
    monkeypatch.setenv("CLFUSION_MAX_PIXELS", "1e12")  # raised: OpenCV's width limit is next
    with pytest.raises(DataError, match="OpenCV refused it") as info:
        registry.lookup("modalities", "vision").load(path)
    assert "\n" not in str(info.value)


def test_tactile_values_beyond_float32_are_refused_not_made_infinite(tmp_path):
    tactile = registry.lookup("modalities", "tactile")
    path = tmp_path / "t.csv"
    path.write_text("a,b\n1,2\n1e300,3\n")
    with pytest.raises(DataError, match=r"row 3, column 1 \(a\): '1e300' is beyond float32"):
        tactile.load(path)
    np.save(tmp_path / "t.npy", np.array([[1.0, 2.0], [-1e300, 3.0]]))
    with pytest.raises(DataError, match="beyond float32"):
        tactile.load(tmp_path / "t.npy")
    with pytest.raises(DataError, match="beyond float32"):  # an array handed over directly
        tactile.prepare([np.array([[1e39, 0.5], [2.0, 0.5]])], None)
    state = {"min": np.array([0.0, 0.0]), "max": np.array([1e-300, 1.0])}
    with pytest.raises(DataError, match="beyond float32"):  # finite, but infinite once scaled
        tactile.prepare([np.array([[1e30, 0.5], [2.0, 0.5]])], state)


@pytest.fixture(scope="module")
def good_bundle(tmp_path_factory):
    rng = np.random.default_rng(0)
    folder = tmp_path_factory.mktemp("bundle")
    X = rng.normal(size=(40, 3)).astype(np.float32) + np.repeat(np.arange(2), 20)[:, None]
    np.savez(folder / "d.npz", X=X, y=np.repeat(np.arange(2), 20), split=np.full(40, "train"))
    Model.fit("exfecam", data=folder / "d.npz").save(folder / "good")
    return folder / "good"


def _edited(good, tmp_path, edit):
    """A copy of the good bundle with ``model.json`` edited and the checksums recomputed."""
    work = tmp_path / "edited"
    shutil.copytree(good, work)
    info = json.loads((work / "model.json").read_text())
    edit(info)
    (work / "model.json").write_text(json.dumps(info))
    manifest = json.loads((work / MANIFEST).read_text())
    manifest["files"]["model.json"] = sha256(work / "model.json")
    (work / MANIFEST).write_text(json.dumps(manifest))
    return work


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda i: i["domains"][0].update(prepare=[None]), "does not list"),
        (lambda i: i.update(strategy=[]), "'strategy' must be a dict"),
        (lambda i: i.update(strategy=None), "'strategy' must be a dict"),
        (lambda i: i["strategy"].update(params=[]), "a name and a params object"),
        (lambda i: i["strategy"].update(name=["exfecam"]), "a name and a params object"),
        (lambda i: i.update(pretrain_classes=3), "must be lists"),
        (lambda i: i.update(unknown_quantile="high"), "must be a number"),
        (lambda i: i["domains"][0].update(input_shape=[10**12]), "input_shape"),
        (lambda i: i["domains"][0].update(n_pretrain_classes=10**12), "n_pretrain_classes"),
        (lambda i: i["domains"].append(7), "every entry of 'domains'"),
    ],
)
def test_a_resealed_bundle_with_wrong_types_is_a_data_error(good_bundle, tmp_path, edit, message):
    work = _edited(good_bundle, tmp_path, edit)
    with pytest.raises(DataError, match=message) as info:
        Model.load(work)
    assert "\n" not in str(info.value)


def test_a_path_cell_with_a_line_break_is_one_line(tmp_path):
    from clfusion.experiment.data import load_folder, registered_modalities

    (tmp_path / "manifest.csv").write_text('path,label,modality\n"0\n0",1,audio\n')
    with pytest.raises(DataError, match="control character") as info:
        load_folder(tmp_path, registered_modalities())
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ["fecam", "exfecam", "fetril"])
def test_features_beyond_float32_are_refused_not_scored_nan(name):
    strategy = registry.lookup("strategies", name)()
    huge = np.full((2, 4), 1e308)
    with pytest.raises(DataError, match="beyond float32"):
        strategy.partial_fit(huge, np.array([0, 0]), "a")
    strategy.partial_fit(np.eye(4)[:2] * 3e38, np.array([0, 1]), "a")  # float32's range: fine
    strategy.end_experience("a")
    assert not np.isnan(strategy.decision_function(np.zeros((1, 4)), "a")).any()


@pytest.mark.parametrize("name", ["fecam", "exfecam", "fetril"])
def test_a_batch_of_zero_features_is_a_data_error(name):
    strategy = registry.lookup("strategies", name)()
    with pytest.raises(DataError, match="0 features"):  # was ZeroDivisionError, ValueError
        strategy.partial_fit(np.zeros((2, 0)), np.array([0, 1]), "a")
    strategy.partial_fit(np.zeros((1, 4)), np.array([0]), "a")
    with pytest.raises(DataError, match="0 features"):
        strategy.partial_fit(np.zeros((1, 0)), np.array([0]), "a")


@pytest.mark.parametrize("name", ["fecam", "exfecam", "fetril"])
def test_one_feature_learns_and_predicts(name):
    strategy = registry.lookup("strategies", name)()  # fecam: IndexError (np.cov gave a scalar)
    strategy.partial_fit(np.array([[0.0], [0.2], [1.0], [1.2]]), np.array([0, 0, 1, 1]), "a")
    strategy.end_experience("a")
    # one feature: learned and scored without error (the normalisations these methods apply
    # leave a single feature little to separate classes by, so accuracy is not asserted)
    scores = strategy.decision_function(np.array([[0.1], [1.1]]), "a")
    assert scores.shape == (2, 2) and not np.isnan(scores).any()


def test_a_wav_header_with_a_tiny_sample_rate_is_refused_before_resampling(tmp_path):
    import struct
    from pathlib import Path

    audio = registry.lookup("modalities", "audio")
    root = Path(__file__).resolve().parent / "data" / "fsdd"
    data = bytearray((root / "0_george_0.wav").read_bytes())
    data[24:28] = struct.pack("<I", 1)  # the sample-rate field: 1 Hz (was 8000)
    path = tmp_path / "x.wav"
    path.write_bytes(bytes(data))
    with pytest.raises(DataError, match="over the limit"):  # was: 19 million samples, 2 s
        audio.load(path)
    data[24:28] = struct.pack("<I", 1000)
    path.write_bytes(bytes(data))
    assert audio.load(path).ndim == 1  # a low rate within the limit still loads


def test_rows_of_tiny_values_are_unit_vectors_and_fetril_trains_on_them():
    """A batch of rows near 1e-209 (found by the long fuzz run): ``l2_normalize`` used to
    leave them near 1e-221 (the squares underflow), and liblinear then looped for minutes in
    fetril's SVC. They are unit vectors now, and fetril learns them at once."""
    import time

    from clfusion_strategies.common.prototypes import l2_normalize

    tiny = np.full((8, 4), 1.84e-209)
    np.testing.assert_allclose(np.linalg.norm(l2_normalize(tiny), axis=1), 1.0)
    np.testing.assert_array_equal(l2_normalize(np.zeros((2, 4))), 0.0)
    np.testing.assert_allclose(l2_normalize(np.array([[3.0, 4.0]])), [[0.6, 0.8]])
    strategy = registry.lookup("strategies", "fetril")()
    start = time.perf_counter()
    strategy.partial_fit(tiny, np.array([0, 0, 0, 1, 1, 1, 1, 2]), "a")
    strategy.end_experience("a")
    assert time.perf_counter() - start < 5
    assert strategy.predict(tiny, "a").shape == (8,)


def test_a_config_file_that_is_not_utf8_is_one_line(tmp_path, capsys):
    """``bench --config`` on a file of bytes that are not UTF-8 (found by the CLI fuzz,
    ``tests/test_fuzz_cli.py``): a ``UnicodeDecodeError`` traceback before."""
    from clfusion.cli.main import main

    config = tmp_path / "config.json"
    config.write_bytes(b'{"seeds": 1, "strategy": "fecam\x80"}')
    assert main(["bench", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert err == f"clfusion: error: --config {config}: not UTF-8 text (byte 0x80 at 31)\n"
