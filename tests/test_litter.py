"""Temporary files and folders a killed writer leaves (``.NAME.<pid>.<hex>``, issue 24 item 8)
are removed by the next writer beside them once their process is gone; a live one's are kept,
and a successful write or checkpoint swap leaves nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from clfusion.core.bundle import BundleWriter
from clfusion.core.files import atomic_write, sweep_litter


def _dead_pid() -> int:
    """The pid of a process that has finished (and been reaped)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _litter(folder: Path, name: str, pid: int) -> tuple[Path, Path]:
    """A leftover temporary folder (a bundle swap's) and file (an atomic write's)."""
    tree = folder / f".{name}.{pid}.0123abcd"
    (tree / "domains").mkdir(parents=True)
    (tree / "domains" / "x.safetensors").write_bytes(b"0" * 100)
    file = folder / f".{name}.{pid}.89abcdef.tmp"
    file.write_bytes(b"half")
    return tree, file


def _bundle(path: Path) -> Path:
    writer = BundleWriter(path)
    writer.json("model.json", {"classes": ["a"]})
    writer.arrays("w.safetensors", {"w": np.zeros(3)})
    return writer.commit()


def test_a_dead_writers_litter_goes_with_the_next_bundle_write(tmp_path):
    tree, file = _litter(tmp_path, "m", _dead_pid())
    other = tmp_path / ".other.1.0123abcd"  # another name's: not this writer's to remove
    other.mkdir()
    _bundle(tmp_path / "m")
    assert not tree.exists() and not file.exists() and other.exists()


def test_a_live_writers_temporary_files_are_kept(tmp_path):
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        tree, file = _litter(tmp_path, "m", live.pid)
        assert sweep_litter(tmp_path / "m") == []
        assert tree.exists() and file.exists()
    finally:
        live.kill()
        live.wait()


def test_atomic_write_sweeps_and_leaves_nothing(tmp_path):
    _litter(tmp_path, "r.json", _dead_pid())
    atomic_write(tmp_path / "r.json", "{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_a_checkpoint_swap_and_removal_leave_nothing(tmp_path):
    from clfusion.experiment.resume import Checkpoint

    _litter(tmp_path, ".checkpoint", _dead_pid())  # a killed run's, before the resume
    checkpoint = Checkpoint(tmp_path / ".checkpoint", {"seed": 0})
    checkpoint.save({"done": 1}, {"a": np.zeros(2)})
    checkpoint.save({"done": 2}, {"a": np.ones(2)})  # the atomic exchange over the old one
    assert sorted(p.name for p in tmp_path.iterdir()) == [".checkpoint"]
    checkpoint.remove()
    assert list(tmp_path.iterdir()) == []
