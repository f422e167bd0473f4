"""The optional Avalanche interop: a clfusion stream as an Avalanche scenario, a clfusion
strategy on an Avalanche benchmark, and no Avalanche on the path of the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict, replace

import numpy as np
import pytest
from needs import installed
from test_golden import SCRIPTS, SEED0, Scripted, _close, _domain

from clfusion.core.source import Source
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.stream import DomainFeatures, experience_plan

# found, not imported: Avalanche is imported only through clfusion.interop.compat (torchvision shim)
pytestmark = installed("avalanche")


def _split_domains() -> list[DomainFeatures]:
    """Two domains whose train and test splits differ in every way the bridge could confuse:
    their rows are drawn apart, each class has 9 + c train rows but 4 + c % 3 test rows, and
    the domains differ in width (4 and 3 features). The classes overlap (unit noise around
    means of norm about 2), so a classifier learned from the test rows scores them better than
    one learned from the train rows: the numbers tell the splits apart."""
    rng = np.random.default_rng(7)

    def dom(name: str, classes: list[int], width: int) -> DomainFeatures:
        means = {c: 1.2 * rng.normal(size=width) for c in classes}
        X, y, groups = {}, {}, {}
        for split, count in (("train", lambda c: 9 + c), ("test", lambda c: 4 + c % 3)):
            labels = np.concatenate([np.full(count(c), c) for c in classes]).astype(np.int64)
            noise = rng.normal(size=(len(labels), width))
            X[split] = (np.array([means[c] for c in labels]) + noise).astype(np.float32)
            y[split], groups[split] = labels, np.array([""] * len(labels))
        X["unlabeled"], y["unlabeled"] = np.zeros((0, width), np.float32), np.zeros(0, np.int64)
        groups["unlabeled"] = np.zeros(0, "<U1")
        return DomainFeatures(name, X, y, groups, np.array(classes))

    return [dom("vision", list(range(6)), 4), dom("audio", [0, 1, 2, 3], 3)]


def _tensors(exp) -> tuple[np.ndarray, np.ndarray]:
    """An Avalanche experience's rows, read item by item from its dataset."""
    items = [exp.dataset[i] for i in range(len(exp.dataset))]
    return np.stack([x.numpy() for x, _ in items]), np.array([int(t) for _, t in items])


def test_stream_is_an_avalanche_scenario_each_experience_holding_its_splits_rows():
    """Every train experience holds exactly its classes' train rows of its domain, every test
    experience exactly their test rows: the same features and targets, in the domain's order."""
    from clfusion.interop.avalanche import to_avalanche

    doms = _split_domains()
    plan = experience_plan(doms, 6, 2, seed=0)
    scenario = to_avalanche(doms, plan)  # imports Avalanche through clfusion.interop.compat
    from avalanche.benchmarks.scenarios.generic_scenario import CLScenario

    assert isinstance(scenario, CLScenario)
    by_name = {d.name: d for d in doms}
    for stream, split in ((scenario.train_stream, "train"), (scenario.test_stream, "test")):
        exps = list(stream)
        assert len(exps) == len(plan)
        for exp, info in zip(exps, plan, strict=True):
            assert exp.domain == info.domain and exp.classes_in_this_experience == info.classes
            dom = by_name[info.domain]
            rows = np.isin(dom.y[split], info.classes)
            X, targets = _tensors(exp)
            np.testing.assert_array_equal(X, dom.X[split][rows])
            np.testing.assert_array_equal(targets, dom.y[split][rows])
            assert list(exp.dataset.targets) == targets.tolist()  # Avalanche's targets attribute
    for train, test in zip(scenario.train_stream, scenario.test_stream, strict=True):
        assert len(train.dataset) > len(test.dataset)  # the splits' counts differ everywhere


