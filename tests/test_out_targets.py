"""``--out`` never replaces what is not a regular file (issue 35 item 0): as root, a rename over
``/dev/null`` had put a 58 kB regular file in place of the system's null device. A character
device or a FIFO is written into and stays what it was, ``-`` is standard output, a folder, a
socket or a block device is refused in one line, and nothing that is not a regular file (or a
folder clfusion made) is replaced or removed.

Every device node here is the test's own (``mknod`` in ``tmp_path``, major 1 minor 3: a null
device), never the real ``/dev/null``."""

from __future__ import annotations

import os
import socket
import stat
import threading
from pathlib import Path

import numpy as np
import pytest
from featurefolder import feature_folder
from safetensors.numpy import save_file

from clfusion.cli.main import main
from clfusion.core.errors import DataError
from clfusion.core.files import atomic_write, swap_folder, sweep_litter


def _null_node(path: Path) -> Path:
    """A character device of the test's own, as ``/dev/null`` is (needs root)."""
    if os.geteuid() != 0:
        pytest.skip("mknod of a character device needs root (CI runs as root)")
    os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    return path


def _is_char_device(path: Path) -> bool:
    return stat.S_ISCHR(os.lstat(path).st_mode)


def _read_fifo(path: Path, got: list[bytes]) -> threading.Thread:
    def reader() -> None:
        with open(path, "rb") as fh:
            got.append(fh.read())

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    return thread


def test_a_character_device_is_written_into_and_stays_a_device(tmp_path):
    node = _null_node(tmp_path / "null")
    atomic_write(node, "a,b\n1,2\n")
    atomic_write(node, lambda p: p.write_bytes(b"by a callback"))
    atomic_write(node, lambda p: save_file({"w": np.zeros(3)}, str(p)))  # as a model's state
    assert _is_char_device(node) and os.listdir(tmp_path) == ["null"]  # no temporary file


def test_a_link_to_a_device_writes_into_the_device(tmp_path):
    node = _null_node(tmp_path / "null")
    (tmp_path / "link").symlink_to(node)
    atomic_write(tmp_path / "link", "x\n")
    assert _is_char_device(node) and (tmp_path / "link").is_symlink()


def test_a_fifo_is_written_into_and_stays_a_fifo(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    thread = _read_fifo(fifo, got)
    atomic_write(fifo, "through the pipe\n")
    thread.join(10)
    assert got == [b"through the pipe\n"] and stat.S_ISFIFO(os.lstat(fifo).st_mode)
    thread = _read_fifo(fifo, got)
    atomic_write(fifo, lambda p: os.replace(_made(tmp_path / "made", b"moved"), p))  # a rename
    thread.join(10)
    assert got[1] == b"moved" and stat.S_ISFIFO(os.lstat(fifo).st_mode)


def _made(path: Path, raw: bytes) -> Path:
    path.write_bytes(raw)
    return path


def test_a_dash_is_standard_output(tmp_path, capfd, monkeypatch):
    monkeypatch.chdir(tmp_path)
    atomic_write("-", "to stdout\n")
    atomic_write(Path("-"), lambda p: p.write_bytes(b"bytes too\n"))
    assert capfd.readouterr().out == "to stdout\nbytes too\n"
    assert os.listdir(tmp_path) == []  # no file named "-"


def test_a_folder_a_socket_and_a_block_device_are_refused(tmp_path):
    (tmp_path / "folder").mkdir()
    with pytest.raises(IsADirectoryError, match="a folder, not a file"):
        atomic_write(tmp_path / "folder", "x")
    sock = socket.socket(socket.AF_UNIX)
    try:
        sock.bind(str(tmp_path / "sock"))
        with pytest.raises(OSError, match="a socket") as raised:
            atomic_write(tmp_path / "sock", "x")
        assert raised.value.filename == str(tmp_path / "sock")
        assert stat.S_ISSOCK(os.lstat(tmp_path / "sock").st_mode)
    finally:
        sock.close()
    if os.geteuid() == 0:
        os.mknod(tmp_path / "disk", stat.S_IFBLK | 0o600, os.makedev(7, 200))  # a loop device
        with pytest.raises(OSError, match="a block device"):
            atomic_write(tmp_path / "disk", "x")
        assert stat.S_ISBLK(os.lstat(tmp_path / "disk").st_mode)


def test_a_regular_file_is_still_replaced_atomically(tmp_path):
    atomic_write(tmp_path / "r.csv", "old\n")
    inode = os.stat(tmp_path / "r.csv").st_ino
    atomic_write(tmp_path / "r.csv", "new\n")
    assert (tmp_path / "r.csv").read_text() == "new\n"
    assert os.stat(tmp_path / "r.csv").st_ino != inode  # renamed over, not written into


def test_no_folder_swap_or_bundle_replaces_a_device(tmp_path):
    from clfusion.core.bundle import BundleWriter

    node = _null_node(tmp_path / "null")
    new = tmp_path / "new"
    new.mkdir()
    with pytest.raises(NotADirectoryError):
        swap_folder(new, node)
    with pytest.raises(DataError, match="not a folder"):
        BundleWriter(node)
    assert _is_char_device(node) and new.is_dir()


def test_litter_sweeping_removes_only_files_and_folders(tmp_path):
    """A device or a FIFO under a name that looks like a dead writer's litter stays."""
    node = _null_node(tmp_path / ".m.999999999.0123abcd")
    os.mkfifo(tmp_path / ".m.999999999.89abcdef.tmp")
    assert sweep_litter(tmp_path / "m") == []
    assert _is_char_device(node) and (tmp_path / ".m.999999999.89abcdef.tmp").exists()


# -- the commands -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fitted(digits_npz, tmp_path_factory) -> tuple[Path, Path]:
    features = feature_folder(digits_npz, tmp_path_factory.mktemp("features"), per_class=3)
    out = tmp_path_factory.mktemp("model") / "m"
    assert main(["fit", "--strategy", "fecam", "--data", str(features), "--quiet",
                 "--out", str(out)]) == 0  # fmt: skip
    return out, features


def test_predict_out_onto_a_device_leaves_the_device(fitted, tmp_path, capsys):
    model, features = fitted
    node = _null_node(tmp_path / "null")
    assert main(["predict", "--model", str(model), "--data", str(features), "--out",
                 str(node)]) == 0  # fmt: skip
    assert _is_char_device(node) and os.listdir(tmp_path) == ["null"]
    capsys.readouterr()
    assert main(["predict", "--model", str(model), "--data", str(features), "--out", "-"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("path,") and len(out.splitlines()) > 10


@pytest.mark.parametrize("command", ["fit", "learn", "merge"])
def test_a_model_out_onto_a_device_is_one_line_and_leaves_it(fitted, tmp_path, capsys, command):
    model, features = fitted
    node = _null_node(tmp_path / "null")
    argv = {
        "fit": ["fit", "--strategy", "fecam", "--data", str(features), "--force", "--out"],
        "learn": ["learn", "--model", str(model), "--data", str(features), "--out"],
        "merge": ["merge", str(model), str(model), "--out"],
    }[command]
    assert main([*argv, str(node), *(["--quiet"] if command != "merge" else [])]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"clfusion: error: --out {node} is not a folder; a model is written as a folder"
    assert _is_char_device(node) and os.listdir(tmp_path) == ["null"]


def test_predict_out_onto_a_folder_is_one_line(fitted, tmp_path, capsys):
    model, features = fitted
    assert main(["predict", "--model", str(model), "--data", str(features), "--out",
                 str(tmp_path)]) == 1  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err == f"clfusion: error: {tmp_path}: a folder, not a file; name a file, not a folder"
