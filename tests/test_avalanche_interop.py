"""The optional Avalanche interop: a clfusion stream as an Avalanche scenario, a clfusion
strategy on an Avalanche benchmark, and no Avalanche on the path of the command line."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from needs import installed
from test_golden import SCRIPTS, SEED0, Scripted, _close, _domain
from test_stream import _domains

from clfusion.experiment.stream import experience_plan

# found, not imported: Avalanche is imported only through clfusion.interop.compat (torchvision shim)
pytestmark = installed("avalanche")


def test_stream_is_an_avalanche_scenario():
    from clfusion.interop.avalanche import to_avalanche

    doms = _domains()
    plan = experience_plan(doms, 10, 5, seed=0)
    scenario = to_avalanche(doms, plan)  # imports Avalanche through clfusion.interop.compat
    from avalanche.benchmarks.scenarios.generic_scenario import CLScenario

    assert isinstance(scenario, CLScenario)
    for stream, split in ((scenario.train_stream, "train"), (scenario.test_stream, "test")):
        exps = list(stream)
        assert len(exps) == len(plan)
        for exp, info in zip(exps, plan, strict=True):
            assert exp.domain == info.domain and exp.classes_in_this_experience == info.classes
            targets = [int(exp.dataset[i][1]) for i in range(len(exp.dataset))]
            assert set(targets) == set(info.classes)
            assert list(exp.dataset.targets) == targets  # Avalanche's targets attribute
            dom = next(d for d in doms if d.name == info.domain)
            assert len(targets) == np.isin(dom.y[split], info.classes).sum()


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
    assert min(got["a_t"][DEFAULT_DOMAIN]) > 90  # well-separated classes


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
