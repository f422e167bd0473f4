"""The one formatter of a figure over seeds (:mod:`clfusion.core.formatting`) and the printers
that use it: ``bench``'s summary of a one-domain run shows no ``nan``, a count prints as whole
numbers."""

from __future__ import annotations

import re

import numpy as np
import pytest
from realdata import mnist_stack

from clfusion.cli.main import main
from clfusion.core.formatting import MISSING, mean_std


@pytest.mark.parametrize(
    "ms, kwargs, expect",
    [
        ({"mean": 95.123, "std": 1.5}, {}, "95.12 ± 1.50"),
        ({"mean": 95.123, "std": 1.5}, {"digits": 1}, "95.1 ± 1.5"),
        ({"mean": 371.0, "std": 0.0}, {"count": True}, "371 ± 0"),
        ({"mean": 370.67, "std": 1.53}, {"count": True}, "371 ± 2"),
        ({"mean": float("nan"), "std": float("nan")}, {}, MISSING),
        ({"mean": None, "std": None}, {}, MISSING),
        (None, {}, MISSING),
        ({}, {}, MISSING),
        ({"mean": 80.0, "std": float("nan")}, {}, "80.00"),
        ({"mean": 80.0}, {}, "80.00"),
        ({"mean": float("inf"), "std": 0.0}, {}, MISSING),
    ],
)
def test_mean_std_rules(ms, kwargs, expect):
    assert mean_std(ms, **kwargs) == expect


def test_aligned_figures_share_one_width():
    cells = [
        mean_std({"mean": 100.0, "std": 12.5}, align=True),
        mean_std({"mean": 5.0, "std": 0.25}, align=True),
        mean_std({"mean": float("nan"), "std": float("nan")}, align=True),
        mean_std({"mean": 50.0, "std": None}, align=True),
    ]
    assert len({len(c) for c in cells}) == 1, cells
    assert cells[0].index("±") == cells[1].index("±")
    assert cells[2].strip() == MISSING and "nan" not in cells[2]


@pytest.fixture(scope="module")
def one_domain_npz(tmp_path_factory) -> str:
    """Real MNIST digits, 7x7 averages, as the only domain ``pixels`` of an .npz."""
    images, y = mnist_stack(20)
    X = (images.astype(np.float64) / 255.0).reshape(-1, 7, 4, 7, 4).mean(axis=(2, 4))
    path = tmp_path_factory.mktemp("one") / "one.npz"
    np.savez(path, X=X.reshape(len(y), -1), y=y, domain=np.array(["pixels"] * len(y)))
    return str(path)


def test_a_one_domain_summary_prints_no_nan(one_domain_npz, tmp_path, capsys):
    """A one-domain run has no fused accuracy: the summary shows the missing mark, as the
    comparison table does, never ``nan ± nan``."""
    argv = ["bench", "--strategy", "fecam", "--data", one_domain_npz, "--seeds", "2"]
    code = main([*argv, "--experiences", "2", "--quiet", "--out", str(tmp_path / "o")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "nan" not in out.lower()
    (fused,) = [line for line in out.splitlines() if line.strip().startswith("fused ")]
    assert fused.split() == ["fused", MISSING]
    # the measured figures are numbers
    assert re.search(r"A_D +\d+\.\d\d ± +\d+\.\d\d", out)


def test_accepted_pseudo_labels_print_as_whole_numbers(one_domain_npz, tmp_path, capsys):
    argv = ["bench", "--strategy", "exfecam", "--data", one_domain_npz, "--seeds", "2"]
    argv += ["--experiences", "2", "--ssl", "random", "--quiet", "--out", str(tmp_path / "o")]
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    (line,) = [line for line in out.splitlines() if "pseudo-labels" in line]
    assert re.search(r"accepted \d+ ± \d+ of \d+ offered", line), line
    assert re.search(r"correct +\d+\.\d\d ± +\d+\.\d\d %", line), line
