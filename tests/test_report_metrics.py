"""The report's a_t curves, confusion heat maps and bar chart: the files are written, and what
they plot comes from the results (the functions that return the plotted arrays)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from clfusion_reports import a_t_curves, bars, confusion

from clfusion.report.writer import RADAR_MAX_RUNS, find_runs, write_report

PNG = b"\x89PNG\r\n\x1a\n"


def _run(folder: Path, strategy: str, shift: float, seeds: int = 3, metrics: bool = True) -> dict:
    """A results.json of two domains (3 and 2 experiences) whose a_t depend on the seed, with
    a confusion matrix per domain (schema 2) or without (schema 1)."""
    a_t = {
        "pixels": [[90 - shift - s, 80 - shift + 2 * s, 70 - shift] for s in range(seeds)],
        "voice": [[60 + s, 50 - shift] for s in range(seeds)],
    }
    plan = [{"index": i, "domain": d, "domain_index": j, "classes": [i]}
            for i, (d, j) in enumerate([("pixels", 0), ("pixels", 1), ("pixels", 2),
                                        ("voice", 0), ("voice", 1)])]  # fmt: skip
    A_T = {d: {"mean": float(np.mean(v)),
               "std": float(np.std(np.mean(v, axis=1), ddof=1)) if seeds > 1 else 0.0}
           for d, v in a_t.items()}  # fmt: skip
    result = {
        "schema_version": 2 if metrics else 1,
        "strategy": strategy, "benchmark": "bench", "domains": ["pixels", "voice"],
        "seeds": list(range(seeds)), "classes": ["zero", "one", "two"],
        "A_D": {"mean": 75.0 - shift, "std": 1.0 + shift / 10}, "A_T": A_T, "a_t": a_t,
        "noise": None,
        "per_seed": [{"seed": s, "plan": plan, "matrix": [[50.0] * (i + 1) + [None] * (4 - i)
                                                         for i in range(5)]}
                     for s in range(seeds)],
    }  # fmt: skip
    if metrics:
        result["metrics"] = {
            "confusion": {
                "pixels": [[8, 2, 0], [1, 9, 0], [0, 0, 0]],  # class two: no pixels test rows
                "voice": [[5, 0, 5], [0, 10, 0], [2, 2, 6]],
            }
        }
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(result))
    return result


def test_a_t_curves_plot_mean_and_sample_std_over_seeds(tmp_path):
    _run(tmp_path / "a", "alpha", 0.0)
    _run(tmp_path / "b", "beta", 10.0, seeds=1)
    runs = find_runs(tmp_path)
    lines = {label: rest for label, *rest in a_t_curves.curves(runs, "pixels")}
    x, mean, std = lines["alpha"]
    np.testing.assert_array_equal(x, [1, 2, 3])
    # seeds 0, 1, 2: [90, 89, 88] -> 89 +- 1; [80, 82, 84] -> 82 +- 2; 70 +- 0
    np.testing.assert_allclose(mean, [89.0, 82.0, 70.0])
    np.testing.assert_allclose(std, [1.0, 2.0, 0.0])
    _, mean_b, std_b = lines["beta"]
    np.testing.assert_allclose(mean_b, [80.0, 70.0, 60.0])
    assert not std_b.any()  # one seed: no band
    [(label, x, mean, _)] = [c for c in a_t_curves.curves(runs, "voice") if c[0] == "beta"]
    assert list(x) == [1, 2] and list(mean) == [60.0, 40.0]
    [path] = a_t_curves.clfusion_report_figures(runs, tmp_path)
    assert path.name == "a_t-bench.png" and path.read_bytes().startswith(PNG)


def test_confusion_heat_map_rows_are_percent_of_the_true_class(tmp_path):
    _run(tmp_path / "a", "alpha", 0.0)
    _run(tmp_path / "old", "old", 0.0, metrics=False)  # schema 1: no confusion, no figure
    runs = find_runs(tmp_path)
    alpha = next(r for r in runs if r["label"] == "alpha")
    labels, counts, percent = confusion.confusion_percent(alpha, "pixels")
    assert labels == ["zero", "one"]  # class two has no pixels rows and is never predicted
    np.testing.assert_allclose(percent, [[80.0, 20.0], [10.0, 90.0]])
    labels, counts, percent = confusion.confusion_percent(alpha, "voice")
    assert labels == ["zero", "one", "two"] and counts.sum() == 30
    np.testing.assert_allclose(percent.sum(axis=1), 100.0)
    assert percent[2, 2] == pytest.approx(60.0)
    paths = confusion.clfusion_report_figures(runs, tmp_path)
    assert [p.name for p in paths] == ["confusion-alpha.png"]
    assert paths[0].read_bytes().startswith(PNG)


def test_more_runs_than_a_radar_shows_get_bars_instead(tmp_path):
    from clfusion_reports import radar

    n = RADAR_MAX_RUNS + 1
    for k in range(n):
        _run(tmp_path / "many" / f"s{k}", f"s{k}", 3.0 * k)
    many = find_runs(tmp_path / "many")
    assert radar.clfusion_report_figures(many, tmp_path) == []
    [path] = bars.clfusion_report_figures(many, tmp_path)
    assert path.name == "bars-bench.png" and path.read_bytes().startswith(PNG)
    data = bars.bar_data(many)
    assert data["labels"] == [f"s{k}" for k in range(n)]  # best A_D first
    np.testing.assert_allclose(data["A_D"], [75.0 - 3.0 * k for k in range(n)])
    np.testing.assert_allclose(data["A_D_std"], [1.0 + 0.3 * k for k in range(n)])
    assert data["domains"] == ["pixels", "voice"] and data["A_T"].shape == (n, 2)
    # A_T of pixels for shift 0: the mean of every seed's a_t
    assert data["A_T"][0, 0] == pytest.approx(np.mean([[90, 80, 70], [89, 82, 70], [88, 84, 70]]))
    few = many[: RADAR_MAX_RUNS - 2]
    assert bars.clfusion_report_figures(few, tmp_path / "few") == []
    assert [p.name for p in radar.clfusion_report_figures(few, tmp_path)] == ["radar-bench.png"]


@pytest.mark.slow
def test_the_report_links_the_new_figures(tmp_path):
    for k in range(RADAR_MAX_RUNS + 1):
        _run(tmp_path / "runs" / f"s{k}", f"s{k}", 3.0 * k, seeds=2)
    written, failures = write_report(tmp_path / "runs", tmp_path / "out")
    assert not failures
    names = {p.name for p in written}
    assert {"bars-bench.png", "a_t-bench.png", "confusion-s0.png"} <= names
    assert "radar-bench.png" not in names
    report = (tmp_path / "out" / "report.md").read_text()
    assert "(bars-bench.png)" in report and "(confusion-s5.png)" in report
