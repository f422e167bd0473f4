"""The comparison's uncertainty: per-row correctness in results.json, the paired bootstrap over
test rows and seeds, the cells of the tables, and the line that says when runs used other
extractors or data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clfusion import Experiment
from clfusion.experiment import comparison, results, uncertainty

ROOT = Path(__file__).resolve().parents[1]
STORED = ROOT / "docs" / "results" / "av-digits-disjoint"


def _run(correct: dict[str, list[np.ndarray]], labels: str = "same") -> dict:
    """A results.json of per-row correctness ``correct[domain][seed]``."""
    domains = list(correct)
    seeds = len(next(iter(correct.values())))
    per_seed = []
    for s in range(seeds):
        rec = {}
        for d in domains:
            right = np.asarray(correct[d][s], bool)
            y = np.arange(len(right)) % 3 if labels == "same" else np.arange(len(right)) % 4
            rec[d] = uncertainty.correct_record(y, np.where(right, y, -1))
        per_seed.append({"seed": s, "correct": rec})
    return {"domains": domains, "per_seed": per_seed}


def _rows(p: float, n: int, seeds: int, rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.random(n) < p for _ in range(seeds)]


def test_a_record_keeps_every_row_in_a_few_bytes():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 10, 123)
    pred = np.where(rng.random(123) < 0.7, y, (y + 1) % 10)
    rec = uncertainty.correct_record(y, pred)
    assert rec["n"] == 123 and len(rec["bits"]) == 2 * 16  # 123 bits in 16 bytes
    np.testing.assert_array_equal(uncertainty.decode(rec), pred == y)
    other = uncertainty.correct_record(np.roll(y, 1), pred)
    assert other["labels"] != rec["labels"]


def test_the_interval_holds_the_statistic_and_has_the_binomial_width():
    """One seed of n rows right with probability p: the 95% interval is about
    +-1.96 sqrt(p (1 - p) / n), in percent."""
    rng = np.random.default_rng(0)
    run = uncertainty.rows_of(_run({"a": _rows(0.8, 900, 1, rng)}))
    found = uncertainty.interval(run)
    assert found.low < found.value < found.high
    p = found.value / 100
    expected = 2 * 1.96 * np.sqrt(p * (1 - p) / 900) * 100
    assert found.high - found.low == pytest.approx(expected, rel=0.15)
    assert uncertainty.interval(run) == found  # seeded: the same table every time


def test_a_run_against_itself_is_the_same_and_a_real_gap_differs():
    rng = np.random.default_rng(2)
    base = _rows(0.80, 400, 3, rng)
    first = uncertainty.rows_of(_run({"a": base}))
    same = uncertainty.difference(first, first)
    assert same.paired and not same.differs and same.interval.low == same.interval.high == 0
    better = [b | (rng.random(400) < 0.5) for b in base]  # half the wrong rows put right
    gap = uncertainty.difference(first, uncertainty.rows_of(_run({"a": better})))
    assert gap.paired and gap.differs and gap.interval.low > 0


def test_a_small_gap_on_few_rows_is_not_called_a_difference():
    rng = np.random.default_rng(3)
    base = _rows(0.9, 30, 3, rng)
    one_more = [b.copy() for b in base]
    for b in one_more:
        b[np.flatnonzero(~b)[:1]] = True  # one row more right a seed: 3.3 points
    found = uncertainty.difference(
        uncertainty.rows_of(_run({"a": base})), uncertainty.rows_of(_run({"a": one_more}))
    )
    assert found.interval.value > 0 and not found.differs


def test_pairing_rests_on_the_rows_and_fails_over_to_independent_draws():
    """Pairing cancels what two runs share: the paired interval of the difference is much
    narrower than the unpaired one of the same rows (other labels: no pairing)."""
    rng = np.random.default_rng(4)
    base = _rows(0.7, 300, 3, rng)
    close = [b ^ (rng.random(300) < 0.05) for b in base]
    a, b = (uncertainty.rows_of(_run({"a": x})) for x in (base, close))
    apart = uncertainty.rows_of(_run({"a": close}, labels="other"))
    together = uncertainty.difference(a, b)
    alone = uncertainty.difference(a, apart)
    assert together.paired and not alone.paired
    assert together.interval.value == alone.interval.value
    width = together.interval.high - together.interval.low
    assert width < 0.6 * (alone.interval.high - alone.interval.low)


def test_stored_results_without_rows_say_re_run_instead_of_failing():
    """A results file of an older run (no per-row correctness): a stored one with its
    ``correct`` records taken out."""
    stored = []
    for name in ("exfecam", "fecam"):
        data = json.loads((STORED / f"{name}.json").read_text())
        for seed in data["per_seed"]:
            seed.pop("correct", None)
        stored.append(data)
    header, body = comparison.rows(stored, ["exfecam", "fecam"])
    cells = dict(zip(header, body[1], strict=True))
    assert cells[comparison.INTERVAL] == uncertainty.NO_INTERVAL
    assert cells[comparison.VERSUS] == uncertainty.NO_INTERVAL
    assert comparison.INTERVAL_NOTE in comparison.markdown(stored, ["exfecam", "fecam"])


def test_runs_of_other_extractors_or_data_are_said_to_be():
    def run(vision: str, audio: str, data: str | None = None, key: bool = False) -> dict:
        prov = {"extractor_cache": {"vision": vision, "audio": audio}}
        if not key:
            prov["extractors"] = {"vision": vision * 4, "audio": audio * 4}
        if data:
            prov["data"] = {"audio": {"decoded": data, "prepared": data}}
        return {"domains": ["vision", "audio"], "provenance": prov}

    assert comparison.measured_line([run("a", "b"), run("a", "b")]) is None
    line = comparison.measured_line([run("a", "b"), run("a", "c"), run("a", "d")])
    assert "different extractors (audio: 3 of them)" in line and "vision" not in line
    old = comparison.measured_line([run("a", "b", key=True), run("a", "c", key=True)])
    assert "different extractors (audio: 2 of them)" in old  # cache keys where no digest
    data = comparison.measured_line([run("a", "b", "x"), run("a", "b", "y")])
    assert data is not None and "differently prepared data (audio: 2 of them)" in data


def test_a_run_records_its_rows_digests_and_decoders(digits_npz, tmp_path):
    """results.json's per-row correctness agrees with its final accuracies, ``test_rows``
    with the rows, and the provenance names the data and decoders."""
    out = tmp_path / "run"
    data = (
        Experiment("fecam", data=digits_npz, seeds=2, experiences=2, progress=False, out=out)
        .run()
        .data
    )
    stored = json.loads((out / "results.json").read_text())
    assert stored["schema_version"] == results.SCHEMA_VERSION == 4
    for seed in data["per_seed"]:
        for d, rec in seed["correct"].items():
            assert rec["n"] == data["test_rows"][d]
            assert 100 * uncertainty.decode(rec).mean() == pytest.approx(seed["final"][d])
    prov = stored["provenance"]
    assert set(prov["data"]) == {"pixels", "voice"} and prov["extractors"]["pixels"] is None
    assert prov["decoders"]["numpy"] == np.__version__
    again = Experiment("fecam", data=digits_npz, seeds=2, experiences=2, progress=False).run()
    assert again.data["provenance"]["data"] == prov["data"]  # a digest of the data, not a run
    assert uncertainty.interval_cell(stored) != uncertainty.NO_INTERVAL


def test_the_csv_carries_the_same_intervals_as_the_tables():
    import csv
    import io

    rng = np.random.default_rng(5)
    base = _rows(0.6, 200, 3, rng)
    runs = [_run({"a": base}), _run({"a": [b | True for b in base]}), {"domains": ["a"]}]
    rows = list(csv.DictReader(io.StringIO(comparison.csv_text(runs, ["x", "y", "old"]))))
    found = uncertainty.interval(uncertainty.rows_of(runs[1]))
    assert float(rows[1]["final_ci_low"]) == found.low and rows[1]["vs_first_differs"] == "True"
    assert rows[0]["vs_first_value"] == "" and rows[2]["final_ci_value"] == ""
