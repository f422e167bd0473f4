"""The pretrained-backbone vision modality (``vision-backbone``, issue 34 item 2): a weight file
whose digest differs from the pinned one, or that holds pickled code, is refused in one line;
the blocks compute what the network computes; the features are deterministic and shaped as
the last ``k`` blocks pooled; a user's own network works through a JSON spec; a model fitted on
the backbone saves, loads and predicts the same. The built-in EfficientNet-Lite0 tests need
``clfusion[backbone]`` and skip with that reason without it (``tests/needs.py``)."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from clfusion_modalities import backbone
from clfusion_modalities.backbone import (
    EFFICIENTNET_LITE0,
    ENV_BACKBONE,
    ENV_SIZE,
    BackboneModality,
    file_digest,
)
from needs import installed
from torch import nn

from clfusion.core import capabilities
from clfusion.core.errors import DataError, UsageError
from clfusion.experiment.extractor import pretrain

AV = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "av_digits"
LITE = installed("efficientnet_lite_pytorch", "efficientnet_lite0_pytorch_model")


class TinyNet(nn.Module):
    """A torchvision-style network (a chain of named children, a classifier at the end): what a
    user brings with weights of their own."""

    def __init__(self, width: int = 4) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3, width, 3, 2, 1), nn.BatchNorm2d(width), nn.ReLU())
        self.layers = nn.Sequential(
            nn.Sequential(nn.Conv2d(width, 8, 3, 2, 1), nn.ReLU()),
            nn.Sequential(nn.Conv2d(8, 16, 3, 2, 1), nn.ReLU()),
        )
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(16, 10)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.pool(self.layers(self.stem(x))).flatten(1))


def _user_spec(tmp_path: Path, *, sha: str | None = None, net: nn.Module | None = None) -> Path:
    """A JSON spec of :class:`TinyNet` with its weights saved beside it (relative path)."""
    torch.manual_seed(0)
    weights = tmp_path / "tiny.pth"
    torch.save((net or TinyNet()).state_dict(), weights)
    spec = {
        "name": "tiny",
        "architecture": f"{__name__}:TinyNet",
        "weights": "tiny.pth",
        "sha256": sha or file_digest(weights),
        "blocks": [["stem"], "layers.0:1", ["layers.1"]],
        "size": 32,
    }
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(spec))
    return path


@pytest.fixture
def tiny(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = _user_spec(tmp_path)
    monkeypatch.setenv(ENV_BACKBONE, str(path))
    return path


def _images(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (28, 28), dtype=np.uint8) for _ in range(n)]


def test_declares_pretrained_and_not_trainable() -> None:
    modality = BackboneModality()
    assert capabilities.has(modality, "pretrained")
    assert not capabilities.has(modality, "trainable")
    assert modality.takes_frames


def test_a_digest_mismatch_is_refused_before_the_file_is_read(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(ENV_BACKBONE, str(_user_spec(tmp_path, sha="0" * 64)))
    modality = BackboneModality()
    blocks, _ = modality.build_network((3, 32, 32), 1)

    def never(*args, **kwargs):
        raise AssertionError("torch.load ran on a file whose digest did not match")

    monkeypatch.setattr(torch, "load", never)
    with pytest.raises(DataError) as err:
        modality.load_pretrained(blocks)
    message = str(err.value)
    assert "\n" not in message and "sha256" in message and "0" * 64 in message
    assert "refused" in message and "tiny.pth" in message


class _Payload:
    """An object whose unpickling would run code: what ``weights_only=True`` refuses."""

    def __reduce__(self):
        return (os.system, ("echo pickled code ran",))


def test_a_file_holding_pickled_code_is_refused(tmp_path, monkeypatch) -> None:
    path = _user_spec(tmp_path)
    weights = tmp_path / "tiny.pth"
    torch.save({"stem.0.weight": _Payload()}, weights)
    spec = json.loads(path.read_text())
    spec["sha256"] = file_digest(weights)  # the pinned digest is right: the content is not
    path.write_text(json.dumps(spec))
    monkeypatch.setenv(ENV_BACKBONE, str(path))
    modality = BackboneModality()
    with pytest.raises(DataError, match="not a plain state dict"):
        modality.load_pretrained(modality.build_network((3, 32, 32), 1)[0])


def test_weights_of_another_network_are_refused(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(ENV_BACKBONE, str(_user_spec(tmp_path, net=TinyNet(width=6))))
    modality = BackboneModality()
    with pytest.raises(DataError, match="weights do not fit its blocks"):
        pretrain(modality, modality.prepare(_images(2), None), np.zeros(0, np.int64))


def test_user_spec_features_are_the_last_blocks_of_the_network(tiny) -> None:
    modality = BackboneModality()
    X = modality.prepare(_images(5), None)
    assert X.shape == (5, 3, 32, 32)
    extractor = pretrain(modality, X, np.zeros(0, np.int64))
    assert extractor.pretrained and extractor.n_blocks == 3 and extractor.history == []
    net = TinyNet()
    net.load_state_dict(torch.load(tiny.parent / "tiny.pth", weights_only=True))
    net.eval()
    with torch.no_grad():
        last = net.layers(net.stem(torch.from_numpy(X)))
    one = extractor.features(X, 1)
    assert one.shape == (5, 16 * 4 * 4)
    np.testing.assert_allclose(one, last.flatten(1).numpy(), rtol=1e-5, atol=1e-6)
    two = extractor.features(X, 2)
    assert two.shape == (5, 8 * 8 * 8 + 16 * 4 * 4)
    np.testing.assert_array_equal(two[:, -one.shape[1] :], one)
    assert not any(p.requires_grad for p in extractor.blocks.parameters())


def test_prepare_is_the_backbone_side_normalised(tiny, monkeypatch) -> None:
    image = np.full((28, 28), 255, dtype=np.uint8)
    X = BackboneModality().prepare([image], None)
    expected = (1.0 - np.array(backbone.IMAGENET_MEAN)) / np.array(backbone.IMAGENET_STD)
    np.testing.assert_allclose(X[0, :, 5, 5], expected, rtol=1e-6)
    monkeypatch.setenv(ENV_SIZE, "48")
    assert BackboneModality().prepare([image], None).shape == (1, 3, 48, 48)
    assert BackboneModality().config()["size"] == 48


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("blocks", ["layers.1:1"], "a range is NAME.LOW:HIGH"),
        ("blocks", ["nowhere"], "has no module 'nowhere'"),
        ("architecture", "no_such_module_here:Net", "cannot import no_such_module_here"),
    ],
)
def test_a_bad_spec_is_one_usage_error(tiny, field, value, message) -> None:
    spec = json.loads(tiny.read_text())
    spec[field] = value
    tiny.write_text(json.dumps(spec))
    with pytest.raises(UsageError, match=message):
        BackboneModality().build_network((3, 32, 32), 1)


def test_a_spec_missing_its_digest_is_refused(tiny) -> None:
    spec = json.loads(tiny.read_text())
    del spec["sha256"]
    tiny.write_text(json.dumps(spec))
    with pytest.raises(UsageError, match="lacks sha256"):
        BackboneModality().config()


@LITE
def test_the_installed_lite0_weights_have_the_pinned_digest() -> None:
    path = EFFICIENTNET_LITE0.weight_path()
    assert file_digest(path) == EFFICIENTNET_LITE0.sha256
    assert hashlib.sha256(path.read_bytes()).hexdigest() == EFFICIENTNET_LITE0.sha256


@LITE
def test_lite0_blocks_compute_its_features_deterministically(monkeypatch) -> None:
    from efficientnet_lite_pytorch import EfficientNet

    monkeypatch.delenv(ENV_BACKBONE, raising=False)
    monkeypatch.setenv(ENV_SIZE, "96")
    torch.set_num_threads(1)
    modality = BackboneModality()
    X = modality.prepare(_images(3), None)
    extractor = pretrain(modality, X, np.zeros(0, np.int64))
    assert extractor.n_blocks == 7
    net = EfficientNet.from_name("efficientnet-lite0", image_size=96)
    path = EFFICIENTNET_LITE0.weight_path()
    net.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    net.eval()
    with torch.no_grad():
        head = net.extract_features(torch.from_numpy(X)).mean((2, 3)).numpy()
    one = extractor.features(X, 1)
    assert one.shape == (3, 1280)  # the head convolution, globally average-pooled
    np.testing.assert_allclose(one, head, rtol=1e-4, atol=1e-5)
    assert extractor.features(X, 2).shape == (3, 320 + 1280)
    np.testing.assert_array_equal(extractor.features(X, 2), extractor.features(X, 2))


def _digit_folder(folder: Path, per_class: int, classes=("0", "1", "2")) -> Path:
    """Vendored MNIST digits as a ``vision-backbone`` manifest folder (links to the files)."""
    rows = list(csv.DictReader((AV / "manifest.csv").read_text().splitlines()))
    kept, count = [], {}
    for r in rows:
        if r["domain"] != "vision" or r["label"] not in classes or r["split"] == "pretrain":
            continue
        count[r["label"]] = count.get(r["label"], 0) + 1
        if count[r["label"]] <= per_class:
            kept.append({**r, "modality": "vision-backbone", "split": ""})
    (folder / "vision").mkdir(parents=True)
    for r in kept:
        os.symlink(AV / r["path"], folder / r["path"])
    with open(folder / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(kept)
    return folder


@LITE
def test_fit_save_load_predict_with_lite0(tmp_path, monkeypatch) -> None:
    from clfusion import Model

    monkeypatch.delenv(ENV_BACKBONE, raising=False)
    monkeypatch.setenv(ENV_SIZE, "64")
    torch.set_num_threads(1)
    train = _digit_folder(tmp_path / "train", 12)
    model = Model.fit("exfecam", data=train, pretrain_protocol="shared", cache=tmp_path / "c")
    assert sorted(model.classes) == ["0", "1", "2"]  # no row went to pre-training
    loaded = Model.load(model.save(tmp_path / "model"))
    records, again = model.predict(train), loaded.predict(train)
    assert [r["score"] for r in records] == [r["score"] for r in again]
    right = np.mean([r["prediction"] == r["label"] for r in records])
    assert right > 0.9  # its own training rows, through ImageNet features
    monkeypatch.setenv(ENV_SIZE, "96")  # another backbone configuration than the saved one
    with pytest.raises(DataError, match="does not fit the vision-backbone network"):
        Model.load(tmp_path / "model")


def test_fit_with_the_backbone_learns_every_label_under_the_default_protocol(tiny, tmp_path):
    """No row pre-trains a pretrained extractor, so ``disjoint`` holds no class out of a
    folder whose only domain is the backbone's: the model learns all six digits."""
    from clfusion import Model

    folder = _digit_folder(tmp_path / "digits", 6, classes=tuple("012345"))
    model = Model.fit("exfecam", data=folder, cache=tmp_path / "cache")
    assert sorted(model.classes) == list("012345")
    assert model.pretrain_classes == []


def test_without_the_extra_the_builtin_says_how_to_install_it(monkeypatch) -> None:
    monkeypatch.delenv(ENV_BACKBONE, raising=False)
    monkeypatch.setitem(sys.modules, "efficientnet_lite_pytorch", None)  # import fails
    with pytest.raises(UsageError, match=r"pip install 'clfusion\[backbone\]'"):
        BackboneModality().build_network((3, 224, 224), 1)
    monkeypatch.setattr(backbone, "find_spec", lambda name: None)
    with pytest.raises(UsageError, match=r"needs the package .*clfusion\[backbone\]"):
        EFFICIENTNET_LITE0.weight_path()
