"""Images and video frames are bounded before they are decoded: the pixel limit read from the
header (``CLFUSION_MAX_PIXELS``), and large JPEGs decoded at reduced scale, since the vision
modality resizes every image to 32x32 anyway (issue 24)."""

from __future__ import annotations

import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from clfusion_modalities import vision
from clfusion_modalities.vision import VisionModality, read_video

from clfusion.cli.main import main
from clfusion.core.errors import DataError, UsageError


def flat_png(path: Path, width: int, height: int) -> Path:
    """A valid 8-bit gray PNG of ``width`` x ``height`` zeros, compressed row by row so that
    even 16000x16000 (256 megapixels, a few hundred kB of file) is written in a second without
    holding the image."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body).to_bytes(4, "big")
        return len(body).to_bytes(4, "big") + kind + body + crc

    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    packer = zlib.compressobj(1)
    row = bytes(width + 1)  # filter byte 0, then the row's pixels
    idat = b"".join(packer.compress(row * 500) for _ in range(height // 500))
    idat += packer.compress(row * (height % 500)) + packer.flush()
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    )
    return path


def test_a_16000_square_png_is_refused_from_its_header_in_one_line(tmp_path, capsys):
    data = tmp_path / "huge"
    data.mkdir()
    flat_png(data / "huge.png", 16000, 16000)
    for i in range(4):
        assert cv2.imwrite(str(data / f"x{i}.png"), np.full((28, 28), 60 * i, np.uint8))
    (data / "manifest.csv").write_text(
        "path,label,modality\nhuge.png,0,vision\n"
        + "".join(f"x{i}.png,{i % 2},vision\n" for i in range(4))
    )
    start = time.perf_counter()
    with pytest.raises(DataError) as info:
        VisionModality().load(data / "huge.png")
    assert time.perf_counter() - start < 2.0
    assert "16000x16000 (256.0 megapixels)" in str(info.value)
    assert "CLFUSION_MAX_PIXELS" in str(info.value) and "huge.png" in str(info.value)
    start = time.perf_counter()
    code = main(["bench", "--strategy", "exfecam", "--data", str(data), "--quiet"])
    took = time.perf_counter() - start
    err = capsys.readouterr().err
    # the command's own start (torch, the manifest) is most of it; a full decode took 75 s
    assert code == 1 and took < 15.0, (code, took, err)
    assert len(err.strip().splitlines()) == 1
    assert "row 2" in err and "huge.png" in err and "over the limit of 50 megapixels" in err


def test_the_limit_is_inclusive_and_can_be_raised(tmp_path, monkeypatch):
    m = VisionModality()
    monkeypatch.setenv("CLFUSION_MAX_PIXELS", "10000")
    assert m.load(flat_png(tmp_path / "at.png", 100, 100)).shape == (100, 100)
    with pytest.raises(DataError, match="100x101"):
        m.load(flat_png(tmp_path / "over.png", 100, 101))
    monkeypatch.setenv("CLFUSION_MAX_PIXELS", "1.1e4")
    assert m.load(tmp_path / "over.png").shape == (101, 100)
    monkeypatch.delenv("CLFUSION_MAX_PIXELS")
    assert vision.max_pixels() == vision.MAX_PIXELS == 50_000_000
    for bad in ("0", "-5", "lots", "inf"):
        monkeypatch.setenv("CLFUSION_MAX_PIXELS", bad)
        with pytest.raises(UsageError, match="CLFUSION_MAX_PIXELS must be a positive"):
            vision.max_pixels()


def test_header_sizes_match_what_opencv_decodes(tmp_path):
    image = np.zeros((37, 53, 3), np.uint8)
    for ext, params in [
        (".png", []),
        (".bmp", []),
        (".jpg", []),
        (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]),
    ]:
        ok, data = cv2.imencode(ext, image, params)
        assert ok and vision.header_size(data) == (53, 37), ext
    assert vision.header_size(b"GIF89a....") is None
    assert vision.header_size(b"\xff\xd8\xff\xda") is None  # scan data before any frame header
    path = tmp_path / "x.png"
    path.write_bytes(b"GIF89a" + bytes(40))
    with pytest.raises(DataError, match="x.png: not a PNG, JPEG or BMP file"):
        VisionModality().load(path)


def _photo(side: int) -> np.ndarray:
    """A smooth colour scene (gradients and a soft disc), BGR, as a photo is at 32x32."""
    y, x = np.mgrid[0:side, 0:side] / side
    disc = np.exp(-(((x - 0.6) ** 2 + (y - 0.4) ** 2) / 0.05))
    bgr = np.stack([x, y, disc], axis=2) * 255
    return bgr.round().astype(np.uint8)


@pytest.mark.parametrize("side, factor", [(400, 8), (255, 4), (100, 2), (63, 1)])
def test_a_large_jpeg_decodes_reduced_and_prepares_as_the_full_decode(tmp_path, side, factor):
    """libjpeg's scaled decode (1/2, 1/4, 1/8) against the full decode, both then resized to
    32x32 by ``prepare`` (INTER_AREA). Not exact (the scaled decode averages in the DCT domain):
    measured, the largest difference is 0.011-0.014 of the [0, 1] range on this smooth scene and
    0.040 on a drawing of 2-pixel lines (1200x1200, 1/8 scale)."""
    path = tmp_path / "photo.jpg"
    assert cv2.imwrite(str(path), _photo(side), [cv2.IMWRITE_JPEG_QUALITY, 95])
    m = VisionModality()
    reduced = m.load(path)
    assert reduced.shape == (-(-side // factor), -(-side // factor), 3)
    full = cv2.cvtColor(
        cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB
    )
    a, b = m.prepare([reduced], None), m.prepare([full], None)
    assert np.abs(a - b).max() < 0.02
    lines = np.zeros((1200, 1200, 3), np.uint8)
    for i in range(0, 1200, 37):
        cv2.line(lines, (i, 0), (1199 - i, 1199), (255, 255, 255), 2)
    assert cv2.imwrite(str(path), lines, [cv2.IMWRITE_JPEG_QUALITY, 95])
    full = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_UNCHANGED)
    gap = m.prepare([m.load(path)], None) - m.prepare([full[..., ::-1]], None)
    assert m.load(path).shape == (150, 150, 3) and np.abs(gap).max() < 0.05


def test_a_video_frame_over_the_limit_is_refused_before_reading(tmp_path, monkeypatch):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for _ in range(5):
        writer.write(np.zeros((48, 64, 3), np.uint8))
    writer.release()
    assert len(read_video(path, 10.0)) == 5
    monkeypatch.setenv("CLFUSION_MAX_PIXELS", str(64 * 48 - 1))
    with pytest.raises(DataError, match=r"clip.avi: a frame is 64x48 .*CLFUSION_MAX_PIXELS"):
        read_video(path, 10.0)
