"""``clfusion.core.bundle``: what is written, how it is swapped in, and every refusal's one line
(the gaps mutation testing found; tools/mutation.py). Digests from hashlib, sizes by hand."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

from clfusion.core import bundle
from clfusion.core import files as core_files
from clfusion.core.bundle import MANIFEST, BundleReader, BundleWriter
from clfusion.core.errors import DataError


def test_sha256_of_a_file_in_several_chunks(tmp_path):
    data = bytes(range(256)) * 9000  # 2.3 MB: three chunks of 1 MiB
    (tmp_path / "f").write_bytes(data)
    assert bundle.sha256(tmp_path / "f") == hashlib.sha256(data).hexdigest()
    (tmp_path / "e").write_bytes(b"")
    assert bundle.sha256(tmp_path / "e") == hashlib.sha256(b"").hexdigest()


def test_versions_names_what_wrote_the_bundle():
    import torch

    from clfusion import __version__

    assert bundle.versions() == {
        "clfusion": __version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
    }


def _write(path, **extra):
    w = BundleWriter(path)
    w.json("model.json", {"b": 1, "a": [1, 2]})
    w.json("sub/deeper/order.json", {"b": 1, "a": 2}, sort_keys=False)
    w.arrays("w.safetensors", {"x": np.arange(6.0).reshape(2, 3).T}, meta={"k": "v"})
    for name, text in extra.items():
        w._write(name, lambda p, text=text: p.write_text(text))
    return w


def test_a_written_bundle_reads_back_with_its_manifest(tmp_path):
    w = _write(tmp_path / "deep" / "er" / "m")
    assert w.tmp.parent == tmp_path / "deep" / "er" and w.tmp.name.startswith(f".m.{os.getpid()}.")
    assert len(w.tmp.name.rsplit(".", 1)[1]) == 8  # four random bytes, in hex
    assert w.files == ["model.json", "sub/deeper/order.json", "w.safetensors"]
    assert w.commit() == tmp_path / "deep" / "er" / "m"
    assert not w.tmp.exists()
    w.abort()  # after a commit (a caller's cleanup on a later error): nothing to remove
    path = tmp_path / "deep" / "er" / "m"
    assert (path / "model.json").read_text() == json.dumps({"a": [1, 2], "b": 1}, indent=1)
    assert (path / "sub/deeper/order.json").read_text() == '{\n "b": 1,\n "a": 2\n}'
    manifest = json.loads((path / MANIFEST).read_text())
    assert (path / MANIFEST).read_text() == json.dumps(manifest, indent=1, sort_keys=True)
    assert manifest["format"] == 1 and manifest["versions"] == bundle.versions()
    assert manifest["files"] == {
        n: hashlib.sha256((path / n).read_bytes()).hexdigest()
        for n in ("model.json", "sub/deeper/order.json", "w.safetensors")
    }
    r = BundleReader(path)
    assert r.json("model.json") == {"a": [1, 2], "b": 1}
    arrays, meta = r.arrays("w.safetensors")
    np.testing.assert_array_equal(arrays["x"], np.arange(6.0).reshape(2, 3).T)
    assert meta == {"k": "v"}
    assert r.has("model.json") and not r.has(MANIFEST) and not r.has(3)
    assert sorted(p.name for p in tmp_path.joinpath("deep", "er").iterdir()) == ["m"]


def test_an_array_bundle_without_metadata(tmp_path):
    w = BundleWriter(tmp_path / "m")
    w.arrays("a.safetensors", {"x": np.zeros(2)})
    w.commit()
    assert BundleReader(tmp_path / "m").arrays("a.safetensors")[1] == {}


def test_abort_leaves_nothing(tmp_path):
    w = _write(tmp_path / "m")
    w.abort()
    assert list(tmp_path.iterdir()) == []
    w.abort()  # twice: no error


@pytest.mark.parametrize("exchange", [True, False])
def test_a_new_bundle_replaces_the_old_whole(tmp_path, monkeypatch, exchange):
    if not exchange:  # a system without renameat2: the old folder is moved aside briefly
        monkeypatch.setattr(bundle, "exchange_paths", lambda a, b: False)
    _write(tmp_path / "m", **{"old.txt": "old"}).commit()
    w = _write(tmp_path / "m", **{"new.txt": "new"})
    w.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]  # no tmp, no old copy left
    assert (tmp_path / "m" / "new.txt").read_text() == "new"
    assert not (tmp_path / "m" / "old.txt").exists()
    assert BundleReader(tmp_path / "m").has("new.txt")


def test_exchange_swaps_two_folders_by_relative_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative paths: the AT_FDCWD directory descriptor matters
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "one").write_text("")
    (tmp_path / "b").mkdir()
    assert core_files.exchange_paths(core_files.Path("a"), bundle.Path("b")) is True
    assert [p.name for p in (tmp_path / "b").iterdir()] == ["one"]
    assert list((tmp_path / "a").iterdir()) == []
    assert core_files.exchange_paths(core_files.Path("a"), bundle.Path("missing")) is False


def test_exchange_without_a_c_library_says_unsupported(monkeypatch):
    def no_libc(*args, **kwargs):
        raise OSError("no C library here")

    monkeypatch.setattr(core_files.ctypes, "CDLL", no_libc)
    assert core_files.exchange_paths(core_files.Path("a"), bundle.Path("b")) is False


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_a_path_that_is_not_a_bundle_is_never_replaced(tmp_path, kind):
    """A file there is refused before anything is written; a folder that is not a model, at
    the commit."""
    target = tmp_path / "m"
    target.write_text("mine") if kind == "file" else target.mkdir()
    with pytest.raises(DataError) as info:
        _write(target).commit()
    if kind == "file":
        want = f"{target} exists and is not a folder; a model is not written there"
    else:
        want = f"{target} exists and is not a clfusion model folder; not replacing it"
    assert str(info.value) == want
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]  # the temporary folder is gone


def _bundle(tmp_path):
    _write(tmp_path / "m").commit()
    return tmp_path / "m"


def _reseal(path, **manifest):
    data = json.loads((path / MANIFEST).read_text())
    data.update(manifest)
    (path / MANIFEST).write_text(json.dumps(data))


def _refusal(path) -> str:
    with pytest.raises(DataError) as info:
        BundleReader(path)
    return str(info.value)


def test_reader_refusals_each_one_line_naming_the_file(tmp_path):
    assert _refusal(tmp_path / "none") == f"{tmp_path / 'none'}: no model folder here"
    path = _bundle(tmp_path)
    where = path / MANIFEST
    (path / "model.json").write_text('{"a": 2}')
    assert _refusal(path) == (
        f"{path / 'model.json'}: content does not match its SHA-256 in {MANIFEST} "
        "(truncated or changed)"
    )
    (path / "model.json").unlink()
    assert _refusal(path) == f"{path / 'model.json'}: missing from the model (listed in {MANIFEST})"
    _reseal(path, files={})
    BundleReader(path)  # nothing listed, nothing to check
    for files in (["x"], None):
        _reseal(path, files=files)
        assert _refusal(path) == f"{where}: not a clfusion model manifest"
    where.write_text("[1]")
    assert _refusal(path) == f"{where}: not a clfusion model manifest"
    where.write_bytes(b"\xff\xfe")
    assert _refusal(path).startswith(f"{where}: not valid JSON, truncated or damaged (")
    where.write_text('{"files": ')
    assert _refusal(path).startswith(f"{where}: not valid JSON, truncated or damaged (")
    where.unlink()
    assert _refusal(path) == f"{where}: missing (not a clfusion model folder?)"


@pytest.mark.parametrize("fmt", [2, 0, "1", None, 1.0])
def test_other_formats_are_refused_with_the_writers_version(tmp_path, fmt):
    path = _bundle(tmp_path)
    _reseal(path, format=fmt, versions={"clfusion": "9.9"})
    assert _refusal(path) == (
        f"{path / MANIFEST}: model format {fmt!r} (written by clfusion 9.9); this clfusion "
        "reads format 1 or older: upgrade clfusion"
    )
    _reseal(path, format=fmt, versions={})
    assert "(written by clfusion ?)" in _refusal(path)
    data = json.loads((path / MANIFEST).read_text())
    del data["versions"]
    (path / MANIFEST).write_text(json.dumps(data))
    assert "(written by clfusion ?)" in _refusal(path)


def test_file_names_leading_outside_and_pickles_are_refused(tmp_path):
    path = _bundle(tmp_path)
    for name in ("../m/model.json", str(path / "model.json")):
        _reseal(path, files={name: "0"})
        assert _refusal(path) == (f"{path / MANIFEST}: file name {name!r} leads outside the model")
    _reseal(path, files={"a..b.json": bundle.sha256(path / "model.json")})
    os.rename(path / "model.json", path / "a..b.json")
    BundleReader(path)  # two dots inside a name are not a parent folder
    for head in (b"\x80\x04\x95" + b"\x00" * 20, b"PK\x03\x04" + b"\x00" * 20):
        (path / "p.safetensors").write_bytes(head)
        (path / "p.json").write_bytes(head)
        digest = bundle.sha256(path / "p.safetensors")
        _reseal(path, files={"p.safetensors": digest})
        assert _refusal(path) == (
            f"{path / 'p.safetensors'}: a pickle or torch.save file; pickles are never loaded"
        )
        _reseal(path, files={"p.json": digest})
        BundleReader(path)  # only a .safetensors name promises safetensors
    # a safetensors file whose 8-byte length happens to start as a pickle does is not one
    fine = b"\x80" + b"\x00" * 7 + b"{}"
    (path / "p.safetensors").write_bytes(fine)
    _reseal(path, files={"p.safetensors": bundle.sha256(path / "p.safetensors")})
    BundleReader(path)


def test_reading_a_listed_file_checks_its_kind(tmp_path):
    path = _bundle(tmp_path)
    r = BundleReader(path)
    with pytest.raises(DataError) as info:
        r.json("other.json")
    assert str(info.value) == (
        f"{path / MANIFEST}: does not list other.json, which the model needs"
    )
    with pytest.raises(DataError, match="does not list 7, which"):
        r.arrays(7)
    with pytest.raises(DataError) as info:
        r.json("w.safetensors")
    assert str(info.value).startswith(f"{path / 'w.safetensors'}: not valid JSON (")
    with pytest.raises(DataError) as info:
        r.arrays("model.json")
    assert str(info.value).startswith(f"{path / 'model.json'}: not a safetensors file (")
    (path / "sub/deeper/order.json").write_bytes(b"\xff")  # a reader checks once, when it opens
    with pytest.raises(DataError, match="order.json: not valid JSON"):
        r.json("sub/deeper/order.json")
