"""The ``av-*`` strategies: Avalanche's own strategies run as clfusion strategies through one
adapter (``strategies/common/avalanche.py``), each on a short two-domain stream of real
features (7x7-pooled MNIST digits, and a 5-wide slice of them as a second domain)."""

from __future__ import annotations

import json
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from needs import installed
from realdata import mnist_images

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.core.errors import UsageError

NAMES = [
    "av-naive", "av-replay", "av-ewc", "av-lwf", "av-icarl", "av-gdumb", "av-agem", "av-der",
    "av-slda", "av-ncm", "av-fecam",
]  # fmt: skip
REHEARSAL = {"av-replay", "av-icarl", "av-gdumb", "av-agem", "av-der"}
#: the short run: one epoch of a 16-wide network, 5 rows per class per buffer
SMALL = {"epochs": 1, "hidden": 16, "per_class": 5}
#: the tests that learn through Avalanche (the others check what clfusion says without it)
needs_avalanche = installed("avalanche")


@pytest.fixture(scope="module")
def pixels() -> tuple[np.ndarray, np.ndarray]:
    """40 real digits of each of 0-3 as 7x7 pooled pixels in [0, 1], the pixels that vary
    within every class (Avalanche's FeCAM divides by each feature's variance)."""
    X, y = [], []
    for label, images in mnist_images(40, range(4)).items():
        for image in images:
            X.append(image.astype(float).reshape(7, 4, 7, 4).mean(axis=(1, 3)).ravel() / 255.0)
            y.append(label)
    X, y = np.array(X), np.array(y)
    varying = np.all([X[y == c].std(axis=0) > 0.02 for c in range(4)], axis=0)
    return X[:, varying], y


def _build(name: str, seed: int = 0, **extra):
    cls = registry.strategies()[name]
    params = {k: v for k, v in {**SMALL, **extra}.items() if k in cls.param_names()}
    return cls.for_stream_seed(params, seed)


def _learn(strategy, X, y):
    """Two experiences (classes 0-1, then 2-3) in domain ``a`` (every feature), one (0-1) in
    domain ``b`` (the first 5 features), fed in batches of 16 as the runner does."""
    train = np.arange(len(y)) % 4 != 0
    full = X.shape[1]
    for domain, width, classes in (("a", full, (0, 1)), ("b", 5, (0, 1)), ("a", full, (2, 3))):
        rows = train & np.isin(y, classes)
        Xd, yd = X[rows][:, :width], y[rows]
        for start in range(0, len(yd), 16):
            strategy.partial_fit(Xd[start : start + 16], yd[start : start + 16], domain)
        strategy.end_experience(domain)
    return ~train


@needs_avalanche
@pytest.mark.parametrize("name", NAMES)
def test_each_runs_a_stream_with_the_right_shapes(name, pixels, one_thread):
    X, y = pixels
    strategy = _build(name)
    test = _learn(strategy, X, y)
    assert strategy.classes_.tolist() == [0, 1, 2, 3]
    scores = strategy.decision_function(X[test], "a")
    assert scores.shape == (test.sum(), 4) and np.isfinite(scores).any(axis=1).all()
    b = strategy.decision_function(X[test][:, :5], "b")
    assert np.isneginf(b[:, 2:]).all() and np.isfinite(b[:, :2]).all()  # b learned 0 and 1 only
    assert set(strategy.predict(X[test], "a")) <= {0, 1, 2, 3}
    assert strategy.memory_bytes() > 0
    rows = strategy.rehearsal_rows()
    if name == "av-icarl":  # herding stops after 1,000 steps even when it picked fewer rows
        assert 0 < rows <= 5 * 6, rows
    elif name in REHEARSAL:  # per_class rows of each class a domain learned: 4 in a, 2 in b
        assert rows == 5 * 6, rows
    else:
        assert rows is None


def _unit(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=1, keepdims=True)


def _reference(name: str, X: np.ndarray, y: np.ndarray, test: np.ndarray) -> np.ndarray:
    """The predictions on domain ``a`` of the rule each strategy names, in numpy from every
    train row of ``a`` (both of its experiences): ``av-ncm`` the nearest normalised mean of
    the L2-normalised rows (its ``normalize``), ``av-slda`` streaming LDA's closed form, the
    pooled within-class covariance (divided by the row count) shrunk by Avalanche's 1e-4."""
    train = ~test
    means = np.stack([X[train & (y == c)].mean(axis=0) for c in range(4)])
    if name == "av-ncm":
        centres = _unit(np.stack([_unit(X[train & (y == c)]).mean(axis=0) for c in range(4)]))
        return np.argmin(((_unit(X[test])[:, None] - centres[None]) ** 2).sum(axis=2), axis=1)
    resid = X[train] - means[y[train]]
    cov = resid.T @ resid / train.sum()
    precision = np.linalg.inv((1 - 1e-4) * cov + 1e-4 * np.eye(len(cov)))
    weights = means @ precision
    return np.argmax(X[test] @ weights.T - 0.5 * (weights * means).sum(axis=1), axis=1)


