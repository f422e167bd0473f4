"""Tests of the bring-your-own-data loaders (:mod:`clfusion.experiment.data`) and the two data
benchmarks.

Manifest folders are built in ``tmp_path`` from real files (FSDD recordings, MNIST digits from
the vendored av-digits folder, see ``realdata``) so the loaders are exercised on what users
actually have, and every error a user can hit is checked to name the file and the row.
"""

from __future__ import annotations

import csv
import shutil
from importlib.resources import files
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from realdata import fsdd_wav, mnist_csv_rows, mnist_images

from clfusion.core.errors import DataError
from clfusion.core.source import Benchmark, Source
from clfusion.experiment.data import class_sort_key, load_folder, load_manifest, load_npz

MODALITIES = {"vision": (".png", ".jpg"), "audio": (".wav", ".flac"), "features": (".npy",)}
HEADER = ("path", "label", "modality", "group", "split", "domain")

# --------------------------------------------------------------------------------------------
# helpers


def write_manifest(folder: Path, rows: list[tuple[str, ...]], header=HEADER) -> Path:
    with open(folder / "manifest.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
    return folder / "manifest.csv"


@pytest.fixture(scope="module")
def real_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny real manifest folder: 3 MNIST images and 3 FSDD recordings of digits 0-2."""
    folder = tmp_path_factory.mktemp("real")
    (folder / "vision").mkdir()
    (folder / "audio").mkdir()
    for label, images in mnist_images(3, (0, 1, 2)).items():
        for i, image in enumerate(images):
            assert cv2.imwrite(str(folder / "vision" / f"{label}_{i}.png"), image)
    for digit in (0, 1, 2):
        for speaker, take in (("george", 0), ("george", 1), ("jackson", 0)):
            name = f"{digit}_{speaker}_{take}.wav"
            shutil.copyfile(fsdd_wav(digit, speaker, take), folder / "audio" / name)
    return folder


def real_rows() -> list[tuple[str, ...]]:
    """Rows for :func:`real_folder`: vision first, audio grouped by speaker."""
    rows: list[tuple[str, ...]] = []
    for label in (0, 1, 2):
        for i, split in enumerate(("pretrain", "train", "test")):
            rows.append((f"vision/{label}_{i}.png", str(label), "vision", "", split, ""))
    for digit in (0, 1, 2):
        for speaker, take in (("george", 0), ("george", 1), ("jackson", 0)):
            name = f"audio/{digit}_{speaker}_{take}.wav"
            rows.append((name, str(digit), "audio", speaker, "", "speech"))
    return rows


def copy_folder(src: Path, dst: Path, rows: list[tuple[str, ...]], header=HEADER) -> Path:
    """A copy of the real folder's files with a different manifest."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("manifest.csv"))
    write_manifest(dst, rows, header)
    return dst


def error_of(fn, *args, **kwargs) -> str:
    with pytest.raises(DataError) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message, "errors are shown as one line"
    return message


# --------------------------------------------------------------------------------------------
# manifest: happy path


def test_manifest_loads_real_files(real_folder: Path, tmp_path: Path) -> None:
    folder = copy_folder(real_folder, tmp_path / "data", real_rows())
    source = load_manifest(folder, MODALITIES)

    assert isinstance(source, Source)
    assert source.name == "data"
    assert source.classes == ["0", "1", "2"]
    assert [d.name for d in source.domains] == ["vision", "speech"]
    vision, speech = source.domains
    assert vision.modality == "vision" and speech.modality == "audio"
    assert len(vision.items) == 9 and len(speech.items) == 9
    assert all(isinstance(p, Path) and p.is_absolute() and p.is_file() for p in vision.items)
    assert vision.items[0] == (folder / "vision" / "0_0.png").resolve()
    assert vision.labels.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert vision.splits.tolist() == ["pretrain", "train", "test"] * 3
    assert vision.groups.tolist() == [""] * 9
    assert speech.groups.tolist() == ["george", "george", "jackson"] * 3
    assert speech.splits.tolist() == [""] * 9
    # header is line 1, so the first data row is row 2; audio starts after 9 vision rows
    assert vision.origins[0] == "manifest.csv row 2 (vision/0_0.png)"
    assert speech.origins[0] == "manifest.csv row 11 (audio/0_george_0.wav)"
    # the files are real and readable
    assert cv2.imread(str(vision.items[4]), cv2.IMREAD_GRAYSCALE).shape == (28, 28)


def test_manifest_optional_columns_and_domain_default(real_folder: Path, tmp_path: Path) -> None:
    """Without group/split/domain columns the domain is the modality, in first-seen order."""
    rows = [(r[1], r[0], r[2]) for r in real_rows()]  # header order is free
    rows = rows[9:] + rows[:9]  # audio first
    folder = copy_folder(real_folder, tmp_path / "d", rows, header=("label", "path", "modality"))
    source = load_manifest(folder, MODALITIES, name="mine")
    assert source.name == "mine"
    assert [(d.name, d.modality) for d in source.domains] == [
        ("audio", "audio"),
        ("vision", "vision"),
    ]
    assert source.domains[0].splits.tolist() == [""] * 9
    assert source.domains[0].groups.tolist() == [""] * 9


def test_manifest_domain_may_miss_a_class(real_folder: Path, tmp_path: Path) -> None:
    rows = [r for r in real_rows() if not (r[2] == "audio" and r[1] == "2")]
    source = load_manifest(copy_folder(real_folder, tmp_path / "d", rows), MODALITIES)
    assert source.classes == ["0", "1", "2"]
    assert sorted(set(source.domains[1].labels.tolist())) == [0, 1]


def test_manifest_numeric_labels_sort_numerically(real_folder: Path, tmp_path: Path) -> None:
    names = {"0": "10", "1": "2", "2": "1"}
    rows = [(r[0], names[r[1]], *r[2:]) for r in real_rows()]
    source = load_manifest(copy_folder(real_folder, tmp_path / "d", rows), MODALITIES)
    assert source.classes == ["1", "2", "10"]
    # vision rows were labelled 10, 2, 1 (three each)
    assert source.domains[0].labels.tolist() == [2, 2, 2, 1, 1, 1, 0, 0, 0]


def test_class_sort_key_mixed() -> None:
    labels = ["cat", "10", "2", "1.5", "-1", "ant", "02"]
    assert sorted(labels, key=class_sort_key) == ["-1", "1.5", "02", "2", "10", "ant", "cat"]


# --------------------------------------------------------------------------------------------
# manifest: errors (each names the file and the row)


def test_no_manifest(tmp_path: Path) -> None:
    message = error_of(load_manifest, tmp_path, MODALITIES)
    assert str(tmp_path) in message and "manifest.csv" in message


def test_missing_required_column(real_folder: Path, tmp_path: Path) -> None:
    rows = [(r[0], r[2]) for r in real_rows()]
    folder = copy_folder(real_folder, tmp_path / "d", rows, header=("path", "modality"))
    message = error_of(load_manifest, folder, MODALITIES)
    assert str(folder / "manifest.csv") in message and "row 1" in message
    assert "label" in message


@pytest.mark.parametrize("content", ["", "\n\n", "path,label,modality\n"])
def test_empty_manifest(tmp_path: Path, content: str) -> None:
    (tmp_path / "manifest.csv").write_text(content)
    message = error_of(load_manifest, tmp_path, MODALITIES)
    assert str(tmp_path / "manifest.csv") in message and "empty manifest" in message


def _broken(real_folder: Path, tmp_path: Path, row: int, change: dict[int, str]) -> Path:
    """The real folder whose data row ``row`` (0-based, file line ``row + 2``) is changed."""
    rows = [list(r) for r in real_rows()]
    for col, value in change.items():
        rows[row][col] = value
    return copy_folder(real_folder, tmp_path / "d", [tuple(r) for r in rows])


@pytest.mark.parametrize(
    ("row", "change", "expect"),
    [
        (4, {0: "vision/9_9.png"}, "vision/9_9.png does not exist"),
        (3, {4: "validation"}, "unknown split 'validation'"),
        (12, {2: "sonar"}, "unknown modality 'sonar'"),
        (12, {2: "vision"}, "extension '.wav'"),
        (5, {0: "/etc/passwd"}, "absolute path"),
        (5, {0: "../real0/vision/0_0.png"}, "outside the folder"),
        (6, {0: "vision/0_0.png"}, "already listed in row 2"),
        (10, {5: "vision"}, "domain 'vision' has modality 'vision' (row 2)"),
        (7, {1: ""}, "empty label"),
    ],
)
def test_manifest_row_errors(
    real_folder: Path, tmp_path: Path, row: int, change: dict[int, str], expect: str
) -> None:
    folder = _broken(real_folder, tmp_path, row, change)
    message = error_of(load_manifest, folder, MODALITIES)
    assert f"{folder / 'manifest.csv'} row {row + 2}:" in message
    assert expect in message


def test_manifest_path_may_use_dotdot_inside(real_folder: Path, tmp_path: Path) -> None:
    folder = _broken(real_folder, tmp_path, 0, {0: "audio/../vision/./0_0.png"})
    source = load_manifest(folder, MODALITIES)
    assert source.domains[0].items[0] == (folder / "vision" / "0_0.png").resolve()


def test_manifest_wrong_extension_names_the_modality_extensions(
    real_folder: Path, tmp_path: Path
) -> None:
    folder = _broken(real_folder, tmp_path, 0, {2: "audio", 5: "speech"})
    message = error_of(load_manifest, folder, MODALITIES)
    assert "row 2:" in message and "'.png'" in message and "'audio'" in message
    assert ".wav" in message


def test_class_with_one_sample_in_a_domain(real_folder: Path, tmp_path: Path) -> None:
    # audio digit 2 keeps only its first recording (file line 17)
    rows = [r for r in real_rows() if not (r[2] == "audio" and r[1] == "2")]
    rows.append(real_rows()[15])
    folder = copy_folder(real_folder, tmp_path / "d", rows)
    message = error_of(load_manifest, folder, MODALITIES)
    assert f"{folder / 'manifest.csv'} row 17:" in message
    assert "class '2'" in message and "domain 'speech'" in message


def test_unlabeled_rows_may_omit_the_label(real_folder: Path, tmp_path: Path) -> None:
    folder = _broken(real_folder, tmp_path, 0, {1: "", 4: "unlabeled"})
    source = load_manifest(folder, MODALITIES)
    assert source.domains[0].labels[0] == -1
    assert source.classes == ["0", "1", "2"]


def test_load_folder_dispatch(real_folder: Path, tmp_path: Path) -> None:
    folder = copy_folder(real_folder, tmp_path / "d", real_rows())
    assert [d.name for d in load_folder(folder, MODALITIES).domains] == ["vision", "speech"]
    npz = tmp_path / "f.npz"
    np.savez(npz, X=np.ones((4, 3)), y=np.array([0, 0, 1, 1]))
    assert load_folder(npz, MODALITIES).domains[0].modality == "features"
    other = tmp_path / "notes.txt"
    other.write_text("hello")
    assert "is neither a folder with manifest.csv nor a .npz file" in error_of(
        load_folder, other, MODALITIES
    )
    assert "does not exist" in error_of(load_folder, tmp_path / "missing", MODALITIES)


# --------------------------------------------------------------------------------------------
# npz


def test_npz_happy_path(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(8, 5))
    path = tmp_path / "feats.npz"
    np.savez(
        path,
        X=X,
        y=np.array(["10", "2", "10", "2", "10", "2", "10", "2"]),
        domain=np.array(["joints"] * 4 + ["taxels"] * 4),
        group=np.array([1, 1, 2, 2, 3, 3, 4, 4]),
        split=np.array(["train", "test", "test", "train", "pretrain", "pretrain", "", ""]),
    )
    source = load_npz(path)
    assert source.name == "feats" and source.classes == ["2", "10"]
    assert [(d.name, d.modality) for d in source.domains] == [
        ("joints", "features"),
        ("taxels", "features"),
    ]
    joints = source.domains[0]
    assert joints.labels.tolist() == [1, 0, 1, 0]
    assert joints.groups.tolist() == ["1", "1", "2", "2"]
    assert joints.splits.tolist() == ["train", "test", "test", "train"]
    assert joints.origins[1] == "feats.npz row 1"
    assert source.domains[1].origins[0] == "feats.npz row 4"
    item = joints.items[2]
    assert isinstance(item, np.ndarray) and item.dtype == np.float32 and item.shape == (5,)
    np.testing.assert_allclose(item, X[2].astype(np.float32))


def test_npz_defaults(tmp_path: Path) -> None:
    path = tmp_path / "f.npz"
    np.savez(path, X=np.arange(12, dtype=np.int32).reshape(6, 2), y=np.array([0, 1, 2] * 2))
    source = load_npz(path, name="n")
    assert source.name == "n"
    [domain] = source.domains
    assert domain.name == "features" and domain.modality == "features"
    assert domain.splits.tolist() == [""] * 6 and domain.groups.tolist() == [""] * 6


@pytest.mark.parametrize(
    ("arrays", "expect"),
    [
        ({"y": np.array([0, 1])}, "no array 'X'"),
        ({"X": np.ones((2, 2))}, "no array 'y'"),
        ({"X": np.ones((4, 2)), "y": np.array([0, 0, 1])}, "'y' has shape (3,) but X has 4"),
        ({"X": np.ones(4), "y": np.array([0, 0, 1, 1])}, "X must be a 2-D numeric array"),
        ({"X": np.ones((4, 2)), "y": np.array([0.5] * 4)}, "'y' must hold integers or strings"),
        (
            {"X": np.ones((4, 2)), "y": np.zeros(4, int), "domain": np.array(["a"] * 3)},
            "'domain' has shape (3,)",
        ),
        (
            {"X": np.ones((4, 2)), "y": np.array([0, 0, 1, 1]), "split": np.array(["dev"] * 4)},
            "row 0: unknown split 'dev'",
        ),
        ({"X": np.ones((4, 2)), "y": np.array([0, 0, 0, 1])}, "row 3: class '1' has only 1"),
    ],
)
def test_npz_errors(tmp_path: Path, arrays: dict[str, np.ndarray], expect: str) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    message = error_of(load_npz, path)
    assert str(path) in message and expect in message


def test_npz_non_finite_names_the_row(tmp_path: Path) -> None:
    X = np.ones((4, 3))
    X[2, 1] = np.nan
    path = tmp_path / "bad.npz"
    np.savez(path, X=X, y=np.array([0, 0, 1, 1]))
    message = error_of(load_npz, path)
    assert f"{path} row 2:" in message and "non-finite" in message


def test_npz_domains_of_different_widths_leave_their_unused_columns_nan(tmp_path: Path) -> None:
    X = np.full((8, 5), np.nan)
    X[:4, :2] = np.arange(8.0).reshape(4, 2)  # joints: 2 features
    X[4:, 1:] = np.arange(16.0).reshape(4, 4)  # taxels: 4 features, from column 1
    path = tmp_path / "widths.npz"
    y = np.array([0, 0, 1, 1] * 2)
    np.savez(path, X=X, y=y, domain=np.array(["joints"] * 4 + ["taxels"] * 4))
    joints, taxels = load_npz(path).domains
    assert [item.tolist() for item in joints.items] == X[:4, :2].tolist()
    assert [item.tolist() for item in taxels.items] == X[4:, 1:].tolist()
    X[6, 3] = np.nan  # a NaN in a column the domain uses is still an error
    np.savez(path, X=X, y=y, domain=np.array(["joints"] * 4 + ["taxels"] * 4))
    message = error_of(load_npz, path)
    assert f"{path} row 6:" in message and "non-finite" in message


def test_npz_object_arrays_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "pickled.npz"
    np.savez(path, X=np.ones((4, 2)), y=np.array(["a", "a", 3, 3], dtype=object))
    message = error_of(load_npz, path)
    assert str(path) in message and "'y'" in message and "pickle" in message


def test_npz_not_an_archive(tmp_path: Path) -> None:
    path = tmp_path / "junk.npz"
    path.write_bytes(b"not a zip file")
    assert f"{path}: not an .npz archive" in error_of(load_npz, path)
    single = tmp_path / "single.npz"
    with open(single, "wb") as handle:
        np.save(handle, np.ones(3))
    assert "a single .npy array" in error_of(load_npz, single)
    assert "does not exist" in error_of(load_npz, tmp_path / "missing.npz")


# --------------------------------------------------------------------------------------------
# benchmarks


def _fake_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    """Stand-in modality plugins: the real ones import torch, which these tests do not need."""
    from clfusion.core import registry

    fake = {name: SimpleNamespace(name=name, extensions=exts) for name, exts in MODALITIES.items()}
    monkeypatch.setattr(registry, "modalities", lambda: fake)


def test_av_digits_vendored_manifest() -> None:
    folder = Path(str(files("clfusion_benchmarks") / "data" / "av_digits"))
    source = load_manifest(folder, MODALITIES)
    assert source.classes == [str(d) for d in range(10)]
    vision, audio = source.domains
    assert (vision.name, vision.modality, len(vision.items)) == ("vision", "vision", 5000)
    assert (audio.name, audio.modality, len(audio.items)) == ("audio", "audio", 3000)
    for domain, expected in (
        (vision, {"pretrain": 1000, "train": 3000, "test": 1000}),
        (audio, {"pretrain": 1500, "train": 750, "test": 750}),
    ):
        splits, counts = np.unique(domain.splits, return_counts=True)
        assert dict(zip(splits.tolist(), counts.tolist(), strict=True)) == expected
        # every class is balanced within every split
        for split in expected:
            per_class = np.bincount(domain.labels[domain.splits == split], minlength=10)
            assert (per_class == expected[split] // 10).all()
    pretrain_speakers = set(audio.groups[audio.splits == "pretrain"].tolist())
    stream_speakers = set(audio.groups[audio.splits != "pretrain"].tolist())
    assert pretrain_speakers == {"theo", "yweweler", "nicolas"}
    assert stream_speakers == {"george", "jackson", "lucas"}
    assert (folder / "LICENSE.md").is_file() and (folder / "README.md").is_file()


def test_av_digits_benchmark(monkeypatch: pytest.MonkeyPatch) -> None:
    from clfusion_benchmarks import av_digits

    _fake_registry(monkeypatch)
    [bench] = av_digits.clfusion_benchmarks()
    assert isinstance(bench, Benchmark)
    assert bench.name == "av-digits" and bench.needs_data is False
    assert "\n" not in bench.description
    source = bench.build(None)
    assert source.name == "av-digits"
    assert [d.name for d in source.domains] == ["vision", "audio"]


def test_folder_benchmark(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from clfusion_benchmarks import folder

    _fake_registry(monkeypatch)
    [bench] = folder.clfusion_benchmarks()
    assert isinstance(bench, Benchmark)
    assert bench.name == "folder" and bench.needs_data is True
    assert "--data" in error_of(bench.build, None)
    path = tmp_path / "f.npz"
    np.savez(path, X=np.ones((4, 3)), y=np.array([0, 0, 1, 1]))
    assert bench.build(path).classes == ["0", "1"]


def test_vendored_png_matches_source() -> None:
    """The vendored images are the MNIST pixels unchanged (file name = row in the csv), checked
    on the csv rows kept under tests/data (two per digit)."""
    folder = Path(str(files("clfusion_benchmarks") / "data" / "av_digits"))
    rows = mnist_csv_rows()
    assert len(rows) == 20 and sorted({int(r[-1]) for r in rows.values()}) == list(range(10))
    for index, row in rows.items():
        image = cv2.imread(str(folder / "vision" / f"{row[-1]}_{index}.png"), cv2.IMREAD_UNCHANGED)
        assert image.dtype == np.uint8 and image.shape == (28, 28)
        np.testing.assert_array_equal(image, row[:784].reshape(28, 28))


def test_manifest_row_with_too_many_cells(real_folder: Path, tmp_path: Path) -> None:
    folder = copy_folder(real_folder, tmp_path / "d", real_rows())
    lines = (folder / "manifest.csv").read_text().splitlines()
    lines[3] += ",extra"
    (folder / "manifest.csv").write_text("\n".join(lines) + "\n")
    message = error_of(load_manifest, folder, MODALITIES)
    assert f"{folder / 'manifest.csv'} row 4:" in message and "7 cells" in message
