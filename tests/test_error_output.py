"""An error raised while a progress bar is drawn is printed on a line of its own: the command
closes its open bars first (``clfusion.cli.main._close_bars``). Run as a user runs it, in a
subprocess whose stderr is a pipe, with the bars on (no ``--quiet``)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
from realdata import mnist_folder


def _folder_with_a_broken_image(root: Path, broken_row: int) -> Path:
    """Real MNIST images in one domain, the image of data row ``broken_row`` (0-based) not a
    PNG: decoding fails part-way through the domain's loading bar."""
    mnist_folder(root, 4, range(3))
    with open(root / "manifest.csv", newline="") as fh:
        name = list(csv.DictReader(fh))[broken_row]["path"]
    (root / name).write_bytes(b"not a png at all")
    return root


@pytest.mark.slow  # a fresh interpreter imports torch and every plugin (several seconds)
def test_a_data_error_is_not_glued_to_the_progress_bar(tmp_path):
    data = _folder_with_a_broken_image(tmp_path / "data", broken_row=7)
    env = {**os.environ, "CLFUSION_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "clfusion", "bench", "--strategy", "fecam", "--data", str(data)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert done.returncode == 1, done.stderr
    # stderr is a pipe: no bar redrawn with carriage returns, one line per finished stage
    assert "\r" not in done.stderr
    lines = done.stderr.split("\n")
    errors = [line for line in lines if "clfusion: error:" in line]
    assert len(errors) == 1, done.stderr
    # the error starts its line: no bar text (nor a carriage return erasing one) before it
    assert errors[0].startswith("clfusion: error: "), repr(errors[0])
    assert "row 9" in errors[0] and "manifest.csv" in errors[0]
    assert "Traceback" not in done.stderr
