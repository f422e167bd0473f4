"""Crafted bundles (issue 24): JSON nested too deep or too large, symlinks and special files
inside the folder, model.json that contradicts itself or the strategy's state, and a state
missing an array the strategy needs. Each is refused in one ``DataError`` line, exit 1 from
``clfusion predict``, never a traceback."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from smallbundle import small_bundle

from clfusion.cli.main import main
from clfusion.core.bundle import MANIFEST, MAX_JSON_DEPTH, json_depth, sha256
from clfusion.core.errors import DataError
from clfusion.model.model import Model


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> tuple[Path, Path]:
    """A small exfecam model (exact mode, three classes, two feature domains) and its data."""
    return small_bundle(tmp_path_factory.mktemp("checks"))


def _copy(saved, tmp_path: Path) -> Path:
    return Path(shutil.copytree(saved[0], tmp_path / "m", symlinks=True))


def _reseal(folder: Path) -> None:
    """Recompute every listed file's checksum, so a crafted file reaches the parsers."""
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest["files"] = {name: sha256(folder / name) for name in manifest["files"]}
    (folder / MANIFEST).write_text(json.dumps(manifest))


def _edit_description(folder: Path, **changes) -> None:
    info = json.loads((folder / "model.json").read_text())
    info.update(changes)
    (folder / "model.json").write_text(json.dumps(info))
    _reseal(folder)


def _refused(folder: Path, data: Path, capsys, expected: str) -> None:
    """Model.load: one DataError line holding ``expected``; predict: exit 1, one line."""
    with pytest.raises(DataError) as err:
        Model.load(folder)
    assert expected in str(err.value) and "\n" not in str(err.value), str(err.value)
    capsys.readouterr()
    assert main(["predict", "--model", str(folder), "--data", str(data)]) == 1
    out = capsys.readouterr().err.strip()
    assert expected in out and "\n" not in out and "Traceback" not in out, out


def test_json_depth_counts_brackets_outside_strings():
    assert json_depth(b'{"a": [1, {"b": "[[[[{{"}]}') == 3
    assert json_depth(b'"\\"[[["') == 0
    assert json_depth(b"") == 0
    assert json_depth(b"[" * 200_000) == 200_000


@pytest.mark.parametrize("name", ["model.json", MANIFEST])
def test_json_nested_200000_deep_is_one_line(saved, tmp_path, capsys, name):
    folder = _copy(saved, tmp_path)
    deep = "[" * 200_000 + "]" * 200_000
    if name == MANIFEST:
        (folder / MANIFEST).write_text(deep)
    else:
        (folder / name).write_text(deep)
        _reseal(folder)
    _refused(folder, saved[1], capsys, f"JSON nested deeper than {MAX_JSON_DEPTH} levels")


def test_json_over_the_size_bound_is_one_line(saved, tmp_path, capsys, monkeypatch):
    from clfusion.core import bundle

    folder = _copy(saved, tmp_path)
    monkeypatch.setattr(bundle, "MAX_JSON_BYTES", 100)  # a real model.json is larger
    _refused(folder, saved[1], capsys, "bytes, over the 100 a model's JSON may have")


def test_a_symlinked_file_inside_is_refused(saved, tmp_path, capsys):
    folder = _copy(saved, tmp_path)
    outside = tmp_path / "outside.safetensors"
    shutil.copy(folder / "strategy.safetensors", outside)
    (folder / "strategy.safetensors").unlink()
    (folder / "strategy.safetensors").symlink_to(outside)
    _refused(folder, saved[1], capsys, f"{folder / 'strategy.safetensors'}: a symlink inside")


def test_a_symlinked_folder_inside_is_refused(saved, tmp_path, capsys):
    folder = _copy(saved, tmp_path)
    (folder / "domains").mkdir(exist_ok=True)
    outside = Path(shutil.move(folder / "domains", tmp_path / "elsewhere"))
    (folder / "domains").symlink_to(outside, target_is_directory=True)
    _refused(folder, saved[1], capsys, f"{folder / 'domains'}: a symlink inside")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_inside_is_refused(saved, tmp_path, capsys):
    folder = _copy(saved, tmp_path)
    os.mkfifo(folder / "pipe")
    _refused(folder, saved[1], capsys, f"{folder / 'pipe'}: not a regular file inside")


def test_duplicate_class_names_are_refused(saved, tmp_path, capsys):
    folder = _copy(saved, tmp_path)
    _edit_description(folder, classes=["0", "1", "1"])
    _refused(folder, saved[1], capsys, "class names must be unique, ['1'] appear twice")


def test_a_class_name_not_a_string_is_refused(saved, tmp_path, capsys):
    folder = _copy(saved, tmp_path)
    _edit_description(folder, classes=["0", 1, "2"])
    _refused(folder, saved[1], capsys, "every class name must be a string")


@pytest.mark.parametrize("protocol", [{"a": 1}, "sideways", 3])
def test_a_pretrain_protocol_not_a_known_name_is_refused(saved, tmp_path, capsys, protocol):
    folder = _copy(saved, tmp_path)
    _edit_description(folder, pretrain_protocol=protocol)
    _refused(folder, saved[1], capsys, "'pretrain_protocol' must be one of disjoint, shared")


def test_fewer_classes_than_the_strategy_learned_are_refused(saved, tmp_path, capsys):
    folder = _copy(saved, tmp_path)
    _edit_description(folder, classes=["0", "1"])
    _refused(folder, saved[1], capsys, "learned class index 2, but model.json names 2 classes")


