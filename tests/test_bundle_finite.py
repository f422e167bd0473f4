"""Every float array of a bundle is finite (issue 35 item 2): one ``inf`` in a packed prototype
made every row of its domain one class with score ``nan`` at exit 0, a ``NaN`` mean hid its
class, and ``merge`` spread both into a fleet model. A damaged tensor is refused at load in
one line naming it; ``learn``, ``merge`` and ``save`` never write one."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file
from smallbundle import small_bundle

from clfusion.cli.main import main
from clfusion.core.bundle import MANIFEST, BundleReader, BundleWriter, sha256
from clfusion.core.errors import DataError
from clfusion.model.model import Model


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> tuple[Path, Path]:
    return small_bundle(tmp_path_factory.mktemp("finite"))


def _float_tensors(bundle: Path) -> list[tuple[str, str]]:
    """``(file, tensor)`` of every float array in the bundle."""
    found = []
    for name in json.loads((bundle / MANIFEST).read_text())["files"]:
        if name.endswith(".safetensors"):
            for key, a in load_file(str(bundle / name)).items():
                if a.dtype.kind == "f" and a.size:
                    found.append((name, key))
    return found


def _damaged(saved, folder: Path, file: str, key: str, value: float) -> Path:
    """A copy of the bundle with one value of ``file``'s ``key`` set to ``value``, resealed."""
    shutil.copytree(saved[0], folder)
    arrays = load_file(str(folder / file))
    arrays[key] = arrays[key].copy()
    arrays[key].reshape(-1)[arrays[key].size // 2] = value
    save_file(arrays, str(folder / file))
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest["files"] = {name: sha256(folder / name) for name in manifest["files"]}
    (folder / MANIFEST).write_text(json.dumps(manifest))
    return folder


def test_the_small_bundle_has_prototypes_and_calibration_to_damage(saved):
    tensors = _float_tensors(saved[0])
    files = {f for f, _ in tensors}
    assert {"strategy.safetensors", "unknown.safetensors"} <= files
    assert any("packed" in k or "factor" in k for _, k in tensors)
    assert any("|mean|" in k for _, k in tensors)


@pytest.mark.parametrize("value", [np.inf, -np.inf, np.nan])
def test_any_float_tensor_not_finite_is_refused_naming_it(saved, tmp_path, value):
    for i, (file, key) in enumerate(_float_tensors(saved[0])):
        folder = _damaged(saved, tmp_path / str(i), file, key, value)
        with pytest.raises(DataError) as raised:
            Model.load(folder)
        text = str(raised.value)
        assert text == f"{folder / file}: tensor {key!r} holds NaN or infinite values (damaged)"


def test_predict_on_a_damaged_prototype_is_one_line(saved, tmp_path, capsys):
    file, key = next(t for t in _float_tensors(saved[0]) if "packed" in t[1] or "factor" in t[1])
    folder = _damaged(saved, tmp_path / "m", file, key, np.inf)
    assert main(["predict", "--model", str(folder), "--data", str(saved[1])]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("clfusion: error: ") and "holds NaN or infinite" in err
    assert "\n" not in err


def test_an_old_bundles_infinite_cut_still_reads(tmp_path):
    """The old per-class ``cuts`` form stored ``+inf`` for a class with no cut: it meant that."""
    writer = BundleWriter(tmp_path / "m")
    writer.json("model.json", {})
    writer.arrays("u.safetensors", {"domain|0|a|cuts": np.array([1.0, np.inf])})
    writer.commit()
    assert np.isinf(BundleReader(tmp_path / "m").arrays("u.safetensors")[0]["domain|0|a|cuts"][1])


def test_save_never_writes_a_non_finite_state(saved, tmp_path, monkeypatch):
    out = Path(shutil.copytree(saved[0], tmp_path / "m"))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    model = Model.load(out)
    state = model.strategy.state_arrays()
    key = next(k for k, v in state.items() if v.dtype.kind == "f" and v.size)
    state[key] = np.full_like(state[key], np.nan)
    monkeypatch.setattr(model.strategy, "state_arrays", lambda: state)
    with pytest.raises(DataError, match=f"tensor {key!r} would hold NaN or infinite values"):
        model.save(out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]  # no temporary folder left


def test_learning_non_finite_features_is_refused_at_the_edge(saved):
    """Features a strategy would learn NaN from are refused before they reach its state."""
    model = Model.load(saved[0])
    X = np.ones((4, 5), dtype=np.float32)
    X[1, 2] = np.nan
    with pytest.raises(DataError):
        model.learn_features({"a": X}, "0", {"learn": "test"})
