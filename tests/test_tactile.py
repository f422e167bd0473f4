"""The ``tactile`` modality on real iCub grasps: CSV and NPY decoding, resampling, scaling fitted
on pre-training samples only, the Table 1 Conv1d stack, and every error a user can hit.

Series come from the vendored iCub Grasp Dataset archive (checked against the authors' text
files in ``test_icub_grasp.py``), written out as the CSV and NPY files a robot logger produces.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from clfusion_modalities import tactile
from clfusion_modalities.tactile import TactileModality
from realdata import icub_grasp
from torch import nn

from clfusion.core.errors import DataError, SampleError
from clfusion.core.modality import Modality

ENCODERS = [f"joint{j}" for j in range(7, 16)]
TAXELS = [f"{f}{t}" for f in ("thumb", "index", "middle", "ring", "little") for t in range(12)]


def icub_series(name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(encoders (T, 9), taxels (T, 60))`` of one grasp, per its README's layout."""
    grasp = icub_grasp(name)
    return grasp[:, :9], grasp[:, 14:]


def write_csv(path: Path, header: list[str], values: np.ndarray) -> Path:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows([[repr(float(v)) for v in row] for row in values])
    return path


def error_of(fn, *args) -> str:
    with pytest.raises(DataError) as info:
        fn(*args)
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.fixture
def modality() -> TactileModality:
    return TactileModality()


def test_hook_registers_a_modality() -> None:
    (mod,) = tactile.clfusion_modalities()
    assert isinstance(mod, Modality) and mod.name == "tactile"
    assert set(mod.extensions) == {".csv", ".npy"}
    cfg = mod.config()
    json.dumps(cfg)
    assert cfg["steps"] == 150 and mod.training().epochs >= 1


def test_csv_and_npy_of_different_lengths_round_trip(tmp_path: Path, modality) -> None:
    """Real grasps of 12 and 24 steps, 9 and 60 channels, load back exactly from both formats."""
    enc_a, tax_a = icub_series("blue_bear_8")
    enc_b, tax_b = icub_series("full_vitamin_water_16")
    assert enc_a.shape[0] != enc_b.shape[0]  # different lengths, as they come off the robot
    for name, header, values in (
        ("a_enc", ENCODERS, enc_a),
        ("b_enc", ENCODERS, enc_b),
        ("a_tax", TAXELS, tax_a),
    ):
        loaded = modality.load(write_csv(tmp_path / f"{name}.csv", header, values))
        np.testing.assert_array_equal(loaded, values)
        np.save(tmp_path / f"{name}.npy", values.astype(np.float32))
        np.testing.assert_allclose(modality.load(tmp_path / f"{name}.npy"), values, rtol=1e-6)
    single = tmp_path / "one_channel.npy"
    np.save(single, enc_a[:, 0])
    assert modality.load(single).shape == (enc_a.shape[0], 1)


def test_prepare_resamples_and_scales_with_pretraining_statistics(modality) -> None:
    pre = [icub_series(n)[0] for n in ("blue_bear_1", "book_1", "lotion_1", "none_1")]
    stream = [icub_series(n)[0] for n in ("monkey_toy_3", "none_9", "full_vitamin_water_16")]
    state = modality.fit_prepare(pre)
    X_pre = modality.prepare(pre, state)
    assert X_pre.shape == (4, 9, 150) and X_pre.dtype == np.float32
    # the pre-training inputs span exactly [0, 1] per channel (constant channels stay at 0)
    assert np.allclose(X_pre.min(axis=(0, 2)), 0.0)
    live = state["max"] > state["min"]
    assert np.allclose(X_pre.max(axis=(0, 2))[live], 1.0, atol=1e-6)
    # resampling keeps the first and last readings and interpolates linearly in between
    raw = pre[0]
    span = np.where(live, state["max"] - state["min"], 1.0)
    np.testing.assert_allclose(X_pre[0, :, 0], (raw[0] - state["min"]) / span, rtol=1e-5)
    np.testing.assert_allclose(X_pre[0, :, -1], (raw[-1] - state["min"]) / span, rtol=1e-5)
    mid = np.interp(0.5, np.linspace(0, 1, len(raw)), raw[:, 2])
    expect = (mid - state["min"][2]) / span[2]
    assert abs(np.interp(0.5, np.linspace(0, 1, 150), X_pre[0, 2]) - expect) < 1e-5
    # stream samples are scaled with the pre-training statistics, not their own, and not clipped
    X = modality.prepare(stream, state)
    assert X.shape == (3, 9, 150)
    refit = modality.prepare(stream, modality.fit_prepare(stream))
    assert not np.allclose(X, refit)
    assert X.min() < 0.0 or X.max() > 1.0  # other grasps fall outside the fitted range
    # a one-step series becomes a constant; prepare is per sample (batch-independent)
    one = modality.prepare([raw[:1]], state)[0]
    assert one.shape == (9, 150) and np.all(one == one[:, :1])
    np.testing.assert_array_equal(modality.prepare(stream[:1], state)[0], X[0])


def test_channel_count_differing_from_the_domain_is_named(modality) -> None:
    enc, tax = icub_series("blue_bear_8")
    enc2, _ = icub_series("book_2")
    enc3, _ = icub_series("lotion_5")
    with pytest.raises(SampleError) as info:
        modality.fit_prepare([enc, enc2, tax, enc3])
    assert info.value.index == 2 and "60 channels" in str(info.value)
    assert "9 channels" in str(info.value)
    state = modality.fit_prepare([enc, enc2])
    with pytest.raises(SampleError) as info:
        modality.prepare([enc3, tax], state)
    assert info.value.index == 1 and "pre-training samples have 9 channels" in info.value.reason


