"""Built-in modalities on real data: decoding, preparation, networks, and that the CNN trains.

Real MNIST digits and FSDD recordings (vendored in av-digits) are used so decoding is
exercised on files recorded by others, not only on arrays this test made up.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import soundfile as sf
import torch
from clfusion_modalities import audio, features, vision
from clfusion_modalities.audio import AudioModality
from clfusion_modalities.features import FeaturesModality
from clfusion_modalities.vision import VisionModality
from realdata import fsdd, mnist_stack
from torch import nn

from clfusion.core.errors import DataError
from clfusion.core.modality import Modality

FSDD_WAV = fsdd(0, "george", 0)


@pytest.fixture(scope="module")
def mnist() -> tuple[np.ndarray, np.ndarray]:
    """300 real MNIST digits (30 of each) as uint8 (N, 28, 28) images and int64 labels."""
    return mnist_stack(30)


def _forward_blocks(blocks: nn.ModuleList, x: torch.Tensor) -> list[torch.Tensor]:
    outs = []
    for block in blocks:
        x = block(x)
        outs.append(x)
    return outs


# --- registration -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("module", "name"), [(vision, "vision"), (audio, "audio"), (features, "features")]
)
def test_hook_returns_a_modality(module: object, name: str) -> None:
    (modality,) = module.clfusion_modalities()
    assert isinstance(modality, Modality)
    assert modality.name == name
    assert modality.extensions and all(e.startswith(".") for e in modality.extensions)
    cfg = modality.config()
    json.dumps(cfg)  # part of a cache key: must serialise
    settings = modality.training()  # declared apart from the cache-key configuration
    assert settings.epochs >= 1 and settings.batch_size >= 1 and settings.lr > 0


# --- vision -------------------------------------------------------------------------------


def test_vision_loads_mnist_png_and_colour_jpeg(tmp_path: Path, mnist: tuple) -> None:
    images, _ = mnist
    m = VisionModality()
    png = tmp_path / "digit.png"
    assert cv2.imwrite(str(png), images[0])
    gray = m.load(png)
    assert gray.shape == (28, 28) and gray.dtype == np.uint8
    np.testing.assert_array_equal(gray, images[0])  # PNG is lossless

    bgr = np.zeros((50, 70, 3), dtype=np.uint8)
    bgr[:, :, 2] = 255  # pure red, in OpenCV's BGR order
    jpg = tmp_path / "red.jpg"
    assert cv2.imwrite(str(jpg), bgr)
    rgb = m.load(jpg)
    assert rgb.shape == (50, 70, 3)
    assert rgb[..., 0].mean() > 240 and rgb[..., 2].mean() < 15  # reordered to RGB

    batch = m.prepare([gray, rgb], None)
    assert batch.shape == (2, 3, 32, 32) and batch.dtype == np.float32
    assert batch.min() >= 0.0 and batch.max() <= 1.0
    np.testing.assert_array_equal(batch[0, 0], batch[0, 1])  # gray replicated
    assert batch[0].max() > 0.9  # the digit's strokes survive the resize
    assert batch[1, 0].mean() > 0.9 and batch[1, 2].mean() < 0.1
    np.testing.assert_array_equal(batch, m.prepare([gray, rgb], None))


def test_vision_16bit_alpha_and_in_memory_arrays(tmp_path: Path) -> None:
    m = VisionModality()
    deep = np.full((40, 40), 65535, dtype=np.uint16)
    deep[:20] = 0
    p16 = tmp_path / "deep.png"
    assert cv2.imwrite(str(p16), deep)
    bgra = np.zeros((33, 31, 4), dtype=np.uint8)
    bgra[..., 0] = 255  # blue
    bgra[..., 3] = 128
    p4 = tmp_path / "alpha.png"
    assert cv2.imwrite(str(p4), bgra)
    loaded16, loaded4 = m.load(p16), m.load(p4)
    assert loaded16.dtype == np.uint16 and loaded4.shape == (33, 31, 4)
    in_memory = np.full((10, 12, 3), 0.25, dtype=np.float32)
    batch = m.prepare([loaded16, loaded4, in_memory], None)
    assert batch.shape == (3, 3, 32, 32)
    assert batch[0, :, :16].max() == 0.0 and batch[0, :, 16:].min() == 1.0
    np.testing.assert_allclose(batch[1, 2], 1.0)  # blue, alpha dropped
    np.testing.assert_allclose(batch[1, :2], 0.0)
    np.testing.assert_allclose(batch[2], 0.25, atol=1e-6)


def test_vision_rejects_bad_files_and_arrays(tmp_path: Path) -> None:
    m = VisionModality()
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"this is not a png")
    with pytest.raises(DataError, match="broken.png"):
        m.load(bad)
    with pytest.raises(DataError, match="missing.png"):
        m.load(tmp_path / "missing.png")
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    with pytest.raises(DataError, match="empty.jpg"):
        m.load(empty)
    with pytest.raises(DataError, match="sample 1"):
        m.prepare([np.zeros((8, 8)), np.zeros((3, 32, 32))], None)  # channels-first
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        m.prepare([np.full((8, 8), 255.0)], None)
    with pytest.raises(DataError, match="uint8 or uint16"):
        m.prepare([np.full((8, 8), 255, dtype=np.int64)], None)


def test_vision_network_matches_table_1() -> None:
    m = VisionModality()
    torch.manual_seed(0)
    blocks, head = m.build_network((3, 32, 32), 10)
    assert len(blocks) == 5
    x = torch.rand(4, 3, 32, 32)
    outs = _forward_blocks(blocks, x)
    assert [tuple(o.shape[1:]) for o in outs] == [
        (16, 32, 32),
        (32, 16, 16),
        (64, 8, 8),
        (64, 2, 2),
        (128, 1, 1),
    ]
    assert all(o.min() >= 0 for o in outs)  # ReLU last: fine for FeCAM's square root
    assert head(outs[-1]).shape == (4, 10)
    widths = [layer.out_features for layer in head if isinstance(layer, nn.Linear)]
    assert widths == [2000, 1000, 10]


def test_vision_network_fits_real_digits(mnist: tuple, one_thread: None) -> None:
    """~200 real digits to > 80 % train accuracy in a few epochs: the stack trains."""
    images, labels = mnist
    m = VisionModality()
    x = torch.from_numpy(m.prepare(list(images[:200]), None))
    y = torch.from_numpy(labels[:200])
    torch.manual_seed(0)
    blocks, head = m.build_network((3, 32, 32), 10)
    net = nn.Sequential(*blocks, head)
    opt = torch.optim.Adam(net.parameters(), lr=m.lr)
    gen = torch.Generator().manual_seed(0)
    for _ in range(6):
        net.train()
        for idx in torch.randperm(len(x), generator=gen).split(32):
            loss = nn.functional.cross_entropy(net(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    net.eval()
    with torch.no_grad():
        accuracy = (net(x).argmax(1) == y).float().mean().item()
    assert accuracy > 0.8


# --- audio --------------------------------------------------------------------------------


def test_audio_loads_fsdd_and_resamples_stereo(tmp_path: Path) -> None:
    m = AudioModality()
    wave = m.load(FSDD_WAV)
    assert wave.ndim == 1 and wave.dtype == np.float32
    assert len(wave) == sf.info(str(FSDD_WAV)).frames  # already 8 kHz: untouched length
    assert 0 < np.abs(wave).max() <= 1.0

    rate, n = 44100, 44100 + 441  # 1.01 s
    t = np.arange(n) / rate
    tone = 0.5 * np.sin(2 * np.pi * 440.0 * t)
    stereo = tmp_path / "stereo.wav"
    sf.write(str(stereo), np.stack([tone, 0.5 * tone], axis=1), rate, subtype="FLOAT")
    mono = m.load(stereo)
    assert mono.ndim == 1 and mono.dtype == np.float32
    assert len(mono) == math.ceil(n * 8000 / rate)  # 8080 samples
    rms = float(np.sqrt(np.mean(mono[200:-200] ** 2)))
    assert rms == pytest.approx(0.75 * 0.5 / math.sqrt(2), rel=0.02)  # channels averaged


def test_audio_prepare_shape_and_determinism(tmp_path: Path) -> None:
    m = AudioModality()
    speech = m.load(FSDD_WAV)
    long = np.tile(speech, 6)  # longer than 1 s: centre kept
    silent = np.zeros(100, dtype=np.float32)
    batch = m.prepare([speech, long, silent], None)
    assert batch.shape == (3, 1, 40, 32) and batch.dtype == np.float32
    assert np.all(np.isfinite(batch))
    np.testing.assert_allclose(batch[0].mean(), 0.0, atol=1e-4)
    np.testing.assert_allclose(batch[0].std(), 1.0, atol=1e-3)
    np.testing.assert_array_equal(batch[2], 0.0)
    np.testing.assert_array_equal(m.prepare([speech], None), batch[:1])  # batch-independent
    with pytest.raises(DataError, match="sample 0"):
        m.prepare([np.zeros((2, 100), dtype=np.float32)], None)


def test_audio_rejects_corrupt_and_empty_files(tmp_path: Path) -> None:
    m = AudioModality()
    corrupt = tmp_path / "corrupt.wav"
    corrupt.write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunkjunk")
    with pytest.raises(DataError, match="corrupt.wav"):
        m.load(corrupt)
    empty = tmp_path / "empty.flac"
    sf.write(str(empty), np.zeros((0, 1), dtype=np.float32), 16000)
    with pytest.raises(DataError, match="empty.flac"):
        m.load(empty)
    with pytest.raises(DataError, match="nothing.ogg"):
        m.load(tmp_path / "nothing.ogg")


def test_audio_network_shapes() -> None:
    m = AudioModality()
    torch.manual_seed(0)
    blocks, head = m.build_network((1, 40, 32), 10)
    x = torch.from_numpy(m.prepare([m.load(FSDD_WAV)] * 3, None))
    outs = _forward_blocks(blocks, x)
    assert 3 <= len(blocks) <= 4
    assert sum(o[0].numel() for o in outs[-2:]) <= 600  # covariance stays small
    assert all(o.min() >= 0 for o in outs)
    assert head(outs[-1]).shape == (3, 10)


# --- features -----------------------------------------------------------------------------


def test_features_load_and_prepare(tmp_path: Path) -> None:
    m = FeaturesModality()
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    np.save(a, np.arange(5, dtype=np.float64))
    np.save(b, np.array([1, 0, 1, 1, 0], dtype=np.int16))
    batch = m.prepare([m.load(a), m.load(b)], None)
    assert batch.shape == (2, 5) and batch.dtype == np.float32
    np.testing.assert_array_equal(batch[0], np.arange(5))
    assert m.build_network((5,), 3) is None
    with pytest.raises(DataError, match="sample 1"):
        m.prepare([np.zeros(5), np.zeros(4)], None)


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (np.zeros((2, 3)), "1-D"),
        (np.array([1.0, np.nan, 2.0]), "non-finite"),
        (np.array(["a", "b"]), "real numbers"),
        (np.array([1e300]), "non-finite"),  # overflows float32
        (np.zeros(0), "empty"),
    ],
)
def test_features_rejects_bad_npy(tmp_path: Path, content: np.ndarray, why: str) -> None:
    path = tmp_path / "bad.npy"
    np.save(path, content)
    with pytest.raises(DataError, match=f"bad.npy.*{why}"):
        FeaturesModality().load(path)


def test_features_rejects_pickles_and_garbage(tmp_path: Path) -> None:
    pickled = tmp_path / "pickled.npy"
    np.save(pickled, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DataError, match="pickled.npy"):
        FeaturesModality().load(pickled)
    garbage = tmp_path / "garbage.npy"
    garbage.write_bytes(b"\x93NUMPY nonsense")
    with pytest.raises(DataError, match="garbage.npy"):
        FeaturesModality().load(garbage)
