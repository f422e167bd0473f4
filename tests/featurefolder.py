"""A manifest folder of ``.npy`` feature vectors (the ``features`` modality: nothing to
pre-train), made from ``digits.npz``: a real ``--data`` folder whose whole bench or fit takes a
second, for tests that kill, edit and resume real ``clfusion`` processes."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def feature_folder(npz: Path, folder: Path, per_class: int = 6) -> Path:
    """``folder/manifest.csv`` over ``per_class`` train and 3 test rows per class and domain
    of ``npz`` (each row one ``.npy`` of its domain's columns)."""
    with np.load(npz) as data:
        X, y, domain, split = data["X"], data["y"], data["domain"], data["split"]
    rows = []
    for name in dict.fromkeys(domain.tolist()):
        mine = np.flatnonzero(domain == name)
        cols = np.flatnonzero(np.abs(X[mine]).sum(0) > 0)
        for c in np.unique(y[mine]):
            for part, count in (("train", per_class), ("test", 3)):
                take = mine[(y[mine] == c) & (split[mine] == part)][:count]
                for i in take:
                    rel = f"{name}/{i}.npy"
                    (folder / name).mkdir(parents=True, exist_ok=True)
                    np.save(folder / rel, X[i, cols].astype(np.float32))
                    rows.append({"path": rel, "label": str(int(y[i])), "modality": "features",
                                 "split": part, "domain": name})  # fmt: skip
    with open(folder / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["path", "label", "modality", "split", "domain"])
        writer.writeheader()
        writer.writerows(rows)
    return folder


def rows_folder(root: Path, X: np.ndarray, y: np.ndarray) -> Path:
    """``root/manifest.csv`` over the rows ``X`` (one ``.npy`` each, domain ``pixels``, all
    train) labelled ``y``: a folder ``fit`` and ``learn`` take, for arrays a test made."""
    (root / "rows").mkdir(parents=True)
    with open(root / "manifest.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["path", "label", "modality", "split", "domain"])
        for i, (x, label) in enumerate(zip(X, y, strict=True)):
            np.save(root / "rows" / f"{i}.npy", x)
            writer.writerow([f"rows/{i}.npy", label, "features", "train", "pixels"])
    return root


def env(tmp_path: Path) -> dict:
    return {
        **os.environ,
        "CLFUSION_CACHE": str(tmp_path / "cache"),
        "PYTHONPATH": str(ROOT),
        "OMP_NUM_THREADS": "1",
    }


#: a real ``clfusion`` process whose checkpoints each wait a minute once written, so that a
#: test can SIGKILL it at a chosen checkpoint however fast the run is
_PAUSED = """
import sys, time
from clfusion.experiment.resume import Checkpoint
save = Checkpoint.save
def paused(self, *a, **k):
    save(self, *a, **k)
    time.sleep(60)
Checkpoint.save = paused
from clfusion.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def killed_at_first_checkpoint(argv: list[str], checkpoint: Path, environ: dict) -> None:
    """Run ``clfusion ARGV`` and SIGKILL it once its first checkpoint (``checkpoint``, the
    folder) is on disk."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _PAUSED, *argv], env=environ,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    end = time.monotonic() + 120
    while time.monotonic() < end and proc.poll() is None:
        if (checkpoint / "state.json").is_file():
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.01)
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert proc.wait(60) == -signal.SIGKILL, f"the run ended before it was killed: {err}"


def clfusion(argv: list[str], environ: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "clfusion.cli", *argv], env=environ, capture_output=True,
        text=True, timeout=300,
    )  # fmt: skip