@pytest.mark.parametrize(
    ("content", "expect"),
    [
        ("", "empty CSV"),
        ("\n\n  \n", "empty CSV"),
        ("flex1,flex2\n", "no data rows"),
        ("flex1,flex2\n1,2\n3,abc\n", "row 3, column 2 (flex2): 'abc' is not a number"),
        ("flex1,flex2\n1,2\n3\n", "row 3: 1 cells but the header has 2 channels"),
        ("flex1,flex2\n1,2,5\n", "row 2: 3 cells but the header has 2 channels"),
        ("flex1,flex2\n1,\n", "row 2, column 2 (flex2): empty cell"),
        ("flex1,flex2\n1,nan\n", "'nan' is not a finite number"),
        ("0.5,0.7\n1,2\n", "row 1: the first row holds numbers"),
    ],
)
def test_bad_csv_files_name_file_row_and_column(
    tmp_path: Path, modality, content: str, expect: str
) -> None:
    path = tmp_path / "grasp.csv"
    path.write_text(content)
    message = error_of(modality.load, path)
    assert expect in message and str(path) in message


def test_csv_row_numbers_count_blank_lines(tmp_path: Path, modality) -> None:
    path = tmp_path / "g.csv"
    path.write_text("\ufeffa,b\n1,2\n\n3,x\n")  # BOM and a blank line, as editors write them
    assert "row 4, column 2 (b)" in error_of(modality.load, path)
    path.write_text("a,b\r\n1,2\r\n3,4\r\n")
    np.testing.assert_array_equal(modality.load(path), [[1, 2], [3, 4]])


def test_bad_npy_files_are_refused(tmp_path: Path, modality) -> None:
    cases = {
        "pickled.npy": np.array([{"a": 1}], dtype=object),
        "cube.npy": np.zeros((2, 3, 4)),
        "empty.npy": np.zeros((0, 4)),
        "text.npy": np.array([["a", "b"]]),
        "inf.npy": np.array([[1.0, np.inf]]),
    }
    expect = {
        "pickled.npy": "cannot read",
        "cube.npy": "shape (2, 3, 4)",
        "empty.npy": "no values",
        "text.npy": "real numbers",
        "inf.npy": "time step 0, channel 1",
    }
    for name, array in cases.items():
        np.save(tmp_path / name, array, allow_pickle=True)
        assert expect[name] in error_of(modality.load, tmp_path / name), name
    np.savez(tmp_path / "archive.npz", X=np.zeros((3, 2)))
    (tmp_path / "archive.npy").write_bytes((tmp_path / "archive.npz").read_bytes())
    assert "npz archive" in error_of(modality.load, tmp_path / "archive.npy")
    (tmp_path / "garbage.npy").write_bytes(b"\x00\x01 not numpy")
    assert "cannot read" in error_of(modality.load, tmp_path / "garbage.npy")
    with pytest.raises(SampleError, match="tactile sample 1"):
        modality.prepare([np.zeros((3, 2)), "not an array"], None)


def test_network_matches_table_1() -> None:
    blocks, head = TactileModality().build_network((4, 150), 10)
    assert len(blocks) == 3
    for block, (out_ch, k, s, p) in zip(blocks, tactile.CONV_LAYERS, strict=True):
        conv, bn, act = block
        assert isinstance(conv, nn.Conv1d) and conv.out_channels == out_ch
        assert (conv.kernel_size, conv.stride, conv.padding) == ((k,), (s,), (p,))
        assert isinstance(bn, nn.BatchNorm1d) and bn.num_features == out_ch
        assert isinstance(act, nn.LeakyReLU) and act.negative_slope == 0.01
    assert [c[0] for c in tactile.CONV_LAYERS] == [512, 256, 128]
    linear = [m for m in head if isinstance(m, nn.Linear)]
    assert [m.out_features for m in linear] == [256, 10]
    assert linear[0].in_features == 128 * 38  # 150 -> 150 -> 75 -> 38 steps
    assert any(isinstance(m, nn.ReLU) for m in head)
    blocks.eval()
    x = torch.rand(3, 4, 150)
    for block, shape in zip(blocks, [(512, 150), (256, 75), (128, 38)], strict=True):
        x = block(x)
        assert tuple(x.shape[1:]) == shape
    assert head(x).shape == (3, 10)


def test_signed_leaky_features_give_a_working_exfecam(modality, one_thread) -> None:
    """LeakyReLU features are partly negative; exFeCAM's sign-keeping Tukey transform must turn
    them into finite distances that still classify real grasps."""
    from clfusion_strategies.exfecam import ExFeCAM

    from clfusion.experiment.extractor import Extractor

    objects = ("blue_bear", "none", "book")
    pre = [icub_series(f"{o}_{t}")[1] for o in objects for t in range(1, 5)]
    stream = [icub_series(f"{o}_{t}")[1] for o in objects for t in range(5, 15)]
    stream_y = np.repeat(np.arange(3), 10)
    state = modality.fit_prepare(pre)
    torch.manual_seed(0)
    blocks, _ = modality.build_network((60, 150), 3)  # untrained: features still signed
    extractor = Extractor("tactile", blocks)
    feats = extractor.features(modality.prepare(stream, state), layers=2)
    assert feats.shape == (30, 512 + 512) and (feats < 0).mean() > 0.05
    train = np.r_[0:7, 10:17, 20:27]
    test = np.setdiff1d(np.arange(30), train)
    model = ExFeCAM()
    model.partial_fit(feats[train], stream_y[train], "taxels")
    model.end_experience("taxels")
    scores = model.decision_function(feats[test], "taxels")
    assert np.all(np.isfinite(scores)) and np.all(scores <= 0)
    # one experience of 3 objects: chance is 33%, nothing to forget yet
    assert (model.predict(feats[test], "taxels") == stream_y[test]).mean() > 0.6
