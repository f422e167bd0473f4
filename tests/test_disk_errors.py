"""Every OSError a command meets (disk full, read-only, permission denied, a missing folder) is
one line naming the path and what to do, exit 1, with nothing already saved harmed; a cache
that cannot be written warns once and the run goes on uncached (issue 24).

The real-filesystem tests mount a small tmpfs (full: ENOSPC) and remount it read-only
(EROFS): they need root, which CI has; chmod would not do, since root ignores permissions.
The unit tests inject the errors in process and run anywhere."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from featurefolder import clfusion, env, feature_folder

from clfusion.cli.main import main, os_error_line
from clfusion.core.files import atomic_write, run_writer


def _one_line(done: subprocess.CompletedProcess) -> str:
    """The one error line a failed command printed last (a bench's notes may come before)."""
    lines = done.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("clfusion: error:")]
    assert "Traceback" not in done.stderr and errors == lines[-1:], done.stderr
    assert done.returncode == 1, done.stderr
    return lines[-1]


# -- in process -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "code, advice",
    [(errno.ENOSPC, "free some space"), (errno.EROFS, "write elsewhere"),
     (errno.EACCES, "check the permissions"), (errno.ENOENT, "check the path")],
)  # fmt: skip
def test_an_os_error_is_one_line_with_the_path_and_what_to_do(code, advice):
    line = os_error_line(OSError(code, os.strerror(code), "runs/a\nb/results.json"))
    assert line.startswith(f"runs/a\\nb/results.json: {os.strerror(code)}; ")
    assert advice in line and "\n" not in line


def test_a_failed_cleanup_never_hides_the_error(tmp_path, monkeypatch):
    """``predict --out`` on a read-only folder: the temporary file's removal fails too, and
    the error raised is still the write's, naming the file asked for."""

    def full(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))

    def read_only(self, missing_ok=False):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))

    (tmp_path / "p.csv").write_text("what was saved\n")
    monkeypatch.setattr(Path, "write_bytes", full)
    monkeypatch.setattr(Path, "unlink", read_only)
    with pytest.raises(OSError) as raised:
        atomic_write(tmp_path / "p.csv", "new\n")
    assert raised.value.errno == errno.ENOSPC and raised.value.filename == str(tmp_path / "p.csv")
    monkeypatch.undo()
    assert (tmp_path / "p.csv").read_text() == "what was saved\n"


def test_a_writers_own_disk_error_becomes_an_oserror(tmp_path):
    def safetensors_like(path):
        raise RuntimeError(
            'Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "No '
            'space left on device" })'
        )

    with pytest.raises(OSError) as raised:
        run_writer(safetensors_like, tmp_path / "x.tmp", tmp_path / "model.safetensors")
    assert raised.value.errno == errno.ENOSPC

    def safetensors_now(path):  # the installed safetensors' wording
        raise RuntimeError(
            "Error while serializing: I/O error: Read-only file system (os error 30)"
        )

    with pytest.raises(OSError) as raised:
        run_writer(safetensors_now, tmp_path / "x.tmp", tmp_path / "model.safetensors")
    assert raised.value.errno == errno.EROFS
    assert raised.value.filename == str(tmp_path / "model.safetensors")
    with pytest.raises(ValueError):  # any other error stays what it is
        run_writer(lambda p: (_ for _ in ()).throw(ValueError("bug")), tmp_path / "y", None)


