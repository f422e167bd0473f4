"""``bench`` over several strategies, the ILFR ablation flag, and ``clfusion report``.

Fast tests use real MNIST digits (vendored in av-digits) as ready-made feature vectors (an .npz,
so no extractor is pre-trained); the slow ones run the real av-digits benchmark.
"""

from __future__ import annotations

import json
from pathlib import Path

import needs
import numpy as np
import pytest
from realdata import mnist_images

from clfusion.cli.main import main
from clfusion.core import registry

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _mnist_npz(path: Path, classes: int = 4, per_class: int = 30) -> Path:
    """Real MNIST digits, 7x7 average-pooled to 49 features, as a features .npz."""
    X, y = [], []
    for label, images in mnist_images(per_class, range(classes)).items():
        for image in images:
            X.append(image.astype(float).reshape(7, 4, 7, 4).mean(axis=(1, 3)).ravel() / 255.0)
            y.append(label)
    np.savez(path, X=np.array(X), y=np.array(y), domain=np.array(["pixels"] * len(y)))
    return path


def _check_png(path: Path) -> None:
    import matplotlib.image

    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 1000, path
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert image.std() > 0.01  # not a blank canvas


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bench", "--strategy", "exfecam,nope"], "unknown strategy 'nope'"),
        (["bench", "--strategy", ","], "needs a name"),
        (["bench", "--strategy", "all", "--param", "speed=3"], "has a parameter 'speed'"),
        (["bench", "--strategy", "exfecam", "--ablate-layers", "0,1"], "integers >= 1"),
        (["bench", "--strategy", "exfecam", "--ablate-layers", "1,two"], "integers like"),
        (
            ["bench", "--strategy", "exfecam", "--ablate-layers", "1,2", "--param", "layers=2"],
            "do not also pass",
        ),
        (["bench", "--strategy", "fetril,joint", "--param", "similarity=l1"], "similarity"),
        (["report", "/no/such/run"], "no such folder"),
    ],
)
def test_invalid_arguments_exit_2_with_one_line(capsys, argv, message):
    code, _, err = _run(capsys, *argv)
    assert code == 2, err
    assert message in err
    assert len(err.strip().splitlines()) == 1


def test_report_on_folders_without_results_exits_1(tmp_path, capsys):
    code, _, err = _run(capsys, "report", str(tmp_path))
    assert code == 1 and "no results.json" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "results.json").write_text('{"strategy": "exfecam", "A_D"')
    code, _, err = _run(capsys, "report", str(tmp_path))
    assert code == 1 and "x/results.json" in err and "not a readable results file" in err
    (tmp_path / "x" / "results.json").write_text('{"strategy": "exfecam"}')
    code, _, err = _run(capsys, "report", str(tmp_path))
    assert code == 1 and "not a clfusion results file" in err


def test_report_plugins_are_listed(capsys):
    code, out, _ = _run(capsys, "list")
    assert code == 0
    reports = out.split("reports:")[1]
    for name in ("radar", "accuracy-matrix", "ilfr-ablation"):
        assert f"  {name} " in reports


