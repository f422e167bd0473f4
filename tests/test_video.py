"""Videos in a manifest: frames at a fixed rate, one sample each, the video as their group.

The clips are written here with OpenCV from real MNIST digits (a digit drifting across the
frame), in both containers the ``vision`` modality accepts.
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest
from clfusion_modalities.vision import VisionModality, read_video
from realdata import mnist_stack

from clfusion.core.errors import DataError, UsageError
from clfusion.experiment.data import load_manifest, registered_modalities
from clfusion.experiment.stream import assign_splits

CODECS = {".avi": "MJPG", ".mp4": "mp4v"}


def digits(n: int) -> list[tuple[int, np.ndarray]]:
    """``n`` real MNIST digits (vendored in av-digits), labels mixed as in the csv."""
    images, labels = mnist_stack(-(-n // 10))
    return [(int(lab), img) for lab, img in zip(labels, images, strict=True)][:n]


def write_clip(path: Path, digit: np.ndarray, seconds: float = 3.0, fps: float = 25.0) -> int:
    """A colour clip of ``digit`` drifting right on a 64x48 frame; returns the frame count."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*CODECS[path.suffix]), fps, (64, 48))
    assert writer.isOpened()
    n = int(round(seconds * fps))
    for i in range(n):
        frame = np.zeros((48, 64, 3), np.uint8)
        x = 4 + (i * 30) // n
        frame[10:38, x : x + 28, 2] = digit  # BGR: the digit is red
        writer.write(frame)
    writer.release()
    return n


@pytest.mark.parametrize("ext", [".avi", ".mp4"])
def test_frames_at_10_fps_in_rgb(tmp_path: Path, ext: str) -> None:
    (_, digit), *_ = digits(1)
    path = tmp_path / f"clip{ext}"
    assert write_clip(path, digit) == 75  # 3 s at 25 fps
    frames = VisionModality().expand(path)
    assert len(frames) == 30  # 3 s at 10 fps
    assert all(f.shape == (48, 64, 3) and f.dtype == np.uint8 for f in frames)
    red, green, blue = (frames[0][..., c].astype(int).sum() for c in range(3))
    assert red > 4 * max(green, blue, 1)  # BGR from OpenCV was turned into RGB (lossy codecs)
    assert len(read_video(path, 5.0)) == 15 and len(read_video(path, 100.0)) == 75
    # frames are the clip's own at 0, 0.1, 0.2 ... s: frame 1 at 10 fps is file frame 3 (0.12 s)
    every = read_video(path, 100.0)
    np.testing.assert_array_equal(frames[1], every[3])


def test_manifest_video_rows_become_frames_with_one_group(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rows = []
    for k, (label, digit) in enumerate(digits(8)):
        ext = ".avi" if k % 2 else ".mp4"
        write_clip(tmp_path / f"clip{k}{ext}", digit, seconds=1.0 + 0.5 * (k % 3))
        group = "operator_a" if k == 7 else ""
        rows.append([f"clip{k}{ext}", str(label), "vision", group, "", "camera"])
    (_, still), *_ = digits(1)
    cv2.imwrite(str(tmp_path / "still.png"), still)
    rows.append(["still.png", rows[0][1], "vision", "", "", "camera"])
    with open(tmp_path / "manifest.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["path", "label", "modality", "group", "split", "domain"])
        writer.writerows(rows)

    source = load_manifest(tmp_path, registered_modalities())
    (camera,) = source.domains
    expected = [int(10 * (1.0 + 0.5 * (k % 3))) for k in range(8)]  # 10, 15, 20 frames
    assert len(camera.items) == sum(expected) + 1
    groups, counts = np.unique(camera.groups, return_counts=True)
    table = dict(zip(groups.tolist(), counts.tolist(), strict=True))
    for k, n in enumerate(expected[:7]):
        ext = ".avi" if k % 2 else ".mp4"
        assert table[f"clip{k}{ext}"] == n  # the video is the group of its frames
    assert table["operator_a"] == expected[7]  # a row's own group wins
    assert table[""] == 1  # the still image keeps its (empty) group
    assert camera.origins[12] == "manifest.csv row 3 (clip1.avi) frame 2"
    assert isinstance(camera.items[0], np.ndarray) and str(camera.items[-1]).endswith("still.png")

    # group-aware carving: no video has frames on two sides of a split
    splits, notes = assign_splits(camera.labels, camera.groups, camera.splits)
    assert any("carved" in n for n in notes)
    for g in groups:
        if g:
            assert len(set(splits[camera.groups == g])) == 1, g

    # the rate is a setting outside the manifest
    monkeypatch.setenv("CLFUSION_VIDEO_FPS", "5")
    # a clip of n frames at 25 fps keeps frames 0, 5, 10, ...: (n - 1) // 5 + 1 of them
    at_5 = [(round((1.0 + 0.5 * (k % 3)) * 25) - 1) // 5 + 1 for k in range(8)]
    assert at_5 == [5, 8, 10, 5, 8, 10, 5, 8]
    assert len(load_manifest(tmp_path, registered_modalities()).domains[0].items) == sum(at_5) + 1
    assert VisionModality().config()["video_fps"] == 5.0
    monkeypatch.setenv("CLFUSION_VIDEO_FPS", "fast")
    with pytest.raises(UsageError, match="CLFUSION_VIDEO_FPS"):
        load_manifest(tmp_path, registered_modalities())


def test_broken_video_names_the_row(tmp_path: Path) -> None:
    (tmp_path / "a.mp4").write_bytes(b"this is not a video")
    (tmp_path / "manifest.csv").write_text("path,label,modality\na.mp4,x,vision\n")
    with pytest.raises(DataError) as info:
        load_manifest(tmp_path, registered_modalities())
    message = str(info.value)
    assert "manifest.csv row 2" in message and "a.mp4" in message and "\n" not in message
    with pytest.raises(DataError, match="is a video"):
        VisionModality().load(tmp_path / "a.mp4")