def test_the_cli_turns_an_os_error_into_one_line(tmp_path, capsys, monkeypatch):
    from clfusion.report import writer

    def denied(root, out=None):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(tmp_path / "r"))

    monkeypatch.setattr(writer, "write_report", denied)
    assert main(["report", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"clfusion: error: {tmp_path / 'r'}: Permission denied; check the")
    assert len(err.strip().splitlines()) == 1


def test_a_cache_that_cannot_be_written_warns_once_and_runs_uncached(tmp_path, capsys, monkeypatch):
    _cache_test(tmp_path / "cache", capsys, monkeypatch, patch_lock=True)


def _cache_test(cache: Path, capsys, monkeypatch, patch_lock: bool = False) -> None:
    import torch

    from clfusion.experiment import extractor

    torch.manual_seed(0)
    if patch_lock:

        def read_only(path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

        monkeypatch.setattr(extractor, "file_lock", read_only)
    monkeypatch.setattr(extractor, "_WARNED", set())
    modality = _tiny_modality()
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(24, 6)).astype(np.float32), np.arange(24) % 3
    first = extractor.pretrain(modality, X, y, progress=False, cache=cache)
    second = extractor.pretrain(modality, X, y, seed=1, progress=False, cache=cache)
    err = capsys.readouterr().err
    assert not first.from_cache and not second.from_cache
    assert err.count("warning: the extractor cache") == 1 and "running uncached" in err
    assert first.features(X, 1).shape[0] == 24


def _tiny_modality():
    """A trainable modality of one linear block: pre-trains in milliseconds."""
    from torch import nn

    from clfusion.core.modality import ModalityBase

    class Tiny(ModalityBase):
        name = "tiny"
        extensions = (".tiny",)
        epochs, batch_size = 1, 8

        def build_network(self, input_shape, n_classes):
            blocks = nn.ModuleList([nn.Sequential(nn.Linear(input_shape[0], 4), nn.ReLU())])
            return blocks, nn.Linear(4, n_classes)

    return Tiny()


# -- on a real file system: a small tmpfs, full or read-only ----------------------------------


@pytest.fixture
def small_fs(tmp_path):
    """An 8 MiB tmpfs at ``tmp_path/fs`` (unmounted afterwards)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI runs as root; chmod would not stop root)")
    if shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs the mount command (util-linux), not found")
    mount = tmp_path / "fs"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mount)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(mount: Path) -> None:
    """Fill the file system to the last byte."""
    try:
        with open(mount / "ballast", "wb") as fh:
            while True:
                fh.write(b"\0" * 4096)
                fh.flush()
    except OSError as exc:
        assert exc.errno == errno.ENOSPC


def _read_only(mount: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def features(digits_npz, tmp_path_factory) -> Path:
    return feature_folder(digits_npz, tmp_path_factory.mktemp("features"), per_class=3)


@pytest.fixture(scope="module")
def model(features, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m"
    done = clfusion(["fit", "--strategy", "exfecam", "--data", str(features), "--quiet",
                     "--out", str(out)], env(out.parent))  # fmt: skip
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.parametrize("kind", ["read-only", "full"])
def test_a_read_only_or_full_cache_on_a_real_file_system(small_fs, capsys, monkeypatch, kind):
    (small_fs / "cache").mkdir()
    _fill(small_fs) if kind == "full" else _read_only(small_fs)
    _cache_test(small_fs / "cache", capsys, monkeypatch)


@pytest.mark.slow
def test_predict_out_on_a_read_only_folder(model, features, small_fs):
    (small_fs / "p.csv").write_text("kept\n")
    _read_only(small_fs)
    argv = ["predict", "--model", str(model), "--data", str(features), "--out",
            str(small_fs / "p.csv")]  # fmt: skip
    line = _one_line(clfusion(argv, env(small_fs.parent)))
    assert line == (
        f"clfusion: error: {small_fs / 'p.csv'}: Read-only file system; write elsewhere or "
        "make the file system writable"
    )
    assert (small_fs / "p.csv").read_text() == "kept\n"


@pytest.mark.slow
def test_fit_bench_and_merge_on_a_full_disk(model, features, small_fs):
    environ = env(small_fs.parent)
    bench = ["bench", "--strategy", "fecam", "--data", str(features), "--seeds", "1",
             "--experiences", "2", "--quiet", "--out", str(small_fs / "run")]  # fmt: skip
    assert clfusion(bench, environ).returncode == 0
    before = _snapshot(small_fs / "run")
    _fill(small_fs)
    for argv in (
        ["fit", "--strategy", "fecam", "--data", str(features), "--quiet", "--out",
         str(small_fs / "m")],
        [*bench, "--force"],
        ["merge", str(model), str(model), "--out", str(small_fs / "merged")],
    ):  # fmt: skip
        line = _one_line(clfusion(argv, environ))
        assert f"{small_fs}/" in line and "No space left on device; free some space" in line, argv
    assert _snapshot(small_fs / "run") == before  # the old run untouched
    assert not (small_fs / "m").exists() and not (small_fs / "merged").exists()


@pytest.mark.slow
def test_learn_report_and_tune_on_a_read_only_folder(model, features, small_fs, digits_npz):
    environ = env(small_fs.parent)
    saved = shutil.copytree(model, small_fs / "m")
    run = small_fs / "run"
    bench = ["bench", "--strategy", "fecam", "--data", str(features), "--seeds", "1",
             "--experiences", "2", "--quiet", "--out", str(run)]  # fmt: skip
    assert clfusion(bench, environ).returncode == 0
    before = _snapshot(saved)
    _read_only(small_fs)
    for argv in (
        ["learn", "--model", str(saved), "--data", str(features), "--quiet"],
        ["report", str(run)],
        ["tune", "--strategy", "exfecam", "--data", str(features), "--param",
         "threshold=0.3:0.99", "--trials", "1", "--seeds", "1", "--quiet", "--out",
         str(small_fs / "tune")],
    ):  # fmt: skip
        line = _one_line(clfusion(argv, environ))
        assert f"{small_fs}/" in line and "Read-only file system; write elsewhere" in line, argv
    assert _snapshot(saved) == before
