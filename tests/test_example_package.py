"""``examples/clfusion-ncm``, a separate distribution, built as a wheel and installed into a
fresh venv: ``clfusion list`` shows its strategy and logger, ``bench``, ``fit`` and
``predict`` run them, its means equal scikit-learn's ``NearestCentroid``, and once
uninstalled it is gone.

The fresh venv sees the project's own venv through a ``.pth`` line (``site.addsitedir``), so
clfusion is the checkout under test and torch is not installed again; the example comes only
from the wheel."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore:self.within_class_std_dev_")]
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "clfusion-ncm"


def _run(cmd: list[str], **kwargs) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "CLFUSION_PLUGINS"}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, **kwargs)


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """A fresh venv with clfusion-ncm installed from its wheel; its python."""
    root = tmp_path_factory.mktemp("example")
    source = shutil.copytree(EXAMPLE, root / "src")  # setuptools builds in the source tree
    wheels = root / "wheels"
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(wheels), str(source)]
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    (wheel,) = wheels.glob("clfusion_ncm-0.1.0-py3-none-any.whl")
    env = root / "venv"
    assert _run([sys.executable, "-m", "venv", "--without-pip", str(env)]).returncode == 0
    python = env / "bin" / "python"
    purelib = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    here = sysconfig.get_paths()["purelib"]
    Path(purelib.stdout.strip(), "project.pth").write_text(
        f"import site; site.addsitedir({here!r})\n"
    )
    installed = _run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
         "--no-index", "-q", str(wheel)]
    )  # fmt: skip
    assert installed.returncode == 0, installed.stderr
    return python


def _clfusion(python: Path, *args: str) -> subprocess.CompletedProcess:
    return _run([str(python), "-m", "clfusion", *args])


def _feature_folder(folder: Path, X: np.ndarray, y: np.ndarray, split: str) -> Path:
    """A manifest folder of one ``.npy`` feature vector per row (modality ``features``)."""
    folder.mkdir(parents=True)
    rows = []
    for i, (x, label) in enumerate(zip(X, y, strict=True)):
        np.save(folder / f"{i}.npy", x)
        rows.append({"path": f"{i}.npy", "label": str(label), "modality": "features",
                     "split": split, "domain": "pixels"})  # fmt: skip
    with open(folder / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return folder


def test_the_installed_package_is_listed_and_from_the_wheel(venv):
    where = _run([str(venv), "-c", "import clfusion, clfusion_ncm; print(clfusion.__file__); "
                  "print(clfusion_ncm.__file__)"])  # fmt: skip
    clfusion_file, ncm_file = where.stdout.split()
    assert Path(clfusion_file).parent == Path(__file__).resolve().parents[1] / "clfusion"
    assert Path(ncm_file).is_relative_to(venv.parents[1])
    listed = _clfusion(venv, "list")
    assert listed.returncode == 0, listed.stderr
    assert (
        "ncm              nearest class mean per domain (clfusion-ncm example plugin)  "
        "[clfusion-ncm]" in listed.stdout
    )
    assert "ncm-summary      one line per seed: A_D and memory" in listed.stdout


def test_bench_runs_the_strategy_and_the_logger(venv, digits_npz, tmp_path):
    out = tmp_path / "run"
    ran = _clfusion(venv, "bench", "--strategy", "ncm", "--data", str(digits_npz), "--seeds",
                    "2", "--experiences", "2", "--quiet", "--logger", "ncm-summary", "--out",
                    str(out))  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    result = json.loads((out / "results.json").read_text())
    assert result["strategy"] == "ncm" and result["params"] == {"normalize": True}
    assert result["A_T"]["pixels"]["mean"] > 50  # 10 digit classes: chance is 10 %
    lines = [x for x in ran.stderr.splitlines() if x.startswith("ncm-summary:")]
    assert lines == [
        f"ncm-summary: ncm seed {s}: A_D {r['A_D']:.2f} %, {r['memory_bytes']} bytes"
        for s, r in enumerate(result["per_seed"])
    ]
    assert (out / "ncm-summary.csv").read_text().count("\n") == 3


def test_fit_and_predict_run_it_and_it_is_scikit_learns_nearest_centroid(
    venv, digits_npz, tmp_path
):
    from sklearn.neighbors import NearestCentroid

    with np.load(digits_npz) as data:
        rows = data["domain"] == "pixels"
        X, y, split = data["X"][rows][:, :49], data["y"][rows], data["split"][rows]
    train = _feature_folder(tmp_path / "train", X[split == "train"], y[split == "train"], "train")
    test = _feature_folder(tmp_path / "test", X[split == "test"], y[split == "test"], "test")
    model = tmp_path / "model"
    fitted = _clfusion(venv, "fit", "--strategy", "ncm", "--param", "normalize=false",
                       "--data", str(train), "--out", str(model), "--quiet")  # fmt: skip
    assert fitted.returncode == 0, fitted.stderr
    predicted = _clfusion(venv, "predict", "--model", str(model), "--data",
                          str(test), "--out", str(tmp_path / "p.csv"))  # fmt: skip
    assert predicted.returncode == 0, predicted.stderr
    with open(tmp_path / "p.csv", newline="") as fh:
        got = [int(r["prediction"]) for r in csv.DictReader(fh)]
    # (a pixel constant within a class makes it warn about its unused shrinkage statistics)
    reference = NearestCentroid().fit(X[split == "train"], y[split == "train"])
    assert got == reference.predict(X[split == "test"]).tolist()


def test_uninstalled_it_is_gone(venv, digits_npz, tmp_path):
    removed = _run([sys.executable, "-m", "pip", "--python", str(venv), "uninstall", "-y", "-q",
                    "clfusion-ncm"])  # fmt: skip
    assert removed.returncode == 0, removed.stderr
    listed = _clfusion(venv, "list").stdout.split("loggers:")[0].splitlines()
    assert not [line for line in listed if line.split()[:1] == ["ncm"]]  # av-ncm stays
    ran = _clfusion(venv, "bench", "--strategy", "ncm", "--data", str(digits_npz), "--out",
                    str(tmp_path / "o"))  # fmt: skip
    assert ran.returncode == 2 and "unknown strategy 'ncm'" in ran.stderr
