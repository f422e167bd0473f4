"""Every file a bundle's manifest lists is checked against its SHA-256, whatever its kind: each
is edited in turn into a file that still parses (JSON into other valid JSON, safetensors into
other valid safetensors), and reading the bundle refuses it, naming the file.

(Truncated, flipped, missing and pickled files of a full av-digits model: test_model.py.)
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from clfusion.core.bundle import MANIFEST, BundleReader, BundleWriter
from clfusion.core.errors import DataError


def _edit_validly(file: Path) -> None:
    """Change a file's content so that it still parses as what it is."""
    if file.suffix == ".json":
        obj = json.loads(file.read_text())
        file.write_text(json.dumps({"edited": True, "was": obj}, indent=1))
        json.loads(file.read_text())  # still valid JSON
        return
    from safetensors import safe_open
    from safetensors.numpy import save_file

    with safe_open(str(file), framework="numpy") as fh:
        meta = fh.metadata()
        arrays = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
    name = sorted(arrays)[0]
    arrays[name] = arrays[name] + np.ones_like(arrays[name])
    save_file(arrays, str(file), metadata=meta)


def _listed(bundle: Path) -> list[str]:
    return sorted(json.loads((bundle / MANIFEST).read_text())["files"])


@pytest.fixture(scope="module")
def small_bundle(tmp_path_factory) -> Path:
    """A bundle of JSON and safetensors files, at the top and in a sub-folder."""
    writer = BundleWriter(tmp_path_factory.mktemp("bundle") / "b")
    writer.json("info.json", {"classes": ["a", "b"], "n": 3})
    writer.json("part/config.json", {"size": [2, 2]})
    writer.arrays("weights.safetensors", {"w": np.arange(6.0).reshape(2, 3)}, {"kind": "test"})
    writer.arrays("part/state.safetensors", {"n": np.array([4], dtype=np.int64)})
    return writer.commit()


@pytest.mark.parametrize(
    "name", ["info.json", "part/config.json", "weights.safetensors", "part/state.safetensors"]
)
def test_each_listed_file_edited_but_valid_is_refused(small_bundle, tmp_path, name):
    assert name in _listed(small_bundle)
    BundleReader(small_bundle)  # the intact bundle reads
    broken = Path(shutil.copytree(small_bundle, tmp_path / "b"))
    _edit_validly(broken / name)
    with pytest.raises(DataError, match="content does not match its SHA-256") as err:
        BundleReader(broken)
    assert str(broken / name) in str(err.value)


@pytest.fixture(scope="module")
def model_bundle(tmp_path_factory) -> Path:
    """A saved exfecam model over feature vectors (6 classes, two domains)."""
    from clfusion import Model

    root = tmp_path_factory.mktemp("model")
    rng = np.random.default_rng(0)
    n = 60
    np.savez(
        root / "f.npz",
        X=rng.random((n, 5)).astype(np.float32),
        y=np.repeat(np.arange(6), 10),
        domain=np.array(["a"] * 30 + ["b"] * 30),
        group=np.array([""] * n),
        split=np.array([""] * n),
    )
    return Model.fit("exfecam", data=root / "f.npz").save(root / "m")


def test_every_file_of_a_saved_model_edited_but_valid_is_refused(model_bundle, tmp_path):
    from clfusion import Model

    listed = _listed(model_bundle)
    assert any(n.endswith(".json") for n in listed)
    assert any(n.endswith(".safetensors") for n in listed)
    Model.load(model_bundle)
    for name in listed:
        broken = Path(shutil.copytree(model_bundle, tmp_path / name.replace("/", "_")))
        _edit_validly(broken / name)
        with pytest.raises(DataError, match="content does not match its SHA-256") as err:
            Model.load(broken)
        assert str(broken / name) in str(err.value)
