"""BWT, FWT, per-class accuracy and the confusion matrix: the formulas on hand-built matrices,
the built-in metric plugins through the runner on the golden stream (tests/test_golden.py),
and a third-party metric plugin from a fake distribution."""

from __future__ import annotations

import csv
import math
import sys

import numpy as np
import pytest
from fakedist import install_distribution
from test_golden import SCRIPTS, TEST_COUNTS, Scripted, _prepared

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.core.errors import ClfusionError, UsageError
from clfusion.experiment import metrics
from clfusion.experiment.evaluation import Measured, Metric
from clfusion.experiment.loop import run_seed, summarise
from clfusion.experiment.plan import resolve_metrics
from clfusion.experiment.stream import ExperienceInfo

N = np.nan


def test_bwt_uses_the_diagonal_and_the_last_row_and_leaves_the_last_experience_out():
    R = np.array([[80.0, N, N], [95.0, 90.0, N], [50.0, 60.0, 40.0]])
    # (50 - 80) and (60 - 90): the diagonal, not the best earlier value (95: forgetting's);
    # over T - 1 = 2 terms, not T = 3 (which would give -20)
    assert metrics.backward_transfer(R) == pytest.approx(-30.0, abs=1e-12)
    assert math.isnan(metrics.backward_transfer(np.array([[70.0]])))
    # an experience without test rows (NaN diagonal) is no term
    R[1, 1] = N
    assert metrics.backward_transfer(R) == pytest.approx(-30.0, abs=1e-12)


def test_fwt_is_before_minus_reference_from_the_second_experience():
    before = np.array([N, 0.0, 10.0, 40.0])
    reference = np.array([25.0, 25.0, 20.0, 10.0])
    # (0 - 25) + (10 - 20) + (40 - 10) over 3; experience 0 is never a term
    assert metrics.forward_transfer(before, reference) == pytest.approx(-5 / 3, abs=1e-12)
    assert math.isnan(metrics.forward_transfer(np.array([N]), np.array([50.0])))


def _uneven() -> Measured:
    """Domain A with three experiences (six classes), then B with two (four classes)."""
    plan = [
        ExperienceInfo(0, "A", 0, [0, 1]),
        ExperienceInfo(1, "A", 1, [2, 3]),
        ExperienceInfo(2, "A", 2, [4, 5]),
        ExperienceInfo(3, "B", 0, [0, 1]),
        ExperienceInfo(4, "B", 1, [2, 3]),
    ]
    R = np.array(
        [
            [90.0, N, N, N, N],
            [70.0, 80.0, N, N, N],
            [60.0, 50.0, 100.0, N, N],
            [10.0, 10.0, 10.0, 70.0, N],  # after B: A's cells drop, outside A's own matrix
            [0.0, 0.0, 0.0, 40.0, 60.0],
        ]
    )
    before = np.array([N, 0.0, 20.0, N, 30.0])
    return Measured(plan, 5, R, before, {"A": [], "B": []}, 6)


def _plugin(name: str) -> Metric:
    return registry.metrics()[name]()


def test_bwt_per_domain_on_its_own_matrix_and_domains_weigh_alike():
    got = _plugin("bwt").result(_uneven())
    # A: (60 - 90 + 50 - 80) / 2 = -30 (A's last row, not the stream's: that gives -85);
    # B: 40 - 70 = -30 + ... = -30. Pooling the three terms would weigh A twice.
    assert got["domains"] == {"A": pytest.approx(-30.0), "B": pytest.approx(-30.0)}
    m = _uneven()
    m.matrix[4, 3] = 55.0  # B: 55 - 70 = -15
    got = _plugin("bwt").result(m)
    assert got["domains"]["B"] == pytest.approx(-15.0)
    assert got["value"] == pytest.approx((-30.0 - 15.0) / 2)  # not (-30 - 30 - 15) / 3
    # so far, after A's second experience: A's 2 x 2 matrix, 70 - 90
    partial = Measured(m.plan, 2, m.matrix, m.before, m.a_t, 6)
    assert _plugin("bwt").after_experience(partial) == pytest.approx(-20.0)
    assert math.isnan(_plugin("bwt").after_experience(Measured(m.plan, 4, m.matrix, m.before,
                                                               m.a_t, 6)))  # fmt: skip


