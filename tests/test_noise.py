"""The noise-robustness experiment: ``--noise DOMAIN=SIGMA``, ``fused_a_t`` and its figure.

Runs use the real iCub grasps (the vendored ``icub-grasp`` benchmark, or per-grasp summary
vectors of them through an ``.npz``), so the noise is measured on what the paper's experiment
degrades: one sensor of a grasp, at train and test time, with a clean pre-trained extractor.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from clfusion_benchmarks.icub_grasp import load_grasps

from clfusion.cli.main import main
from clfusion.core import hookspecs, registry
from clfusion.core.errors import UsageError
from clfusion.experiment import evaluation
from clfusion.experiment.data import load_npz
from clfusion.experiment.loop import run_seed, summarise
from clfusion.experiment.prepare import prepare

ROOT = Path(__file__).resolve().parents[1]


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def noise_report():
    """``reports/noise.py`` loaded from its file (it installs as ``clfusion_reports.noise``)."""
    spec = importlib.util.spec_from_file_location("noise_report", ROOT / "reports" / "noise.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def grasp_vectors(tmp_path_factory) -> Path:
    """Per real iCub grasp, two small feature domains of one ``.npz`` (no extractor to train):
    ``encoders`` = joints 7-9 at the grasp's last step, ``taxels`` = the mean thumb and index
    taxel at the last step (zero-padded to 3 values, as one X holds both). Each alone is a weak
    sensor (about 60% accuracy), fused they are better: a case where the fused line moves."""
    arrays = load_grasps()
    ends = np.cumsum(arrays["steps"]) - 1
    keep = np.flatnonzero(arrays["object"] != "full_coke")
    X, y, dom, grp = [], [], [], []
    for i in keep:
        fingers = arrays["taxels"][ends[i]].reshape(5, 12).mean(axis=1)
        for domain, vec in (
            ("encoders", arrays["encoders"][ends[i], :3]),
            ("taxels", np.r_[fingers[:2], 0.0]),
        ):
            X.append(vec)
            y.append(arrays["object"][i])
            dom.append(domain)
            grp.append(f"{arrays['object'][i]}_{arrays['trial'][i]}")
    path = tmp_path_factory.mktemp("npz") / "grasps.npz"
    np.savez(path, X=np.array(X), y=np.array(y), domain=np.array(dom), group=np.array(grp))
    return path


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--noise", "taxels"], "--noise takes DOMAIN=SIGMA"),
        (["--noise", "taxels=-1"], "--noise takes DOMAIN=SIGMA"),
        (["--noise", "taxels=loud"], "--noise takes DOMAIN=SIGMA"),
        (["--noise", "taxels=inf"], "--noise takes DOMAIN=SIGMA"),
        (["--noise", "taxels=0.1", "--noise", "encoders=0.1"], "may be given once"),
        (["--noise", "sonar=0.1"], "no domain 'sonar' in icub-grasp (domains: encoders, taxels)"),
        (["--noise-on", "train"], "--noise-on needs --noise"),
        (["--noise", "taxels=0.1", "--noise-on", "test"], "invalid choice: 'test'"),
    ],
)
def test_bad_noise_arguments_exit_2(capsys, extra: list[str], message: str) -> None:
    code, _, err = _run(
        capsys, "bench", "--strategy", "exfecam", "--benchmark", "icub-grasp", *extra
    )
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_noise_has_sigma_in_units_of_the_prepared_input(grasp_vectors: Path) -> None:
    """Identity extractor: features are the prepared inputs, so the added noise is visible."""
    source = load_npz(grasp_vectors)
    clean = prepare(source, {1}, progress=False)
    noisy = prepare(source, {1}, progress=False, noise=("taxels", 0.3))
    again = prepare(source, {1}, progress=False, noise=("taxels", 0.3))
    zero = prepare(source, {1}, progress=False, noise=("taxels", 0.0))
    assert noisy.noise == {"domain": "taxels", "sigma": 0.3} and clean.noise is None
    assert any("noise sigma=0.3 added to" in n and n.startswith("taxels") for n in noisy.notes)
    (c_enc, c_tax), (n_enc, n_tax) = clean.domains(1), noisy.domains(1)
    for split in ("train", "test"):
        np.testing.assert_array_equal(c_enc.X[split], n_enc.X[split])  # other domain clean
        diff = (n_tax.X[split] - c_tax.X[split]).ravel()
        assert abs(diff.std() - 0.3) < 0.03 and abs(diff.mean()) < 0.03
        np.testing.assert_array_equal(again.domains(1)[1].X[split], n_tax.X[split])  # seeded
        np.testing.assert_array_equal(zero.domains(1)[1].X[split], c_tax.X[split])
    with pytest.raises(UsageError, match="no domain 'sonar'"):
        prepare(source, {1}, progress=False, noise=("sonar", 0.1))


def test_noise_on_train_spares_the_test_rows_and_draws_the_same_training_noise(
    grasp_vectors: Path,
) -> None:
    """``--noise-on train`` (the authors' code: noisy training rows, clean test rows)."""
    source = load_npz(grasp_vectors)
    clean = prepare(source, {1}, progress=False)
    both = prepare(source, {1}, progress=False, noise=("taxels", 0.3, "both"))
    train = prepare(source, {1}, progress=False, noise=("taxels", 0.3, "train"))
    assert both.noise == {"domain": "taxels", "sigma": 0.3}  # the default's record unchanged
    assert train.noise == {"domain": "taxels", "sigma": 0.3, "on": "train"}
    assert any("train/unlabeled inputs" in n for n in train.notes)
    c_tax, b_tax, t_tax = (p.domains(1)[1] for p in (clean, both, train))
    np.testing.assert_array_equal(t_tax.X["test"], c_tax.X["test"])  # test rows clean
    np.testing.assert_array_equal(t_tax.X["train"], b_tax.X["train"])  # same draws
    assert not np.array_equal(t_tax.X["train"], c_tax.X["train"])
    with pytest.raises(UsageError, match="--noise-on must be one of both, train"):
        prepare(source, {1}, progress=False, noise=("taxels", 0.3, "test"))


def test_fused_a_t_per_experience_of_the_later_domain(grasp_vectors: Path, one_thread) -> None:
    source = load_npz(grasp_vectors)
    prepared = prepare(source, {1}, progress=False)
    strategy = registry.lookup("strategies", "exfecam")
    per_seed = [run_seed(strategy(layers=1), prepared, s, progress=False) for s in (0, 1)]
    result = summarise("exfecam", "grasps", {}, per_seed, prepared)
    assert result["noise"] is None
    assert list(result["fused_a_t"]) == ["taxels"]  # only domains after the first
    for runs, seed in zip(result["fused_a_t"]["taxels"], per_seed, strict=True):
        assert len(runs) == 5 and all(0 <= v <= 100 for v in runs)
        # after the last experience every class is learned in both domains: the final fused
        assert runs[-1] == pytest.approx(seed["fused"])
    values = [v for runs in result["fused_a_t"]["taxels"] for v in runs]
    assert len(set(values)) > 2, values  # measured per experience, not one value repeated
    for key in ("A_D", "A_T", "a_t", "final", "fused", "forgetting", "memory_bytes"):
        assert key in result  # existing keys unchanged

    # the first point recomputed by hand: all encoder classes and the first taxel experience
    # learned (exact mode does not depend on batch order), then each test grasp's two
    # per-domain scores as log-softmax at the domain's temperature (fitted on the held-out
    # scores of the domain's training rows of its learned classes), summed and argmaxed, on
    # that experience's classes
    enc, tax = prepared.domains(1)
    first = per_seed[0]["plan"][5]
    assert first["domain"] == "taxels"
    model = strategy(layers=1)
    model.partial_fit(enc.X["train"], enc.y["train"], "encoders")
    sel = np.isin(tax.y["train"], first["classes"])
    model.partial_fit(tax.X["train"][sel], tax.y["train"][sel], "taxels")
    model.end_experience("taxels")
    learned = {"encoders": set(enc.classes.tolist()), "taxels": set(first["classes"])}
    temps = {d.name: evaluation.fusion_temperature(model, d, learned[d.name]) for d in (enc, tax)}
    correct = []
    for group in tax.groups["test"][np.isin(tax.y["test"], first["classes"])]:
        total = 0.0
        for dom in (enc, tax):
            s = model.decision_function(dom.X["test"][dom.groups["test"] == group], dom.name)[0]
            s = np.where(np.isfinite(s), s, s[np.isfinite(s)].min()) / temps[dom.name]
            total = total + s - np.log(np.sum(np.exp(s - s.max()))) - s.max()
        truth = tax.y["test"][tax.groups["test"] == group][0]
        correct.append(model.classes_[np.argmax(total)] == truth)
    assert result["fused_a_t"]["taxels"][0][0] == pytest.approx(100 * np.mean(correct))


def test_report_hookspec_is_declared() -> None:
    spec = hookspecs.clfusion_report_figures
    assert list(inspect.signature(spec).parameters) == ["runs", "out"]
    module = noise_report()
    assert list(inspect.signature(module.clfusion_report_figures).parameters) == ["runs", "out"]
    assert hasattr(module.clfusion_report_figures, "clfusion_impl")  # marked with hookimpl


@pytest.mark.slow
def test_noise_figure_from_real_short_runs(tmp_path: Path, capsys, one_thread) -> None:
    runs_dir = tmp_path / "runs"
    # the shared protocol, where the encoders are learned well enough for noise to show clearly
    common = ["--benchmark", "icub-grasp", "--seeds", "1", "--experiences", "3", "--quiet"]
    common += ["--pretrain", "shared"]
    for name, extra in (("clean", []), ("noisy", ["--noise", "encoders=1.0"])):
        code, _, err = _run(
            capsys,
            "bench",
            "--strategy",
            "exfecam",
            "--param",
            "layers=1",
            *common,
            *extra,
            "--out",
            str(runs_dir / name),
        )
        assert code == 0, err
    runs = [json.loads(p.read_text()) for p in sorted(runs_dir.rglob("results.json"))]
    clean, noisy = runs
    assert clean["noise"] is None and noisy["noise"] == {"domain": "encoders", "sigma": 1.0}
    # noise on the joint encoders hurts them; the taxels are untouched
    assert noisy["A_T"]["encoders"]["mean"] < clean["A_T"]["encoders"]["mean"] - 5
    assert noisy["A_T"]["taxels"] == clean["A_T"]["taxels"]

    module = noise_report()
    assert module.noise_pairs(runs) == [(noisy, clean)]
    assert module.clfusion_report_figures([clean], tmp_path / "none") == []
    out = tmp_path / "report"
    (path,) = module.clfusion_report_figures(runs, out)
    assert path == out / "noise-icub-grasp-exfecam-encoders-1.png"
    image = cv2.imread(str(path))
    assert image is not None and image.shape[:2] == (504, 768)
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 20  # lines drawn, not a blank canvas
    assert not list(out.glob("*.tmp"))