def test_evaluate_on_avalanche_gives_clfusions_own_loop_numbers_with_a_learning_strategy(
    one_thread,
):
    """fecam (exact class statistics, so the order of its rows does not matter) learned
    through ``evaluate_on_avalanche`` on the scenario of a plan gives the accuracy matrix, a_t
    and forgetting that clfusion's own loop (``run_seed``) measures on the same plan; learned
    from the test rows instead, it gives other numbers."""
    from clfusion.core import registry
    from clfusion.interop.avalanche import evaluate_on_avalanche, to_avalanche

    doms = _split_domains()
    fecam = registry.lookup("strategies", "fecam")
    params = {"beta": 0.5, "gamma1": 1.0, "gamma2": 1.0}  # explicit: the same in both paths
    prepared = Prepared(Source("split", [f"c{c}" for c in range(6)], []), {1: doms}, {})
    ours = run_seed(fecam.from_params(params), prepared, 3, n_experiences=2, batch_size=5,
                    progress=False)  # fmt: skip
    plan = experience_plan(doms, 6, 2, seed=3)
    assert [asdict(e) for e in plan] == ours["plan"]
    got = evaluate_on_avalanche(fecam.from_params(params), to_avalanche(doms, plan), 5)
    np.testing.assert_allclose(
        np.array(got["matrix"], dtype=float), np.array(ours["matrix"], dtype=float), atol=1e-9
    )
    for domain in ("vision", "audio"):
        np.testing.assert_allclose(got["a_t"][domain], ours["a_t"][domain], atol=1e-9)
        assert got["A_T"][domain] == pytest.approx(ours["A_T"][domain], abs=1e-9)
    assert got["A_D"] == pytest.approx(ours["A_D"], abs=1e-9)
    assert got["forgetting"] == pytest.approx(ours["forgetting"], abs=1e-9)
    # the fixture can tell the splits apart: learned from the test rows, the numbers move
    on_test = [replace(d, X={**d.X, "train": d.X["test"]}, y={**d.y, "train": d.y["test"]})
               for d in doms]  # fmt: skip
    cheat = evaluate_on_avalanche(fecam.from_params(params), to_avalanche(on_test, plan), 5)
    assert cheat["matrix"] != got["matrix"]


def test_a_clfusion_strategy_on_an_avalanche_benchmark_gives_the_runners_numbers():
    """Round trip: the golden stream as an Avalanche scenario, the scripted strategy learned
    and evaluated on it by the reverse adapter, gives the hand-computed matrix and a_t of
    test_golden.py (the scripted strategy ignores the order of its training rows)."""
    from clfusion.interop.avalanche import evaluate_on_avalanche, to_avalanche

    doms = [_domain("A"), _domain("B")]
    plan = experience_plan(doms, 4, 2, seed=0)
    got = evaluate_on_avalanche(Scripted(tuple(SCRIPTS[0])), to_avalanche(doms, plan), 3)
    for key in ("matrix", "a_t", "A_T", "A_D", "forgetting"):
        _close(got[key], SEED0[key])


def test_a_benchmark_built_from_tensors(one_thread):
    """A plain Avalanche benchmark (no ``domain`` attribute): one domain, a real strategy."""
    import torch
    from avalanche.benchmarks.scenarios import benchmark_from_datasets
    from avalanche.benchmarks.utils import DataAttribute, make_avalanche_dataset
    from torch.utils.data import TensorDataset

    from clfusion.core import registry
    from clfusion.interop.avalanche import DEFAULT_DOMAIN, evaluate_on_avalanche

    rng = np.random.default_rng(0)

    def dataset(classes, n):
        y = np.repeat(classes, n)
        X = (np.eye(4)[y] + 0.1 * np.abs(rng.normal(size=(len(y), 4)))).astype(np.float32)
        yt = torch.from_numpy(y.astype(np.int64))
        targets = DataAttribute(yt.tolist(), "targets")
        return make_avalanche_dataset(
            TensorDataset(torch.from_numpy(X), yt), data_attributes=[targets]
        )

    bench = benchmark_from_datasets(
        train=[dataset([0, 1], 20), dataset([2, 3], 20)],
        test=[dataset([0, 1], 10), dataset([2, 3], 10)],
    )
    strategy = registry.lookup("strategies", "fecam").from_params({})
    got = evaluate_on_avalanche(strategy, bench)
    assert list(got["a_t"]) == [DEFAULT_DOMAIN] and got["matrix"][0][1] is None
    # classes 0.1 * |noise| around one-hot means: every test row right, and nothing forgotten
    assert got["matrix"] == [[100.0, None], [100.0, 100.0]] and got["forgetting"] == 0.0


def _python(code: str, *args: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


AFTER = """
import contextlib, io, json, sys
from clfusion.cli.main import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        code = main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code
loaded = sorted(m for m in sys.modules if m.startswith("avalanche"))
print(json.dumps({"code": code, "avalanche": loaded}))
"""


def test_bench_list_and_help_never_import_avalanche(digits_npz, tmp_path):
    for argv in (
        ["--help"],
        ["list"],
        ["bench", "--data", str(digits_npz), "--strategy", "fecam", "--seeds", "1",
         "--experiences", "2", "--quiet", "--out", str(tmp_path / "run")],
    ):  # fmt: skip
        got = _python(AFTER, *argv)
        assert got == {"code": 0, "avalanche": []}, argv
    assert (tmp_path / "run" / "results.json").is_file()


def test_without_avalanche_the_interop_says_how_to_install_it():
    code = """
import json, sys
sys.modules["avalanche"] = None  # as if the extra were not installed
from clfusion.interop.avalanche import to_avalanche
from clfusion.core.errors import UsageError
try:
    to_avalanche([], [])
except UsageError as exc:
    print(json.dumps({"message": str(exc)}))
"""
    got = _python(code)
    assert got["message"] == (
        "the Avalanche interop needs avalanche-lib: pip install 'clfusion[avalanche]'"
    )