def _strategy_header(folder: Path) -> tuple[int, dict]:
    raw = (folder / "strategy.safetensors").read_bytes()
    size = int.from_bytes(raw[:8], "little")
    return size, json.loads(raw[8 : 8 + size])


def _rename_key(folder: Path, old: str, new: str) -> None:
    """Rename one array in strategy.safetensors' header, in place (the same length), as a
    flipped byte there does, then reseal."""
    file = folder / "strategy.safetensors"
    raw = bytearray(file.read_bytes())
    size = int.from_bytes(raw[:8], "little")
    header = raw[8 : 8 + size].decode()
    assert len(old) == len(new) and f'"{old}"' in header
    raw[8 : 8 + size] = header.replace(f'"{old}"', f'"{new}"').encode()
    file.write_bytes(bytes(raw))
    _reseal(folder)


def test_a_class_with_a_mean_but_no_moments_is_one_line(saved, tmp_path, capsys):
    """The long fuzz run's ``target=2, ops=[('flip', 544, 0)], reseal=True``: one flipped bit
    in strategy.safetensors' header renamed a class's ``n`` so the class kept its mean and
    lost its moments; the scorer then held a class without an inverse and ``_stack`` raised
    ``TypeError``. The equivalent here: the first ``n|<class>`` key of a domain renamed."""
    folder = _copy(saved, tmp_path)
    _, header = _strategy_header(folder)
    key = next(k for k in sorted(header) if k.rsplit("|", 2)[-2:][0] == "n")
    prefix, cls = key.rsplit("|", 2)[0], key.rsplit("|", 1)[1]
    _rename_key(folder, key, f"{prefix}|o|{cls}")  # 'n' ^ 1 == 'o': one bit flipped
    _refused(folder, saved[1], capsys, "some classes lack their inverse covariance")


def test_the_fuzz_example_itself_is_one_line(saved, tmp_path):
    """The example as the fuzz test applies it to this build's bundle: a result or a one-line
    clfusion error, whatever the byte at 544 is here."""
    folder = _copy(saved, tmp_path)
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    victim = files[2 % len(files)]
    raw = bytearray(victim.read_bytes())
    raw[544 % len(raw)] ^= 1  # test_fuzz.mutate's ('flip', 544, 0)
    victim.write_bytes(bytes(raw))
    _reseal(folder)
    try:
        model = Model.load(folder)
    except DataError as exc:
        assert "\n" not in str(exc)
        return
    for name, part in model.domains.items():
        model.classify(name, [np.zeros(part.input_shape[0], np.float32)])


def test_an_infinite_input_size_is_one_line(saved, tmp_path, capsys):
    """The long fuzz run's ``target=1, swap=(483, inf), reseal=True``: ``int(inf)`` raised
    ``OverflowError`` past the domain entry's checks."""
    folder = _copy(saved, tmp_path)
    info = json.loads((folder / "model.json").read_text())
    info["domains"][0]["input_shape"] = [float("inf")]
    (folder / "model.json").write_text(json.dumps(info))  # Infinity: JSON Python reads back
    _reseal(folder)
    _refused(folder, saved[1], capsys, "a domain entry is incomplete")


def _deep(folder: Path, name: str, depth: int) -> None:
    (folder / name).write_text("[" * depth + "]" * depth)


def _link(folder: Path, name: str, depth: int) -> None:
    target = folder / name
    moved = Path(shutil.move(target, folder.parent / f"away-{depth}"))
    target.symlink_to(moved)


def _described(key: str):
    def craft(folder: Path, value, depth: int) -> None:
        info = json.loads((folder / "model.json").read_text())
        info[key] = value(info.get(key), depth)
        (folder / "model.json").write_text(json.dumps(info))

    return craft


CRAFTS = {
    "deep": lambda f, d: _deep(f, "model.json", MAX_JSON_DEPTH + 1 + d),
    "deep manifest": lambda f, d: _deep(f, MANIFEST, MAX_JSON_DEPTH + 1 + d),
    "linked file": lambda f, d: _link(f, "strategy.safetensors", d),
    "linked json": lambda f, d: _link(f, "unknown.safetensors", d),
    "fifo": lambda f, d: os.mkfifo(f / f"p{d}"),
    "twice": lambda f, d: _described("classes")(f, lambda c, k: c + c[: 1 + k % 3], d),
    "shorter": lambda f, d: _described("classes")(f, lambda c, k: c[: k % len(c)], d),
    "protocol": lambda f, d: _described("pretrain_protocol")(f, lambda _, k: [{}, k][k % 2], d),
}


@settings(
    max_examples=24, deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)  # fmt: skip
@given(craft=st.sampled_from(sorted(CRAFTS)), depth=st.integers(0, 5_000))
def test_crafted_bundles_are_one_line_and_exit_1(saved, tmp_path, capsys, craft, depth):
    """Whatever the crafted fault, ``clfusion predict`` prints one line and exits 1."""
    folder = tmp_path / f"c{depth}-{craft.replace(' ', '_')}"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(saved[0], folder)
    CRAFTS[craft](folder, depth)
    if craft != "deep manifest":
        _reseal(folder)
    capsys.readouterr()
    assert main(["predict", "--model", str(folder), "--data", str(saved[1])]) == 1
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err, err
    shutil.rmtree(folder, ignore_errors=True)
