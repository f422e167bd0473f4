"""results.json is strict JSON with a ``schema_version``, checked against the shipped schema
(every results.json the suite writes in-process is validated by ``conftest.py``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clfusion.cli.main import main
from clfusion.core.errors import DataError
from clfusion.experiment import results


def test_non_finite_values_become_null_and_the_text_is_strict_json():
    body = {"fused": {"mean": float("nan"), "std": np.float64(np.inf)}, "n": np.int64(3)}
    text = results.dumps(body)
    assert "NaN" not in text and "Infinity" not in text
    data = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in results.json"))
    assert data == {"schema_version": results.SCHEMA_VERSION, "fused": {"mean": None,
                    "std": None}, "n": 3}  # fmt: skip


def test_a_bench_run_fits_the_schema_and_a_broken_one_is_one_line(
    digits_npz, tmp_path, capsys, results_are_validated
):
    before = len(results_are_validated)
    out = tmp_path / "run"
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), "--seeds", "1",
            "--experiences", "2", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert len(results_are_validated) == before + 1  # the conftest hook saw and checked it
    data = results.validate(out / "results.json")
    assert data["schema_version"] == results.SCHEMA_VERSION
    assert data["fused"]["mean"] is not None  # two domains: a fused accuracy exists
    broken = dict(data, per_seed=[{**data["per_seed"][0], "A_D": "high"}])
    with pytest.raises(DataError, match=r"\$\.per_seed\[0\]\.A_D") as info:
        results.validate(broken)
    assert "\n" not in str(info.value)
    del broken["strategy"]
    with pytest.raises(DataError, match="strategy"):
        results.validate(broken)
    nan_file = tmp_path / "nan.json"
    nan_file.write_text((out / "results.json").read_text().replace('"std": 0.0', '"std": NaN', 1))
    with pytest.raises(DataError, match="not a strict JSON"):
        results.validate(nan_file)


def test_extra_top_level_keys_are_allowed_declared_ones_are_strict(digits_npz, tmp_path):
    out = tmp_path / "run"
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), "--seeds", "1",
            "--experiences", "2", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    data = json.loads((out / "results.json").read_text())
    results.validate({**data, "my_tool": {"git": "abc"}})
    with pytest.raises(DataError, match="provenance"):
        results.validate({**data, "provenance": {"git": "abc"}})
    with pytest.raises(DataError, match="memory_bytes"):
        results.validate({**data, "memory_bytes": -1})