@needs_avalanche
@pytest.mark.parametrize("name", ["av-slda", "av-ncm"])
def test_the_statistics_classifiers_predict_as_their_closed_forms(name, pixels, one_thread):
    """No network, no epochs: each prediction of domain ``a`` is the one its rule computed
    from the class statistics in numpy gives (so is the accuracy, 0.95 and 0.90 here)."""
    X, y = pixels
    strategy = _build(name)
    test = _learn(strategy, X, y)
    np.testing.assert_array_equal(strategy.predict(X[test], "a"), _reference(name, X, y, test))


@needs_avalanche
@pytest.mark.parametrize("name", ["av-replay", "av-icarl", "av-slda", "av-fecam"])
def test_a_saved_model_predicts_as_the_learned_one(name, pixels, tmp_path, one_thread):
    from clfusion.core.strategy import load_strategy

    X, y = pixels
    strategy = _build(name)
    test = _learn(strategy, X, y)
    strategy.save(tmp_path / "m.safetensors")
    loaded = load_strategy(tmp_path / "m.safetensors", registry.strategies())
    np.testing.assert_allclose(
        loaded.decision_function(X[test], "a"), strategy.decision_function(X[test], "a"),
        rtol=1e-4, atol=1e-5,
    )  # fmt: skip


@needs_avalanche
def test_avalanche_fecam_on_negative_features_is_one_clear_line(pixels, one_thread):
    """Avalanche's FeCAM Tukey-transforms with ``x ** 0.5``: a negative feature (a LeakyReLU
    extractor's) is NaN, so are the covariances, and their pseudo-inverse fails; clfusion's
    fecam keeps the sign. The adapter says so in one line instead of a traceback."""
    from clfusion.core.errors import DataError

    X, y = pixels
    X = X - 0.5
    strategy = _build("av-fecam")
    test = _learn(strategy, X, y)
    with pytest.raises(DataError, match="av-fecam cannot score domain 'a'") as err:
        strategy.decision_function(X[test], "a")
    assert "\n" not in str(err.value)


@needs_avalanche
def test_seeds_reproduce_and_leave_the_global_generators_alone(pixels, one_thread):
    import torch

    X, y = pixels
    random.seed(1), np.random.seed(1), torch.manual_seed(1)
    before = (random.random(), np.random.rand(), torch.rand(1).item())
    random.seed(1), np.random.seed(1), torch.manual_seed(1)
    runs = {}
    for key, seed in (("first", 3), ("again", 3), ("other", 4)):
        strategy = _build("av-replay", seed)
        test = _learn(strategy, X, y)
        runs[key] = strategy.decision_function(X[test], "a")
    after = (random.random(), np.random.rand(), torch.rand(1).item())
    assert before == after  # the strategy drew from its own seeded generators only
    np.testing.assert_array_equal(runs["first"], runs["again"])
    assert not np.allclose(runs["first"], runs["other"])


@pytest.mark.parametrize(
    "name, params, message",
    [
        ("av-replay", {"per_class": 0}, "av-replay per_class must be an integer >= 1"),
        ("av-ewc", {"ewc_lambda": -1.0}, "av-ewc ewc_lambda must be a number >= 0"),
        ("av-lwf", {"temperature": 0}, "av-lwf temperature must be a positive number"),
        ("av-naive", {"outputs": 1}, "av-naive outputs must be an integer >= 2"),
        ("av-ncm", {"normalize": "yes"}, "av-ncm normalize must be true or false"),
        ("av-slda", {"epochs": 3}, "strategy 'av-slda' has no parameter 'epochs'"),
    ],
)
def test_parameters_are_checked_with_one_line(name, params, message):
    with pytest.raises(UsageError) as err:
        registry.strategies()[name].from_params(params)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_a_class_beyond_the_head_is_a_clear_error(pixels):
    from clfusion.core.errors import DataError

    X, _ = pixels
    with pytest.raises(DataError, match=r"learns class indices 0\.\.3 \(parameter outputs\)"):
        _build("av-naive", outputs=4).partial_fit(X[:2], np.array([0, 4]), "a")


