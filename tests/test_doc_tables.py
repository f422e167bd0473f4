"""tools/doc_tables.py: every results table in README.md and docs/ is the table of its stored
results files, and a changed file makes the check fail."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from realdata import mnist_images

from clfusion.cli.main import main

ROOT = Path(__file__).resolve().parent.parent


def _tool():
    spec = importlib.util.spec_from_file_location("doc_tables", ROOT / "tools" / "doc_tables.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["doc_tables"] = module
    spec.loader.exec_module(module)
    return module


def test_every_table_in_the_docs_matches_its_results_files():
    assert _tool().main(["--check"]) == 0


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> Path:
    """Two real bench results (fetril, fecam on MNIST pixels) stored as docs would store them."""
    tmp = tmp_path_factory.mktemp("runs")
    X, y = [], []
    for label, images in mnist_images(20, range(4)).items():
        for image in images:
            X.append(image.astype(float).reshape(7, 4, 7, 4).mean(axis=(1, 3)).ravel() / 255.0)
            y.append(label)
    data = tmp / "digits.npz"
    np.savez(data, X=np.array(X), y=np.array(y), domain=np.array(["pixels"] * len(y)))
    out = tmp / "cmp"
    argv = [
        "bench",
        "--strategy",
        "fetril,fecam",
        "--data",
        str(data),
        "--experiences",
        "2",
        "--seeds",
        "2",
        "--quiet",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    folder = tmp / "docs" / "results" / "digits"
    folder.mkdir(parents=True)
    for name in ("fetril", "fecam"):
        shutil.copy(out / name / "results.json", folder / f"{name}.json")
    return tmp


def test_a_block_is_rendered_from_the_files_and_a_changed_file_makes_it_stale(stored):
    tool = _tool()
    marker = "<!-- results-table: docs/results/digits rows=fecam,fetril columns=strategy,A_D -->"
    page = f"# p\n\n{marker}\nold\n<!-- /results-table -->\n"
    new = tool.regenerate(page, stored)
    lines = new.splitlines()
    assert lines[3] == "| strategy | A_D |" and lines[5].startswith("| fecam | ")
    assert lines[6].startswith("| fetril | ")
    a_d = json.loads((stored / "docs/results/digits/fetril.json").read_text())["A_D"]
    assert lines[6] == f"| fetril | {a_d['mean']:.2f} ± {a_d['std']:.2f} |"
    assert tool.regenerate(new, stored) == new  # stable
    spaced = tool.render("docs/results/digits rows=fecam columns=strategy,final_pixels", stored)
    assert spaced.splitlines()[0] == "| strategy | final pixels |"
    path = stored / "docs/results/digits/fetril.json"
    result = json.loads(path.read_text())
    result["A_D"]["mean"] = result["A_D"]["mean"] - 7.5
    path.write_text(json.dumps(result))
    assert tool.regenerate(new, stored) != new


@pytest.mark.parametrize(
    "spec, message",
    [
        ("docs/results/none", "no results files"),
        ("docs/results/digits rows=joint", "no results file for rows"),
        ("docs/results/digits columns=speed", "no column"),
        ("docs/results/digits sort=name", "expected rows="),
    ],
)
def test_a_bad_marker_is_one_clear_error(stored, spec, message):
    with pytest.raises(ValueError, match=message):
        _tool().render(spec, stored)


def test_ssl_columns_come_from_the_results_ssl_counts(stored, tmp_path):
    tool = _tool()
    root = tmp_path / "root"
    shutil.copytree(stored, root)
    folder = root / "docs" / "results" / "digits"
    spec = "docs/results/digits rows=fecam,fetril columns=strategy,A_D,accepted,right%,unknown"
    plain = tool.render(spec, root).splitlines()
    assert plain[0] == "| strategy | A_D | accepted | right% | unknown |"
    assert plain[2].endswith("| — | — | — |")  # a run without SSL
    result = json.loads((folder / "fetril.json").read_text())
    result["ssl"] = {
        "protocol": "random",
        "accepted": {"mean": 62.333, "std": 6.81},
        "unknown": {"mean": 0.0, "std": 0.0},
        "pooled_pseudo_label_accuracy": 99.4152,
    }
    (folder / "fetril.json").write_text(json.dumps(result))
    lines = tool.render(spec, root).splitlines()
    assert lines[3].endswith("| 62 ± 7 | 99.4 | 0 ± 0 |")  # counts: whole numbers
    assert lines[2] == plain[2]
    delta = tool.render(
        "docs/results/digits rows=fecam,fetril base=fecam columns=strategy,dA_D", root
    )
    a_d = {
        n: json.loads((folder / f"{n}.json").read_text())["A_D"]["mean"]
        for n in ("fecam", "fetril")
    }
    assert delta.splitlines()[2:] == [
        "| fecam | +0.00 |",
        f"| fetril | {a_d['fetril'] - a_d['fecam']:+.2f} |",
    ]
    with pytest.raises(ValueError, match="needs base="):
        tool.render("docs/results/digits columns=strategy,dA_D", root)


@pytest.fixture
def perf_copy(tmp_path) -> Path:
    """A root holding a copy of the stored perf results the perf tables are made of (and of
    the backbone's results files, which docs/backbone.md's results table shows beside its perf
    table)."""
    (tmp_path / "perf").mkdir()
    for path in (ROOT / "perf").glob("*.json"):
        shutil.copy(path, tmp_path / "perf" / path.name)
    backbone = "docs/results/backbone-av-digits"
    shutil.copytree(ROOT / backbone, tmp_path / backbone)
    return tmp_path


@pytest.mark.parametrize(
    "block, page, file, change, shown",
    [
        ("model-table", "model.md", "model-icub-grasp.json",
         lambda r: r["fused"].update(auroc=0.1234), "| 0.123 |"),
        ("ros-latency-table", "ros.md", "ros-latency.json",
         lambda r: r["latency_node_ms"].update(median=31.27), "| 31.27 / "),
        ("backbone-cost-table", "backbone.md", "backbone-cost.json",
         lambda r: r["extractors"]["lite0-224"]["frame_cpu"].update(median=77.77),
         "| 77.8 / "),
    ],
)  # fmt: skip
def test_a_perf_table_is_its_stored_file_and_a_changed_file_makes_it_stale(
    perf_copy, block, page, file, change, shown
):
    """The docs' perf blocks are the stored JSON's tables (the check covers them), and a
    changed number in the file changes the table (it is not typed by hand)."""
    tool = _tool()
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    assert f"<!-- {block} -->" in text and f"<!-- /{block} -->" in text
    assert tool.regenerate(text, perf_copy) == text
    stale = text.replace(f"<!-- {block} -->\n| ", f"<!-- {block} -->\n| x")
    assert stale != text and tool.regenerate(stale, perf_copy) == text
    path = perf_copy / "perf" / file
    result = json.loads(path.read_text())
    change(result)
    path.write_text(json.dumps(result))
    after = tool.regenerate(text, perf_copy)
    assert after != text and shown in after and shown not in text


def test_the_ros_latency_row_reads_every_cell_from_the_file(perf_copy):
    tool = _tool()
    path = perf_copy / "perf" / "ros-latency.json"
    run = json.loads(path.read_text())
    run["load_average_1_5_15"] = {"before": [3.456, 0, 0], "after": [0.5, 0, 0]}
    run.update(windows_replayed=9, windows_predicted=7)
    run["sent"], run["received"] = (
        {"encoders": 1500, "tactile": 12},
        {"encoders": 1499, "tactile": 12},
    )
    run["dropped"] = {"encoders": 1, "tactile": 0}
    run["baseline"].update(at_close_ms=1234.5, series_at_close_ms=55.5, incremental_ms=9.0)
    run["waited_node_ms"] = {"median": 4.321, "p99": 5.0, "n": 8}
    path.write_text(json.dumps(run))
    row = tool.ros_latency_table(perf_copy).splitlines()[2]
    assert row.startswith(
        "| 3.46 / 0.50 | 9 / 7 | encoders 1,500 / 1,499 (1), tactile 12 / 12 (0) |"
    )
    assert row.endswith("| 4.32 ms | 1234.5 / 55.5 / 9.0 ms |")


def test_a_perf_file_without_a_value_is_one_clear_line(perf_copy, capsys):
    tool = _tool()
    (perf_copy / "docs").mkdir(exist_ok=True)  # the fixture may have made it
    (perf_copy / "README.md").write_text("# r\n")
    shutil.copy(ROOT / "docs" / "ros.md", perf_copy / "docs" / "ros.md")
    assert tool.main(["--check"], perf_copy) == 0
    path = perf_copy / "perf" / "ros-latency.json"
    run = json.loads(path.read_text())
    del run["baseline"]
    path.write_text(json.dumps(run))
    assert tool.main(["--check"], perf_copy) == 1
    assert capsys.readouterr().err == "docs/ros.md: a stored file has no 'baseline'\n"


def test_doc_figures_draws_from_the_stored_files_only(stored):
    spec = importlib.util.spec_from_file_location("doc_figures", ROOT / "tools" / "doc_figures.py")
    figures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(figures)
    made = "matrix-fecam.png"  # the accuracy-matrix plugin's figure of the fecam row
    out = figures.draw("docs/results/digits", ["fecam", "fetril", "absent"], made, "f.png", stored)
    assert out == stored / "f.png" and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 10_000  # drawn, not an empty canvas
    with pytest.raises(ValueError, match="none of the rows"):
        figures.draw("docs/results/digits", ["absent"], made, "g.png", stored)
    for entry in figures.FIGURES:  # the docs' figures name stored folders
        assert (ROOT / entry[0]).is_dir() and (ROOT / entry[3]).exists()


def test_the_docs_figures_are_what_the_report_draws_of_the_stored_files(tmp_path):
    """Each figure of :data:`FIGURES` is a file the report makes of its stored rows (a report
    that names its figures otherwise, bars for many rows say, breaks this, not the docs)."""
    spec = importlib.util.spec_from_file_location("doc_figures", ROOT / "tools" / "doc_figures.py")
    figures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(figures)
    for folder, rows, made, target in figures.FIGURES:
        (tmp_path / folder).mkdir(parents=True, exist_ok=True)
        for row in rows:
            shutil.copy(ROOT / folder / f"{row}.json", tmp_path / folder / f"{row}.json")
        out = figures.draw(folder, rows, made, target, tmp_path)
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bwt_of_a_file_without_metrics_is_computed_as_the_metric_computes_it(stored):
    """A schema-1 results file (no ``metrics``) gets the table's BWT from its stored per-seed
    accuracy matrices and plans: the same numbers the ``bwt`` metric plugin records."""
    from clfusion.experiment import comparison

    result = json.loads((stored / "docs/results/digits/fecam.json").read_text())
    recorded = result["metrics"]["bwt"]["value"]
    assert recorded["mean"] is not None and recorded["mean"] < 0  # fecam forgets some
    older = {k: v for k, v in result.items() if k != "metrics"}
    computed = comparison.bwt_of(older)
    assert computed["mean"] == pytest.approx(recorded["mean"], abs=1e-9)
    assert computed["std"] == pytest.approx(recorded["std"], abs=1e-9)