def test_several_strategies_then_report_on_real_digits(tmp_path, capsys):
    data = _mnist_npz(tmp_path / "digits.npz")
    out = tmp_path / "cmp"
    common = ["--data", str(data), "--experiences", "3", "--seeds", "2", "--quiet"]
    code, stdout, err = _run(
        capsys,
        "bench",
        "--strategy",
        "fetril,naive-concat",
        "--param",
        "epochs=20",  # only naive-concat has it
        "--out",
        str(out),
        *common,
    )
    assert code == 0, err
    for name in ("fetril", "naive-concat"):
        result = json.loads((out / name / "results.json").read_text())
        assert result["strategy"] == name and result["seeds"] == [0, 1]
        assert "ablation" not in result
    params = json.loads((out / "naive-concat" / "results.json").read_text())["params"]
    assert params["epochs"] == 20 and params["seed"] is None  # None: the stream seed
    assert not (out / "results.json").exists()
    table = (out / "comparison.md").read_text()
    assert "| fetril |" in table and "| naive-concat |" in table and "A_T pixels" in table
    assert "fetril" in stdout and "A_D" in stdout
    # a single strategy keeps the one-folder layout
    single = tmp_path / "single"
    code, stdout, err = _run(capsys, "bench", "--strategy", "fetril", "--out", str(single), *common)
    assert code == 0, err
    assert (single / "results.json").is_file() and not (single / "comparison.md").exists()
    assert "fetril on folder" in stdout
    # the identity extractor of this data has one layer: ablating k=2 is refused in one line
    # instead of repeating the k=1 run
    code, _, err = _run(
        capsys, "bench", "--strategy", "fetril", "--ablate-layers", "1,2",
        "--out", str(out / "refused"), *common,
    )  # fmt: skip
    assert code == 2 and "identity extractor with 1 layer" in err.strip().splitlines()[-1]
    # what the report reads of an ablation (results.json marked per value), written by hand
    abl = out / "ablation"
    for k in (1, 2):
        result = json.loads((single / "results.json").read_text())
        result["ablation"] = {"param": "layers", "value": k}
        result["params"]["layers"] = k
        (abl / f"fetril-k{k}").mkdir(parents=True)
        (abl / f"fetril-k{k}" / "results.json").write_text(json.dumps(result))
    # the report finds all five results.json below the folder
    code, stdout, err = _run(capsys, "report", str(out))
    assert code == 0, err
    written = [Path(line.split(" ", 1)[1]) for line in stdout.splitlines()]
    pngs = [p for p in written if p.suffix == ".png"]
    names = {p.name for p in pngs}
    assert {"radar-folder.png", "matrix-fetril.png", "matrix-naive-concat.png"} <= names
    assert {"matrix-fetril-k1.png", "matrix-fetril-k2.png", "ilfr-fetril-folder.png"} <= names
    for png in pngs:
        _check_png(png)
    report = (out / "report.md").read_text()
    for label in ("fetril", "naive-concat", "fetril-k1", "fetril-k2"):
        assert f"| {label} |" in report
    assert "ablation of `layers`" in report and "(radar-folder.png)" in report
    # both hand-written runs are the same run: a gain of exactly 0
    assert "| 2 |" in report and "0.00 ± 0.00 |" in report.split("ablation of `layers`")[1]


def test_a_third_party_figure_plugin_sees_labelled_runs(tmp_path, capsys, monkeypatch):
    """The hook protocol: every run arrives with label and source; returned PNGs are listed."""
    from clfusion.core.hookspecs import hookimpl

    seen = {}

    class Plugin:
        @hookimpl
        def clfusion_report_figures(self, runs, out):
            seen["labels"] = sorted(r["label"] for r in runs)
            seen["sources"] = sorted(Path(r["source"]).parent.name for r in runs)
            from matplotlib.figure import Figure

            from clfusion.report.writer import save_figure

            fig = Figure()
            fig.add_subplot(1, 1, 1).plot([r["A_D"]["mean"] for r in runs])
            return [save_figure(fig, out / "third-party.png")]

    # two results files that would share the label "fetril": named by their folders instead
    base = {
        "strategy": "fetril",
        "benchmark": "b",
        "domains": ["d"],
        "seeds": [0],
        "A_D": {"mean": 50.0, "std": 0.0},
        "A_T": {"d": {"mean": 50.0, "std": 0.0}},
        "a_t": {"d": [[60.0, 40.0]]},
        "per_seed": [
            {
                "seed": 0,
                "plan": [
                    {"index": 0, "domain": "d", "domain_index": 0, "classes": [0]},
                    {"index": 1, "domain": "d", "domain_index": 1, "classes": [1]},
                ],
                "matrix": [[60.0, None], [30.0, 50.0]],
            }
        ],
    }
    for name in ("first", "second"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(base))
    plugin = Plugin()
    pm = registry.get_plugin_manager()
    pm.register(plugin, name="third-party-test")
    try:
        code, stdout, err = _run(capsys, "report", str(tmp_path), "--out", str(tmp_path / "r"))
    finally:
        pm.unregister(plugin)
    assert code == 0, err
    assert seen == {"labels": ["first", "second"], "sources": ["first", "second"]}
    _check_png(tmp_path / "r" / "third-party.png")
    assert "(third-party.png)" in (tmp_path / "r" / "report.md").read_text()
    assert "matrix-first.png" in stdout and "matrix-second.png" in stdout
    assert "radar-b.png" not in stdout  # two experiences make no polygon: nothing to draw