@needs_avalanche
def test_bench_records_the_rehearsal_buffer_and_the_table_tells_it(pixels, tmp_path, capsys):
    X, y = pixels
    data = tmp_path / "digits.npz"
    np.savez(data, X=X, y=y, domain=np.array(["pixels"] * len(y)))
    out = tmp_path / "run"
    argv = ["bench", "--data", str(data), "--strategy", "av-replay,av-ewc", "--seeds", "1"]
    argv += ["--param", "epochs=1", "--param", "hidden=16", "--quiet", "--out", str(out)]
    # --param applies to both strategies; per_class is av-replay's default (20)
    assert main(argv) == 0
    replay = json.loads((out / "av-replay" / "results.json").read_text())
    ewc = json.loads((out / "av-ewc" / "results.json").read_text())
    learned = len(replay["per_seed"][0]["plan"]) * 2  # two classes an experience
    assert replay["rehearsal_buffer"] == 20 * learned
    assert replay["per_seed"][0]["rehearsal_buffer"] == replay["rehearsal_buffer"]
    assert ewc["rehearsal_buffer"] is None
    table = (out / "comparison.md").read_text()
    assert "| rehearsal |" in table
    assert f"| {20 * learned} rows |" in table and "| none |" in table


@needs_avalanche
def test_list_shows_them_and_the_extra_they_need_when_avalanche_is_missing():
    code = """
import contextlib, io, sys
{hide}
from clfusion.cli.main import main
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    main(["list"])
print(buf.getvalue())
"""
    lines = {}
    for key, hide in (("here", ""), ("hidden", 'sys.modules["avalanche"] = None')):
        proc = subprocess.run(
            [sys.executable, "-c", code.format(hide=hide)],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        strategies = proc.stdout.split("modalities:")[0]
        lines[key] = strategies.splitlines()
    listed = [ln.split()[0] for ln in lines["here"] if ln.strip().startswith("av-")]
    assert sorted(listed) == sorted(NAMES)
    assert not any("not installed" in ln for ln in lines["here"])
    # without Avalanche they are listed apart: one line, with the extra that adds them
    assert not any(ln.strip().startswith("av-") for ln in lines["hidden"])
    need = "  not installed (pip install 'clfusion[avalanche]'): "
    apart = [ln for ln in lines["hidden"] if ln.startswith(need)]
    assert len(apart) == 1 and sorted(apart[0][len(need) :].split(", ")) == sorted(NAMES)


def test_running_one_without_avalanche_says_how_to_install_it(tmp_path):
    data = tmp_path / "d.npz"
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(4), 10)
    np.savez(data, X=rng.random((40, 6)) + y[:, None], y=y, domain=np.array(["f"] * 40))
    code = f"""
import sys
sys.modules["avalanche"] = None
from clfusion.cli.main import main
sys.exit(main(["bench", "--data", {str(data)!r}, "--strategy", "av-naive", "--seeds", "1",
               "--quiet", "--out", {str(tmp_path / "run")!r}]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert last == (
        "clfusion: error: the Avalanche interop needs avalanche-lib: "
        "pip install 'clfusion[avalanche]'"
    ), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def test_a_resumed_run_is_refused_not_continued_with_lost_buffers():
    strategy = registry.strategies()["av-replay"]()
    with pytest.raises(UsageError, match="cannot resume half-way"):
        strategy.restore_resume_state(strategy.resume_state())


def test_no_av_module_imports_avalanche_at_import_time():
    for name in NAMES:
        module = sys.modules[registry.strategies()[name].__module__]
        text = Path(module.__file__).read_text()
        top = [ln for ln in text.splitlines() if ln.startswith(("import ", "from "))]
        assert not any("avalanche" in ln and "common.avalanche" not in ln for ln in top), name


def test_joint_frozen_counts_every_row_it_keeps_as_its_rehearsal_buffer(pixels, one_thread):
    """The replay bound keeps the whole stream: results.json says so, beside the av-* ones."""
    X, y = pixels
    strategy = registry.strategies()["joint-frozen"].from_params({"hidden": 8, "epochs": 1})
    test = _learn(strategy, X, y)
    train = ~test
    kept = train.sum() + (train & np.isin(y, (0, 1))).sum()  # a: classes 0-3, b: 0-1
    assert strategy.rehearsal_rows() == kept
    assert registry.strategies()["exfecam"]().rehearsal_rows() is None


@needs_avalanche
@pytest.mark.slow
def test_tune_searches_a_declared_parameter(pixels, tmp_path):
    X, y = pixels
    data = tmp_path / "digits.npz"
    np.savez(data, X=X, y=y, domain=np.array(["pixels"] * len(y)))
    argv = ["tune", "--strategy", "av-ewc", "--data", str(data), "--trials", "2", "--seeds", "1"]
    argv += ["--param", "ewc_lambda=1.0:1000.0:log", "--param", "epochs=1", "--param", "hidden=8"]
    argv += ["--out", str(tmp_path / "tune")]
    assert main(argv) == 0
    best = json.loads((tmp_path / "tune" / "best_params.json").read_text())["params"]
    assert 1.0 <= best["ewc_lambda"] <= 1000.0 and best["epochs"] == 1