def test_fwt_per_domain_against_chance_of_its_own_classes():
    got = _plugin("fwt").result(_uneven())
    # A has 6 classes: chance 100/6; terms 0 - 100/6 and 20 - 100/6. B has 4: 30 - 25.
    assert got["reference"] == {"A": pytest.approx(100 / 6), "B": pytest.approx(25.0)}
    assert got["domains"]["A"] == pytest.approx((0 + 20) / 2 - 100 / 6)
    assert got["domains"]["B"] == pytest.approx(5.0)
    assert got["value"] == pytest.approx(((10 - 100 / 6) + 5.0) / 2)
    assert got["before"][1:3] == [0.0, 20.0] and math.isnan(got["before"][0])


def test_confusion_rows_sum_to_the_class_counts_and_per_class_is_its_diagonal():
    rng = np.random.default_rng(3)
    y_true = rng.integers(0, 5, 200)
    y_true[y_true == 3] = 4  # class 3 has no test rows
    y_pred = np.where(rng.random(200) < 0.6, y_true, rng.integers(0, 5, 200))
    counts = metrics.confusion_matrix(y_true, y_pred, 6)
    assert counts.shape == (6, 6) and counts.sum() == 200
    np.testing.assert_array_equal(counts.sum(axis=1), np.bincount(y_true, minlength=6))
    np.testing.assert_array_equal(counts.sum(axis=0), np.bincount(y_pred, minlength=6))
    acc = metrics.per_class_accuracy(y_true, y_pred, 6)
    for c in (0, 1, 2, 4):
        sel = y_true == c
        assert acc[c] == pytest.approx(100.0 * np.mean(y_pred[sel] == c), abs=1e-12)
    assert np.isnan(acc[3]) and np.isnan(acc[5])
    assert counts[1, 2] == np.sum((y_true == 1) & (y_pred == 2))


@pytest.fixture
def golden_runs() -> tuple[list[dict], dict]:
    prepared = _prepared()
    per_seed = [
        run_seed(Scripted(tuple(SCRIPTS[s])), prepared, s, n_experiences=2, batch_size=3,
                 progress=False)
        for s in (0, 1)
    ]  # fmt: skip
    return per_seed, summarise("scripted", "golden", {}, per_seed, prepared)


def test_builtin_metrics_on_the_golden_stream(golden_runs):
    per_seed, summary = golden_runs
    seed0, seed1 = per_seed[0]["metrics"], per_seed[1]["metrics"]
    # the matrices of tests/test_golden.py: seed 0 A [[75], [100, 100]] -> 100 - 75,
    # B [[100], [100, 75]] -> 0; seed 1 A and B: 500/6 - 100
    assert seed0["bwt"]["domains"] == {"A": pytest.approx(25.0), "B": pytest.approx(0.0)}
    assert seed1["bwt"]["domains"] == {"A": pytest.approx(-100 / 6), "B": pytest.approx(-100 / 6)}
    assert summary["metrics"]["bwt"]["value"]["mean"] == pytest.approx((12.5 - 100 / 6) / 2)
    # a class not learned in a domain is always wrong: FWT is exactly minus chance
    assert seed0["fwt"]["domains"] == {"A": pytest.approx(-25.0), "B": pytest.approx(-100 / 3)}
    # scored before experiences 1 and 3 (0 % right); the first of each domain is not scored
    assert [b if b == b else None for b in seed0["fwt"]["before"]] == [None, 0.0, None, 0.0]
    # seed 0 at the end: A right on 1 of 2 of classes 1 and 3, none of 0 and 2; B on 2/2 of
    # 0 and 2, 3/4 of 1; a wrong answer is the smallest known class other than its own
    assert seed0["per_class"]["A"] == [0.0, 50.0, 0.0, 50.0]
    assert seed0["per_class"]["B"][:3] == [100.0, 75.0, 100.0]
    assert math.isnan(seed0["per_class"]["B"][3])  # B has no class 3
    assert seed0["confusion"]["A"] == [[0, 4, 0, 0], [1, 1, 0, 0], [4, 0, 0, 0], [1, 0, 0, 1]]
    for seed in per_seed:
        for d, counts in seed["metrics"]["confusion"].items():
            assert [sum(row) for row in counts] == [TEST_COUNTS[d].get(c, 0) for c in range(4)]
    total = summary["metrics"]["confusion"]["B"]
    assert [sum(row) for row in total] == [2 * TEST_COUNTS["B"].get(c, 0) for c in range(4)]
    assert summary["metrics"]["per_class"]["A"][1] == {"mean": 50.0, "std": pytest.approx(0.0)}