# -- the real av-digits benchmark --------------------------------------------------------
#: the comparison run end to end: one of each kind (the prototype strategies, the trained
#: networks that forget or replay, one Avalanche adapter). ``--strategy all`` is the same code
#: path with every registered name (test_plugin_clashes checks what ``all`` expands to); the
#: eleven Avalanche strategies each run in test_avalanche_strategies.
COMPARED = ("exfecam", "fecam", "fetril", "naive-concat", "naive-add", "joint") + (
    ("av-ncm",) if needs.has("avalanche") else ()
)


@pytest.fixture(scope="module")
def av_digits_runs(tmp_path_factory):
    """A comparison of :data:`COMPARED` on av-digits (one seed; two at once, each in its own
    one-thread process: ``--jobs``' path end to end, and half the wall time on CI's 2 cores)
    and the exFeCAM ILFR ablation."""
    root = tmp_path_factory.mktemp("av")
    outputs = {}
    compared = ",".join(COMPARED)
    for name, argv in {
        "all": ["--strategy", compared, "--seeds", "1", "--jobs", "2", "--threads", "1"],
        "ablation": ["--strategy", "exfecam", "--ablate-layers", "1,2", "--seeds", "1"],
    }.items():
        code = main(["bench", *argv, "--quiet", "--out", str(root / name)])
        assert code == 0
        outputs[name] = root / name
    return outputs


@pytest.mark.slow
def test_a_comparison_writes_one_results_json_per_strategy(av_digits_runs):
    out = av_digits_runs["all"]
    names = sorted(p.parent.name for p in out.glob("*/results.json"))
    assert names == sorted(COMPARED)
    table = (out / "comparison.md").read_text()
    for name in names:
        result = json.loads((out / name / "results.json").read_text())
        assert result["strategy"] == name and result["domains"] == ["vision", "audio"]
        assert f"| {name} |" in table


def _matrix(out: Path, name: str) -> np.ndarray:
    seed = json.loads((out / name / "results.json").read_text())["per_seed"][0]
    return np.array([[np.nan if v is None else v for v in row] for row in seed["matrix"]])


@pytest.mark.slow
def test_naive_strategies_forget_and_joint_does_not(av_digits_runs):
    out = av_digits_runs["all"]
    plan = json.loads((out / "joint" / "results.json").read_text())["per_seed"][0]["plan"]
    last = sum(e["domain"] == "vision" for e in plan) - 1  # the last vision experience
    # experience 0's accuracy: a model that forgot it entirely scores 0% on it, one that
    # guesses among the classes known at the end of the vision domain 100 / 6 = 17%
    for name in ("naive-concat", "naive-add"):
        m = _matrix(out, name)
        # the first experience is learned, then overwritten by the later vision ones
        assert m[0, 0] > 90 and m[last, 0] < m[0, 0] - 50, (name, m[: last + 1, 0])
    m = _matrix(out, "joint")
    # joint replays everything: it keeps experience 0 far above forgetting (within 15 points
    # of where it started)
    assert m[0, 0] > 90 and m[last, 0] >= m[0, 0] - 15 and m[-1, 0] >= m[0, 0] - 15, m[:, 0]


@pytest.mark.slow
def test_report_on_a_real_comparison_and_ablation(av_digits_runs, tmp_path, capsys):
    root = av_digits_runs["all"].parent
    code, stdout, err = _run(capsys, "report", str(root), "--out", str(tmp_path))
    assert code == 0, err
    pngs = sorted(tmp_path.glob("*.png"))
    names = {p.name for p in pngs}
    # eight or nine runs (the strategies and two ablation values): more than a radar shows
    assert "bars-av-digits.png" in names and "radar-av-digits.png" not in names
    assert "ilfr-exfecam-av-digits.png" in names and "a_t-av-digits.png" in names
    for name in COMPARED:
        assert f"matrix-all_{name}.png" in names or f"matrix-{name}.png" in names
        assert f"confusion-all_{name}.png" in names or f"confusion-{name}.png" in names
    for png in pngs:
        _check_png(png)
    report = (tmp_path / "report.md").read_text()
    assert "| exfecam-k1 |" in report and "| exfecam-k2 |" in report and "| joint |" in report
    assert "ablation of `layers`" in report
