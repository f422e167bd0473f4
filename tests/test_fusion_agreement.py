"""``bench``'s fused accuracy and ``predict``'s fused labels agree on the same rows (issue 20:
fusion is one function, :func:`clfusion.experiment.fusion.fuse`).

What "the same rows" takes. The evaluator fuses the *test* rows of a run, paired into
observations (:mod:`clfusion.experiment.pairing`): by group where every domain shares group
ids, else each class's rows paired by the seed, the shorter side cycled (a row can be in
several observations). ``predict`` fuses the rows of each manifest group. So the comparison
is built to leave nothing else different:

* the same strategy state: one bench seed is run (:func:`clfusion.experiment.loop.run_seed`,
  the evaluator registered as in ``bench``), and the strategy it leaves, the one whose
  ``fused`` the evaluator measured at the end of the stream, becomes the saved model's strategy;
* the same features: the domains are ``features`` vectors (identity extractors), so a row's
  features in ``predict`` are the runner's own test features;
* the same observations: each observation of the evaluator is written as one manifest group,
  its rows as ``.npy`` files (by-group pairing: the groups themselves, one with two rows of a
  domain; by-class pairing: observation ``r``'s rows as group ``o{r}``, a cycled row written
  once per observation it is in).

Then the label each path picks is compared observation by observation, and the accuracy of
``predict``'s labels is ``bench``'s ``fused`` figure exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clfusion import Model
from clfusion.core import registry
from clfusion.core.source import Source
from clfusion.experiment import evaluation, metrics, pairing
from clfusion.experiment.data import load_npz
from clfusion.experiment.extractor import Extractor
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import prepare
from clfusion.model.domain import DomainPart

SEED = 3
#: exfecam's default ``layers`` (an identity extractor has the same features for any)
LAYERS = 2


def _grouped(digits_npz: Path, tmp_path: Path) -> Path:
    """digits.npz with every test row in a group shared by both domains: per class, pixel
    test image ``k`` and voice test take ``k`` form group ``c_k``; the class's last pixel
    image joins group ``c_0`` (a group with two rows of one domain)."""
    with np.load(digits_npz) as a:
        arrays = {k: a[k] for k in a.files}
    groups = arrays["group"].astype("<U16")
    test = arrays["split"] == "test"
    for c in range(10):
        for domain in ("pixels", "voice"):
            rows = np.flatnonzero(test & (arrays["y"] == c) & (arrays["domain"] == domain))
            groups[rows] = [f"{c}_{k}" for k in range(len(rows))]
        last = np.flatnonzero(test & (arrays["y"] == c) & (arrays["domain"] == "pixels"))[-1]
        groups[last] = f"{c}_0"
    arrays["group"] = groups
    path = tmp_path / "grouped.npz"
    np.savez(path, **arrays)
    return path


def _write_manifest(prepared, seed: int, folder: Path) -> None:
    domains = prepared.domains(LAYERS)
    shared = pairing.shared_groups([d.groups["test"] for d in domains])
    lines = ["path,label,modality,group,split,domain"]
    classes = prepared.source.classes
    for j, d in enumerate(domains):
        (folder / d.name).mkdir(parents=True)
        if shared:
            picks = [(int(i), str(d.groups["test"][i])) for i in range(len(d.y["test"]))]
            picks = [(i, g) for i, g in picks if g in shared]
        else:
            pairs = pairing.by_class(
                [e.y["test"] for e in domains],
                range(prepared.n_classes),
                pairing.split_rng(seed, "test"),
            )
            picks = [(int(i), f"o{r}") for r, i in enumerate(pairs.index[j])]
        for n, (i, group) in enumerate(picks):
            rel = f"{d.name}/{n:05d}.npy"
            np.save(folder / rel, d.X["test"][i])
            label = classes[int(d.y["test"][i])]
            lines.append(f"{rel},{label},features,{group},test,{d.name}")
    (folder / "manifest.csv").write_text("\n".join(lines) + "\n")


def _model(strategy, source: Source, prepared) -> Model:
    """A model over the run's strategy, its domains' identity extractors."""
    modality = registry.lookup("modalities", "features")
    parts = {
        d.name: DomainPart(
            d.name,
            "features",
            modality.config(),
            (int(d.X["test"].shape[1]),),
            0,
            None,
            Extractor("features", None),
        )
        for d in prepared.domains(LAYERS)
    }
    return Model(strategy, list(source.classes), parts)


@pytest.mark.parametrize("pairing_rule", ["group", "class"])
def test_bench_fused_accuracy_and_predict_fused_labels_agree(pairing_rule, digits_npz, tmp_path):
    data = _grouped(digits_npz, tmp_path) if pairing_rule == "group" else digits_npz
    source = load_npz(data)
    strategy = registry.lookup("strategies", "exfecam").for_stream_seed({}, SEED)
    prepared = prepare(source, {LAYERS}, progress=False)
    domains = prepared.domains(LAYERS)
    shared = pairing.shared_groups([d.groups["test"] for d in domains])
    assert bool(shared) == (pairing_rule == "group")
    results = run_seed(strategy, prepared, SEED, progress=False)
    temps = [evaluation.fusion_temperature(strategy, d, set(d.classes.tolist())) for d in domains]
    n = prepared.n_classes
    bench_pred, truth = evaluation.fused_predictions(strategy, domains, n, SEED, temps)
    assert metrics.accuracy(truth, bench_pred) == results["fused"]

    folder = tmp_path / "test-rows"
    _write_manifest(prepared, SEED, folder)
    model = _model(strategy, source, prepared)
    # the model's fusion temperatures are the run's (a fitted model calibrates its own)
    model.scale_evidence = {
        d.name: np.array([0.5, 0.5, 0.0, np.log(t)]) for d, t in zip(domains, temps, strict=True)
    }
    records = model.predict(folder)
    by_group: dict[str, set[str]] = {}
    for r in records:
        by_group.setdefault(r["group"], set()).add(r["fused"])
    assert all(len(v) == 1 for v in by_group.values())
    names = shared if shared else [f"o{r}" for r in range(len(truth))]
    assert sorted(by_group) == sorted(names)
    classes = source.classes
    predicted = [next(iter(by_group[g])) for g in names]
    assert predicted == [classes[int(c)] for c in bench_pred]
    right = [p == classes[int(t)] for p, t in zip(predicted, truth, strict=True)]
    assert 100.0 * np.mean(right) == results["fused"]
    # the fused figure is not trivially one domain's: fusing changes some labels
    alone = {r["group"]: r["prediction"] for r in records if r["domain"] == domains[0].name}
    assert any(alone[g] != p for g, p in zip(names, predicted, strict=True))