def test_bwt_and_fwt_so_far_are_columns_of_experiences_csv(digits_npz, tmp_path):
    import json

    from clfusion import Experiment

    out = tmp_path / "run"
    Experiment("fecam", data=digits_npz, seeds=1, experiences=2, out=out, progress=False).run()
    with open(out / "experiences.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[-2:] == ["bwt", "fwt"] and len(rows) == 4
    rows_of = {int(r["experience"]): [float(a) for a in r["accuracy_row"].split()] for r in rows}
    for r in rows:
        if r["domain_index"] == "0":
            assert r["bwt"] == "" and r["fwt"] == ""
            continue
        # from the file's own accuracy rows: mean over the domain's earlier experiences j of
        # R[i, j] - R[j, j] (the last cell of row j)
        i = int(r["experience"])
        earlier = [int(q["experience"]) for q in rows if q["domain"] == r["domain"]
                   and int(q["experience"]) < i]  # fmt: skip
        want = np.mean([rows_of[i][j] - rows_of[j][j] for j in earlier])
        assert float(r["bwt"]) == pytest.approx(want, abs=2e-4)
        assert float(r["fwt"]) <= 0.0  # fecam predicts no class it has not learned
    data = json.loads((out / "results.json").read_text())
    assert data["schema_version"] >= 2  # the version that brought the metrics, or later
    assert {"bwt", "fwt", "per_class", "confusion"} <= set(data["metrics"])
    last_pixels = [r for r in rows if r["domain"] == "pixels"][-1]
    assert float(last_pixels["bwt"]) == pytest.approx(
        data["per_seed"][0]["metrics"]["bwt"]["domains"]["pixels"], abs=1e-4
    )


WORST = """
import numpy as np
from clfusion.core.hookspecs import hookimpl
from clfusion.experiment.evaluation import Metric


class Worst(Metric):
    name = {name!r}
    description = "the lowest a_t of each domain"
    per_experience = True

    def after_experience(self, measured):
        return float(min(measured.a_t[measured.plan[measured.done - 1].domain]))

    def result(self, measured):
        return {{d: float(np.min(v)) for d, v in measured.a_t.items()}}


@hookimpl
def clfusion_metrics():
    return [Worst]
"""


@pytest.fixture
def fresh_registry(monkeypatch):
    registry.reset()
    yield monkeypatch
    registry.reset()


def test_a_third_party_metric_is_measured_listed_and_may_share_a_builtin_name(
    tmp_path, fresh_registry, capsys
):
    install_distribution(tmp_path, "tp-worst", {"tp_worst": WORST.format(name="worst")},
                         {"clfusion.metrics": {"worst": "tp_worst"}})  # fmt: skip
    install_distribution(tmp_path, "tp-bwt", {"tp_bwt": WORST.format(name="bwt")},
                         {"clfusion.metrics": {"bwt": "tp_bwt"}})  # fmt: skip
    fresh_registry.syspath_prepend(str(tmp_path))
    listed = registry.metrics()
    assert {"bwt", "fwt", "per_class", "confusion", "worst", "tp-bwt:bwt"} <= set(listed)
    assert registry.origins("metrics")["bwt"].distribution == "clfusion"
    prepared = _prepared()
    per_seed = [run_seed(Scripted(tuple(SCRIPTS[s])), prepared, s, n_experiences=2,
                         batch_size=3, progress=False) for s in (0, 1)]  # fmt: skip
    result = summarise("scripted", "golden", {}, per_seed, prepared)
    # seed 0's a_t: A [75, 100], B [100, 87.5]; seed 1: A [100, 91.67], B [100, 87.5]
    assert per_seed[0]["metrics"]["worst"] == {"A": 75.0, "B": 87.5}
    # over seeds: A's minima 75 and 1100/12, mean and sample std (ddof=1)
    worst_a = result["metrics"]["worst"]["A"]
    assert worst_a["mean"] == pytest.approx((75 + 1100 / 12) / 2, abs=1e-12)
    assert worst_a["std"] == pytest.approx((1100 / 12 - 75) / 2**0.5, abs=1e-12)
    assert per_seed[0]["metrics"]["tp-bwt:bwt"] == {"A": 75.0, "B": 87.5}
    assert per_seed[0]["metrics"]["bwt"]["domains"]["A"] == pytest.approx(25.0)  # the built-in
    assert main(["list"]) == 0
    lines = [line.strip() for line in capsys.readouterr().out.splitlines()]
    section = lines[lines.index("metrics:") + 1 :]
    assert any(line.startswith("worst ") and line.endswith("[tp-worst]") for line in section)
    assert any(line.startswith("bwt ") and line.endswith("[clfusion]") for line in section)
    assert "note: distribution 'tp-bwt' also offers the metric 'bwt': use 'tp-bwt:bwt'" in section


def test_an_experiment_takes_metric_classes_and_refuses_a_taken_name():
    class Count(Metric):
        name = "experiences"
        description = "experiences learned"

        def result(self, measured):
            return measured.done

    assert resolve_metrics([Count])["experiences"] is Count
    assert set(resolve_metrics()) == set(registry.metrics())

    class Clash(Count):
        name = "bwt"

    with pytest.raises(UsageError, match="named 'bwt', as an installed metric"):
        resolve_metrics([Clash])
    with pytest.raises(UsageError, match="expected Metric subclasses"):
        resolve_metrics([object])


def test_a_failing_metric_names_itself_in_one_line():
    class Broken(Metric):
        name = "broken"

        def result(self, measured):
            raise KeyError("nope")

    prepared = _prepared()
    with pytest.raises(ClfusionError, match=r"^metric plugin 'broken' failed: KeyError: 'nope'$"):
        run_seed(Scripted((1,)), prepared, 0, n_experiences=2, progress=False,
                 metrics={"broken": Broken})  # fmt: skip


def test_results_of_schema_2_on_are_validated_and_version_1_files_still_fit_their_own(golden_runs):
    import json

    from clfusion.core.errors import DataError
    from clfusion.experiment import results

    _, summary = golden_runs
    data = json.loads(results.dumps(summary))
    assert data["schema_version"] == results.SCHEMA_VERSION
    results.validate(data)
    assert data["metrics"]["bwt"]["domains"]["A"]["mean"] == pytest.approx((25 - 100 / 6) / 2)
    version = results.SCHEMA_VERSION
    with pytest.raises(DataError, match=rf"\$\.metrics\.bwt\.value: 'high'.*schema {version}"):
        results.validate({**data, "metrics": {**data["metrics"], "bwt": {**data["metrics"][
            "bwt"], "value": "high"}}})  # fmt: skip
    counts = json.loads(json.dumps(data["per_seed"][0]["metrics"]["confusion"]))
    counts["A"][0][0] = -1
    broken = {**data, "per_seed": [{**data["per_seed"][0], "metrics": {"confusion": counts}}]}
    with pytest.raises(DataError, match=r"per_seed\[0\]\.metrics\.confusion\.A\[0\]\[0\]"):
        results.validate(broken)
    results.validate({**data, "metrics": {**data["metrics"], "mine": [1, "any JSON"]}})
    v2 = {k: v for k, v in data.items() if k != "test_rows"}  # before digests and correctness
    v2.pop("extractor_draws")  # and before seeds drew their own extractors (schema 4)
    v2["per_seed"] = [
        {k: v for k, v in r.items() if k not in ("correct", "extractors")} for r in data["per_seed"]
    ]
    results.validate({**v2, "schema_version": 2})
    old = {k: v for k, v in v2.items() if k != "metrics"}
    old["per_seed"] = [{k: v for k, v in r.items() if k != "metrics"} for r in v2["per_seed"]]
    with pytest.raises(DataError, match="'metrics' is a required property"):
        results.validate({**old, "schema_version": 2})  # version 2 without metrics
    results.validate({**old, "schema_version": 1})  # a file of version 1 fits version 1
    with pytest.raises(DataError, match="schema 1"):
        results.validate({**v2, "schema_version": 1})  # per_seed entries: no metrics then


@pytest.fixture
def own_mypkg(monkeypatch):
    """The docs' examples all call their package ``mypkg``: one imported by another test is
    set aside for this test's, and this test's is dropped after it."""

    def ours() -> list[str]:
        return [m for m in sys.modules if m == "mypkg" or m.startswith("mypkg.")]

    for name in ours():
        monkeypatch.delitem(sys.modules, name)
    yield
    for name in ours():
        del sys.modules[name]


def test_the_docs_metric_example_installs_and_measures_as_written(
    tmp_path, fresh_registry, own_mypkg
):
    from test_plugin_examples import doc_example

    entry_points, modules = doc_example("clfusion.metrics")
    install_distribution(tmp_path, "mypkg", modules, {"clfusion.metrics": entry_points})
    fresh_registry.syspath_prepend(str(tmp_path))
    assert registry.origins("metrics")["worst-class"].distribution == "mypkg"
    result = run_seed(Scripted(tuple(SCRIPTS[0])), _prepared(), 0, n_experiences=2,
                      batch_size=3, progress=False)  # fmt: skip
    # seed 0's per-class accuracy at the end: A [0, 50, 0, 50], B [100, 75, 100]
    assert result["metrics"]["worst-class"] == {"A": 0.0, "B": 75.0}
